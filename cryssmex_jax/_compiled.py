"""Compiled units that a later process loads from disk instead of tracing, lowering and
compiling them again (issue 10 item 2, "no compile wall").

:func:`cached_jit` is ``jax.jit`` for the package's compiled units (the extractor's five units,
``Machine.quantize``). While no module cache directory is set (always with
``POLYFLAP_JAX_CACHE=off``, as in the tests) a call is exactly the plain ``jax.jit`` call. By
default the first call of a unit sets one (``cryssmex_jax._cache.enable_default``: next
to JAX's persistent cache, which it turns on too); :func:`set_cache_dir` chooses another or turns
it off. With one set, the first call with a new abstract signature looks for a serialized
executable under the directory and, on a hit, runs it; on a miss it lowers and compiles
(``jit.lower(...).compile()``: the same executable the jit call would build) and writes it.

Why executables and not ``jax.export`` modules: JAX's persistent compilation cache already stores
executables, but keyed by the *lowered* module, so every process traces and lowers each program
before it can look the key up (measured on the paper events, 42 programs: 2.6 s tracing + 3.5 s
lowering + 2.0 s cache retrieval, 8.5 s in all). A ``jax.export`` module skips the tracing of
the kernel but not a lowering (``Exported.call`` is traced and lowered into a new module, whose
key is hashed and then looked up in the persistent cache); a serialized executable
(``jax.experimental.serialize_executable``) skips tracing, lowering and compiling, and costs one
deserialisation, the same step the persistent cache ends with. Measured (analyze at the paper
shape, fresh process, loaded machine): exported module 0.26-0.43 s (after a first process compiled
its wrapper again, 5.3 s), executable 0.19-0.20 s; and ``Exported.serialize`` needs the
``flatbuffers`` package (not a dependency) and a serializer registered per pytree type. The whole
paper extraction: ``benchmarks/bench_cryssmex.py --second-process`` (README, "CrySSMEx benchmark").

Entries (one file per unit and signature, ``<unit>-<key>.jaxexe``):

* key: SHA-256 of the unit name, :func:`source_digest` (every ``.py`` file of this package, so an
  edited kernel never loads a stale executable), the JAX settings that change a trace (x64,
  default matmul precision), the pytree structure, every leaf's shape / dtype / weak type and
  the static arguments. The directory itself is per process configuration (JAX / jaxlib
  versions, platform, device count, ``XLA_FLAGS``: ``cryssmex_jax._cache.config_tag``).
* content: a magic line, the SHA-256 of the payload, the payload (the pickled executable and
  its input / output tree structures). Written to a temporary sibling and renamed into place, so
  two processes sharing the directory see a complete entry or none.
* an entry that cannot be read (truncated, corrupt, from another jaxlib) is ignored, compiled
  again and rewritten; the checksum is verified before anything reaches XLA, so a damaged file
  never reaches the deserialiser.

Only calls whose arrays all live on the default device take this path (the executable is loaded
for that device); anything else (sharded arguments, another device) is the plain jit call.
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
_cache_dir = _UNSET  # Path, None (off) or _UNSET
# Counts and seconds of this process's module-cache work (benchmark, tests): entries loaded, units
# compiled because no readable entry existed, entries found unreadable, entries written.
_stats = {
    "hits": 0,
    "misses": 0,
    "bad": 0,
    "written": 0,
    "load_s": 0.0,
    "compile_s": 0.0,
    "released": 0,
}
_units: weakref.WeakSet[CachedJit] = weakref.WeakSet()  # every unit, for release_programs
# One row per program this process loaded or compiled through the module cache (the benchmark's
# program table, issue 10: "list every compiled program"): unit, static arguments, the distinct
# argument shapes, how it was made (loaded / compiled), seconds to lower, compile, load, and with
# profile_programs(True) the seconds and calls of its runs (each call blocked until ready).
_programs: list[dict] = []
_profile_runs = False

# Share of the kernel's limit on memory mappings (Linux vm.max_map_count, 65,530 by default) past
# which release_if_crowded drops the compiled programs. Why: XLA's CPU backend maps the code of
# every kernel of every executable separately, ~300 mappings a program of the extractor; the full
# grid's experiment (three event-count buckets x ~46 programs, the evaluation's forward passes)
# passed the limit after 11 minutes and died in LLVM ("Cannot allocate memory", then a
# segfault), and so did a long configs/reproduce.toml sweep, with 20 GB of RAM free. Released
# executables free their mappings (measured: 40 programs 1,582 -> 523 mappings); the next call
# loads its unit from the module cache (~0.1 s) or compiles it again.
MAP_SHARE = 0.5


# XLA options of every unit (jax.jit(..., compiler_options=...)), module cache on or off: none.
# Tried on the full grid's fold (issue 10, "XLA options that trade run time for compile time";
# loaded 2-core machine, one run each, first 2-3 iterations, 7-10 programs):
#   xla_backend_optimization_level=0    XLA compile -30 %, warm 2x, and another machine (the
#                                       model vectors' last bits moved): out
#   xla_backend_optimization_level=1    no change
#   xla_llvm_disable_expensive_passes   compile -8 %, same machine: too little to matter
#   xla_cpu_parallel_codegen_split_count=1   within the noise
#   xla_cpu_use_fusion_emitters=False   compile -17 to -37 %, same machine, but the equivalence
#                                       kernel 1.5-2x slower warm (0.17-0.20 s -> 0.30-0.39 s a
#                                       call at full-grid size), the whole fold's warm run
#                                       8.4 -> 23 s: out
# (xla_cpu_disable_loop_unrolling, xla_cpu_disable_slp_vectorizer: not accepted by jaxlib 0.10.)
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
    for unit in list(_units):
        unit._loaded.clear()
    jax.clear_caches()
    _stats["released"] += 1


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
    """Copies of this process's program rows (see ``_programs``): one per loaded or compiled
    program of the module cache path (empty while the module cache is off)."""
    return [dict(r) for r in _programs]


def profile_programs(on: bool) -> None:
    """Time every module-cache call per program (blocked until ready; the benchmark only: a
    blocked call serialises the host and the device)."""
    global _profile_runs
    _profile_runs = bool(on)


def cache_stats() -> dict:
    """A copy of this process's module-cache counters (hits, misses, bad, written, load_s,
    compile_s: seconds spent loading entries / lowering + compiling on a miss; released: how
    often the compiled programs were dropped, :func:`release_programs`)."""
    return dict(_stats)


def set_cache_dir(path: str | os.PathLike | None) -> Path | None:
    """Store and load compiled units under ``path`` (created); ``None`` turns the module cache
    off (every unit is then a plain ``jax.jit``). Returns the directory. Without a call, the first
    compiled call sets the default (:func:`cache_dir`)."""
    global _cache_dir
    if path is None:
        _cache_dir = None
        return None
    directory = Path(path).expanduser()
    directory.mkdir(parents=True, exist_ok=True)
    _cache_dir = directory
    return directory


def cache_dir() -> Path | None:
    """The module cache directory, or ``None`` when it is off; with no choice made yet, the
    default of ``cryssmex_jax._cache.enable_default`` (``POLYFLAP_JAX_CACHE``; a
    directory that cannot be created leaves the cache off, logged)."""
    global _cache_dir
    if _cache_dir is _UNSET:
        from cryssmex_jax._cache import enable_default  # imports this module

        try:
            if enable_default() is None:
                _cache_dir = None
        except OSError as err:
            _log.info("module cache: cannot use the default directory (%s); off", err)
            _cache_dir = None
    return _cache_dir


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
        _units.add(self)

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
        if not _profile_runs:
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
        _programs.append(row)
        t0 = time.perf_counter()
        compiled = _read(path)
        if compiled is not None:
            _stats["hits"] += 1
            row["load_s"] = time.perf_counter() - t0
            _stats["load_s"] += row["load_s"]
            return compiled, row
        _stats["misses"] += 1
        row["made"] = "compiled"
        t0 = time.perf_counter()
        with _fresh_compile():
            lowered = self._jit.lower(*args, **kwargs)
            t1 = time.perf_counter()
            compiled = lowered.compile()
        t2 = time.perf_counter()
        row["lower_s"], row["compile_s"] = t1 - t0, t2 - t1
        _stats["compile_s"] += t2 - t0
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
        _stats["bad"] += 1
        _log.info("module cache: cannot read %s (%s); compiling", path, err)
        return None
    head = len(_MAGIC) + 32
    payload = data[head:]
    if (
        data[: len(_MAGIC)] != _MAGIC
        or hashlib.sha256(payload).digest() != data[len(_MAGIC) : head]
    ):
        _stats["bad"] += 1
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
        _stats["bad"] += 1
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
            _stats["written"] += 1
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError as err:
        _log.info("module cache: cannot write %s (%s)", path, err)
