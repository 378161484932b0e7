"""Typed configs from plain tables: one loader for the configs of every package of the project.

Stdlib only, so ``mjx_polyflap``, ``cryssmex_jax`` and ``experiments`` can all use it without
depending on each other. :func:`from_table` walks the fields of a frozen dataclass
(``dataclasses.fields`` + ``typing.get_type_hints``), checks every value against the field's
annotation (``bool``/``int``/``float``/``str``, ``Literal``, unions, fixed and variable tuples,
nested dataclasses), converts lists to tuples, and turns every problem into a
:class:`ConfigError` naming the source, the dotted key and what is allowed. Range checks stay in
the dataclasses' own ``__post_init__`` (raising ``ValueError`` naming the field); the loader
re-raises them with the source and section. :func:`to_plain` is the inverse.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["ConfigError", "describe", "from_table", "to_plain", "type_name"]


class ConfigError(ValueError):
    """A config file or override is wrong; the message names file, dotted key and what is allowed."""


def type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if tp is type(None):
        return "none"
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(type_name(a) for a in typing.get_args(tp) if a is not type(None))
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {type_name(args[0])}"
        return "list [" + ", ".join(type_name(a) for a in args) + "]"
    if dataclasses.is_dataclass(tp):
        return f"table [{tp.__name__}]"
    return tp.__name__ if isinstance(tp, type) else str(tp)


def describe(value: Any) -> str:
    kind = {bool: "bool", int: "int", float: "float", str: "string", list: "list", dict: "table"}
    name = kind.get(type(value), type(value).__name__)
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{name} {text}"


def _convert(value: Any, tp: Any, where: str, key: str) -> Any:
    """Check `value` (a TOML value) against the annotation `tp`; return it converted."""

    def bad() -> ConfigError:
        return ConfigError(f"{where}: {key}: expected {type_name(tp)}, got {describe(value)}")

    origin = typing.get_origin(tp)
    if tp is Any or tp is object:
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise bad()
        return from_table(tp, value, where, key=key)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None and len(args) < len(typing.get_args(tp)):
            return None
        errors = []
        for a in args:
            try:
                return _convert(value, a, where, key)
            except ConfigError as e:
                errors.append(e)
        if len(args) == 1:
            raise errors[0]
        raise bad()
    if origin is typing.Literal:
        if value not in typing.get_args(tp) or type(value) is bool:
            raise ConfigError(
                f"{where}: {key}: expected one of "
                + ", ".join(repr(a) for a in typing.get_args(tp))
                + f", got {describe(value)}"
            )
        return value
    if tp is bool:
        if type(value) is not bool:
            raise bad()
        return value
    if tp is int:
        if type(value) is not int:
            raise bad()
        return value
    if tp is float:
        if type(value) not in (int, float):
            raise bad()
        return float(value)
    if tp is str:
        if type(value) is not str:
            raise bad()
        return value
    if origin in (tuple, list, Sequence) or tp in (tuple, list):
        if not isinstance(value, list | tuple):
            raise bad()
        args = typing.get_args(tp)
        if not args:
            items = list(value)
        elif (len(args) == 2 and args[1] is Ellipsis) or origin in (list, Sequence):
            items = [_convert(v, args[0], where, f"{key}[{i}]") for i, v in enumerate(value)]
        else:
            if len(value) != len(args):
                raise ConfigError(
                    f"{where}: {key}: expected a list of {len(args)} items "
                    f"({type_name(tp)}), got {len(value)}"
                )
            items = [
                _convert(v, a, where, f"{key}[{i}]")
                for i, (v, a) in enumerate(zip(value, args, strict=True))
            ]
        return tuple(items) if origin is not list else items
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise bad()
        return dict(value)
    if isinstance(tp, type):
        if not isinstance(value, tp):
            raise bad()
        return value
    return value  # an annotation we cannot check (e.g. a TypeVar): take the value as given


def from_table(cls: type, table: Mapping[str, Any], where: str, *, key: str = "") -> Any:
    """Build the frozen dataclass `cls` from a TOML table, checking keys and types.

    where: the file (or other source) named in error messages, e.g. "configs/paper.toml".
    key:   dotted prefix of this table in the file, e.g. "scene" (errors say "scene.mass").
    Missing keys take the dataclass defaults. Raises ConfigError for an unknown key (listing the
    allowed ones), a wrong type (naming the expected type) and for the ValueError of the
    dataclass' own __post_init__ (range checks), re-raised with file and section.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"from_table needs a dataclass type, got {cls!r}")
    if not isinstance(table, Mapping):
        raise ConfigError(
            f"{where}: {key or '<top level>'}: expected a table, got {describe(table)}"
        )
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{key}." if key else ""
    unknown = [k for k in table if k not in fields]
    if unknown:
        section = f"[{key}]" if key else "the top level"
        raise ConfigError(
            f"{where}: unknown key {prefix + unknown[0]!r}; allowed keys in {section}: "
            + ", ".join(fields)
        )
    kwargs = {k: _convert(v, hints[k], where, prefix + k) for k, v in table.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as e:
        section = f"[{key}]" if key else "top level"
        raise ConfigError(f"{where}: {section} {cls.__name__}: {e}") from e


def to_plain(value: Any) -> Any:
    """A dataclass tree as plain JSON/TOML values: tuples become lists, numpy scalars Python ones,
    None stays (the inverse of :func:`from_table` for every config of the project)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [to_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): to_plain(v) for k, v in value.items()}
    if hasattr(value, "item") and callable(value.item):  # numpy scalar
        return value.item()
    return value
