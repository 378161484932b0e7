"""Atomic file writes for the run directory (write a temporary sibling, fsync, rename)."""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path` (same suffix); on success rename it onto `path`.

    A process killed inside the block leaves at most a stray ``.tmp-*`` file, never a partial
    `path`: a rerun sees either the old complete file or none. An OSError is re-raised naming
    `path`: it names no file (a full disk, a file-size limit hit by a library's writer) or the
    temporary one, which the user never asked for.
    """
    path = Path(path)
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    try:
        yield tmp
        if tmp.is_file():
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except OSError as e:
        if e.filename is None or str(e.filename) == str(tmp):
            e.filename = str(path)
        raise
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text(path: str | Path, text: str) -> None:
    """Write `text` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(path: str | Path, obj: Any) -> None:
    """Write `obj` as indented, key-sorted JSON atomically (NaN written as null)."""
    write_text(path, json.dumps(_no_nan(obj), indent=1, sort_keys=True, allow_nan=False) + "\n")


def write_with(path: str | Path, writer: Callable[[Path], Any]) -> None:
    """Atomically create `path` with `writer(tmp_path)` (e.g. a library's save or savefig)."""
    with atomic_path(path) as tmp:
        writer(tmp)


def roundtrip(obj: Any) -> Any:
    """`obj` as it reads back from write_json (tuples -> lists, NaN -> None)."""
    return json.loads(json.dumps(_no_nan(obj), allow_nan=False))


def read_json(path: str | Path) -> Any:
    return json.loads(Path(path).read_text(encoding="utf-8"))


def _no_nan(obj: Any) -> Any:
    if isinstance(obj, float):
        return None if obj != obj or obj in (float("inf"), float("-inf")) else obj
    if isinstance(obj, dict):
        return {str(k): _no_nan(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_no_nan(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "ndim", 1) == 0:
        return _no_nan(obj.item())
    return obj
