"""Compiled units that a later process loads from disk instead of tracing, lowering and
compiling them again.

:func:`cached_jit` is ``jax.jit`` for the package's compiled units (the extractor's four units
and ``Machine.quantize``). While no module cache directory is set (always with
``POLYFLAP_JAX_CACHE=off``, as in the tests) a call is exactly the plain ``jax.jit`` call. By
default the first call of a unit sets one (``cryssmex_jax.cache.enable_default``);
:func:`set_cache_dir` chooses another or turns it off. With one set, the first call with a new
abstract signature loads a serialized executable from the directory or, on a miss, lowers and
compiles (the executable the jit call would build) and writes it atomically
(``<unit>-<key>.jaxexe``: a magic line, the payload's SHA-256, the payload). The key covers the
unit, :func:`source_digest`, the trace-relevant JAX settings, the pytree structure, every
leaf's shape / dtype / weak type and the static arguments. An unreadable entry is compiled
again and rewritten; a damaged file never reaches the deserialiser. Only calls whose arrays all
live on the default device take this path. The process's state is one object, :data:`REGISTRY`.
Why executables, and the measurements: docs/design/compile-cache.md.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import inspect
import logging
import os
import pickle
import tempfile
import time
import weakref
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np
from jax.experimental import serialize_executable
from jax.experimental.compilation_cache import compilation_cache as _jax_compilation_cache

_log = logging.getLogger(__name__)
_MAGIC = b"cryssmex_jax executable 1\n"
_SUFFIX = ".jaxexe"

_UNSET = object()  # no choice made yet: the first compiled call turns the default cache on
_STAT_KEYS = ("hits", "misses", "bad", "written", "load_s", "compile_s", "released")


class Registry:
    """This process's module-cache state, in one object so a test can :meth:`reset` it.

    directory: Path, None (off) or unset (the first compiled call picks the default);
    stats: counts and seconds of the module-cache work (entries loaded, units compiled because
    no readable entry existed, entries found unreadable, entries written, seconds loading /
    compiling, program releases); units: every :class:`CachedJit` (for release_programs);
    programs: one row per program loaded or compiled through the module cache (unit, static
    arguments, argument shapes, how it was made, seconds to lower / compile / load, and with
    profiling on the seconds and calls of its runs).
    """

    def __init__(self) -> None:
        self.units: weakref.WeakSet[CachedJit] = weakref.WeakSet()
        self.reset()

    def reset(self) -> None:
        """Back to a fresh process: no directory chosen, zero counters, no program rows, no
        profiling, no loaded executables (the units stay registered)."""
        self.directory = _UNSET
        self.stats: dict = {k: 0.0 if k.endswith("_s") else 0 for k in _STAT_KEYS}
        self.programs: list[dict] = []
        self.profile_runs = False
        for unit in list(self.units):
            unit._loaded.clear()


REGISTRY = Registry()

# Share of the kernel's limit on memory mappings (Linux vm.max_map_count) past which
# release_if_crowded drops the compiled programs: XLA's CPU backend maps every kernel's code
# separately, and a long process otherwise dies in LLVM (docs/design/capacities.md).
MAP_SHARE = 0.5


# XLA options of every unit (jax.jit(..., compiler_options=...)): none; the options tried and
# why each is out: docs/design/capacities.md.
XLA_OPTIONS: dict = {}


def _xla_options() -> dict | None:
    return dict(XLA_OPTIONS) or None


def _map_pressure() -> float:
    """This process's memory mappings / the kernel's limit; 0 where /proc does not tell."""
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            limit = int(f.read())
        with open("/proc/self/maps", "rb") as f:
            n = sum(1 for _ in f)
    except (OSError, ValueError):
        return 0.0
    return n / limit if limit > 0 else 0.0


def release_programs() -> None:
    """Drop every compiled program this process holds (``jax.clear_caches`` and the units' loaded
    executables), so XLA frees their memory and mappings; later calls load or compile again."""
    for unit in list(REGISTRY.units):
        unit._loaded.clear()
    jax.clear_caches()
    REGISTRY.stats["released"] += 1


def release_if_crowded() -> bool:
    """:func:`release_programs` when the process holds more than :data:`MAP_SHARE` of the
    kernel's memory-mapping limit (see there); returns whether it did. Called by the extractor
    before each extraction and before a unit loads or compiles a program."""
    if _map_pressure() <= MAP_SHARE:
        return False
    _log.info("cryssmex_jax: releasing compiled programs (memory-mapping limit)")
    release_programs()
    return True


def program_log() -> list[dict]:
    """Copies of this process's program rows (``Registry.programs``): one per loaded or compiled
    program of the module cache path (empty while the module cache is off)."""
    return [dict(r) for r in REGISTRY.programs]


def profile_programs(on: bool) -> None:
    """Time every module-cache call per program (blocked until ready; the benchmark only: a
    blocked call serialises the host and the device)."""
    REGISTRY.profile_runs = bool(on)


def cache_stats() -> dict:
    """A copy of this process's module-cache counters (hits, misses, bad, written, load_s,
    compile_s: seconds spent loading entries / lowering + compiling on a miss; released: how
    often the compiled programs were dropped, :func:`release_programs`)."""
    return dict(REGISTRY.stats)


def set_cache_dir(path: str | os.PathLike | None) -> Path | None:
    """Store and load compiled units under ``path`` (created); ``None`` turns the module cache
    off (every unit is then a plain ``jax.jit``). Returns the directory. Without a call, the first
    compiled call sets the default (:func:`cache_dir`)."""
    if path is None:
        REGISTRY.directory = None
        return None
    directory = Path(path).expanduser()
    directory.mkdir(parents=True, exist_ok=True)
    REGISTRY.directory = directory
    return directory


def cache_dir() -> Path | None:
    """The module cache directory, or ``None`` when it is off; with no choice made yet, the
    default of ``cryssmex_jax.cache.enable_default`` (``POLYFLAP_JAX_CACHE``; a
    directory that cannot be created leaves the cache off, logged)."""
    if REGISTRY.directory is _UNSET:
        from cryssmex_jax.cache import enable_default  # imports this module

        try:
            if enable_default() is None:
                REGISTRY.directory = None
        except OSError as err:
            _log.info("module cache: cannot use the default directory (%s); off", err)
            REGISTRY.directory = None
    return REGISTRY.directory


@functools.cache
def source_digest() -> str:
    """SHA-256 (hex, 16 digits) of every ``.py`` file of ``cryssmex_jax`` (names and bytes), read
    once when the package is imported (below): the code that runs, even if a file is edited
    while the process runs (a digest read later would file old executables under the new
    code's key)."""
    h = hashlib.sha256()
    for p in sorted(Path(__file__).parent.glob("*.py")):
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:16]


source_digest()


def _leaf_signature(leaf) -> tuple | None:
    """(shape, dtype, weak type) of one argument leaf; ``None`` if it is an array that is not
    on the default device alone (the loaded executable runs there)."""
    if isinstance(leaf, jax.Array):
        devices = leaf.devices()
        if len(devices) != 1 or next(iter(devices)) != jax.devices()[0]:
            return None
        return (leaf.shape, str(leaf.dtype), bool(leaf.weak_type))
    if isinstance(leaf, (np.ndarray, np.generic)):
        return (leaf.shape, str(leaf.dtype), False)
    if isinstance(leaf, (bool, int, float)):  # Python scalars trace as weakly typed
        aval = jax.typeof(leaf)
        return ((), str(aval.dtype), True)
    return None


class CachedJit:
    """``jax.jit(fun, static_argnames=...)`` whose executables a later process loads from
    :func:`cache_dir` (module docstring). ``_cache_size()`` is the jit's (compile counting)."""

    def __init__(self, fun: Callable, static_argnames: tuple[str, ...] = ()):
        self._name = fun.__name__
        self._static = tuple(static_argnames)
        self._jit = jax.jit(fun, static_argnames=self._static, compiler_options=_xla_options())
        self._loaded: dict[tuple, tuple[Callable, dict]] = {}
        self._params = tuple(inspect.signature(fun).parameters)
        functools.update_wrapper(self, fun)
        REGISTRY.units.add(self)

    def _as_keywords(self, args: tuple, kwargs: dict) -> tuple[tuple, dict]:
        """A static argument passed by position (``f(q, v, 256)``), and every argument after it,
        moved into the keywords: the static ones are recognised by name below, and a loaded
        executable is called with the dynamic ones only."""
        named = self._params[: len(args)]
        first = next((i for i, p in enumerate(named) if p in self._static), None)
        if first is None:
            return args, kwargs
        return args[:first], {**kwargs, **dict(zip(named[first:], args[first:], strict=True))}

    def _cache_size(self) -> int:
        """Programs this unit holds: the jit's, plus those loaded or compiled for the module
        cache (0 added while it is off)."""
        return self._jit._cache_size() + len(self._loaded)

    def lower(self, *args, **kwargs):
        return self._jit.lower(*args, **kwargs)

    def __call__(self, *args, **kwargs):
        directory = cache_dir()
        if directory is None:
            return self._jit(*args, **kwargs)
        args, kwargs = self._as_keywords(args, kwargs)
        static = tuple(sorted((k, kwargs[k]) for k in self._static if k in kwargs))
        dynamic = {k: v for k, v in kwargs.items() if k not in self._static}
        leaves, tree = jax.tree.flatten((args, dynamic))
        sig = tuple(_leaf_signature(leaf) for leaf in leaves)
        if any(s is None for s in sig):
            return self._jit(*args, **kwargs)
        key = (directory, tree, sig, static)
        entry = self._loaded.get(key)
        if entry is None:
            entry = self._load_or_compile(directory, tree, sig, static, args, kwargs)
            self._loaded[key] = entry
        compiled, row = entry
        if not REGISTRY.profile_runs:
            return compiled(*args, **dynamic)
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args, **dynamic))
        row["run_s"] += time.perf_counter() - t0
        row["calls"] += 1
        return out

    def _path(self, directory: Path, tree, sig, static) -> Path:
        text = "|".join(
            (
                self._name,
                source_digest(),
                f"x64={jax.config.jax_enable_x64}",
                f"precision={jax.config.jax_default_matmul_precision}",
                str(tree),
                repr(sig),
                repr(static),
            )
        )
        return directory / f"{self._name}-{hashlib.sha256(text.encode()).hexdigest()[:32]}{_SUFFIX}"

    def _load_or_compile(self, directory, tree, sig, static, args, kwargs):
        """(executable, its program-log row) for one signature: loaded from the module cache,
        else lowered, compiled and written."""
        release_if_crowded()
        path = self._path(directory, tree, sig, static)
        shapes = sorted({s[0] for s in sig if s[0]}, key=lambda t: (len(t), t))
        row = {
            "unit": self._name,
            "static": dict(static),
            "shapes": [list(t) for t in shapes],
            "made": "loaded",
            "lower_s": 0.0,
            "compile_s": 0.0,
            "load_s": 0.0,
            "run_s": 0.0,
            "calls": 0,
        }
        REGISTRY.programs.append(row)
        t0 = time.perf_counter()
        compiled = _read(path)
        if compiled is not None:
            REGISTRY.stats["hits"] += 1
            row["load_s"] = time.perf_counter() - t0
            REGISTRY.stats["load_s"] += row["load_s"]
            return compiled, row
        REGISTRY.stats["misses"] += 1
        row["made"] = "compiled"
        t0 = time.perf_counter()
        with _fresh_compile():
            lowered = self._jit.lower(*args, **kwargs)
            t1 = time.perf_counter()
            compiled = lowered.compile()
        t2 = time.perf_counter()
        row["lower_s"], row["compile_s"] = t1 - t0, t2 - t1
        REGISTRY.stats["compile_s"] += t2 - t0
        _write(path, compiled)
        return compiled, row


@contextlib.contextmanager
def _fresh_compile():
    """JAX's persistent compilation cache off for the block, restored after it.

    Why: on XLA's CPU backend (jaxlib 0.10.2) an executable that JAX loaded from its persistent
    cache serializes into an entry that loads but fails when run ("Function iota_multiply_fusion
    not found"): re-serializing a deserialized executable loses its compiled kernels (reproduced
    with a 3-line jitted sort). So a unit the module cache stores is always compiled afresh. The
    switch is process-global (JAX reads the setting once per cache initialisation, hence
    ``reset_cache``); the extractor compiles from one thread.
    """
    if not jax.config.jax_enable_compilation_cache:
        yield
        return
    jax.config.update("jax_enable_compilation_cache", False)
    _jax_compilation_cache.reset_cache()
    try:
        yield
    finally:
        jax.config.update("jax_enable_compilation_cache", True)
        _jax_compilation_cache.reset_cache()


def cached_jit(fun: Callable | None = None, *, static_argnames: str | tuple[str, ...] = ()):
    """``jax.jit`` with the module cache (usable as ``cached_jit(f, ...)`` or a decorator)."""
    names = (static_argnames,) if isinstance(static_argnames, str) else tuple(static_argnames)
    if fun is None:
        return functools.partial(cached_jit, static_argnames=names)
    return CachedJit(fun, names)


def _read(path: Path):
    """The executable stored at ``path``, or ``None`` (absent, or unreadable: logged)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as err:
        REGISTRY.stats["bad"] += 1
        _log.info("module cache: cannot read %s (%s); compiling", path, err)
        return None
    head = len(_MAGIC) + 32
    payload = data[head:]
    if (
        data[: len(_MAGIC)] != _MAGIC
        or hashlib.sha256(payload).digest() != data[len(_MAGIC) : head]
    ):
        REGISTRY.stats["bad"] += 1
        _log.info("module cache: %s is damaged (bad header or checksum); compiling", path)
        return None
    try:
        blob, in_tree, out_tree = pickle.loads(payload)
        # Loaded for the default device alone (the only calls that take this path, see
        # _leaf_signature); by default it would expect one shard per local device.
        return serialize_executable.deserialize_and_load(
            blob, in_tree, out_tree, execution_devices=jax.devices()[:1]
        )
    except Exception as err:  # any unreadable entry is recompiled, never fatal
        REGISTRY.stats["bad"] += 1
        _log.info("module cache: cannot load %s (%r); compiling", path, err)
        return None


def _write(path: Path, compiled) -> None:
    """Store ``compiled`` at ``path`` atomically (temporary sibling + rename); a failure to write
    (full disk, read-only directory, an executable that cannot be serialized) is logged only."""
    try:
        payload = pickle.dumps(serialize_executable.serialize(compiled))
    except Exception as err:  # not serializable: run it, store nothing
        _log.info("module cache: cannot serialize %s (%r)", path.name, err)
        return
    data = _MAGIC + hashlib.sha256(payload).digest() + payload
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".tmp-{path.name}-", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
            REGISTRY.stats["written"] += 1
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError as err:
        _log.info("module cache: cannot write %s (%s)", path, err)
