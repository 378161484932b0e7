"""Where compiled programs are kept between processes: JAX's persistent compilation cache and
cryssmex_jax's module cache (``_compiled``), ON by default.

The first process on a machine compiles the CrySSMEx units (and, in the applications, the
simulation rollout and IK: tens of seconds to minutes on 2 cores); later processes load the
executables from disk. A library user gets this without doing anything: the first call of a
compiled unit turns both caches on (:func:`enable_compilation_cache` with the default
directory), unless ``POLYFLAP_JAX_CACHE=off`` (the switch; the test suite sets it) or the
application chose first (:func:`enable_compilation_cache` with a path, or
``cryssmex_jax._compiled.set_cache_dir``). Turning them on sets JAX's global
``jax_compilation_cache_dir`` (and caches every program, however quick to compile), unless the
process had set that directory itself: then JAX's setting is left as it is.

Directory: ``$POLYFLAP_JAX_CACHE`` if set (``off`` disables the cache), else JAX's own
``JAX_COMPILATION_CACHE_DIR`` if the user set it, else ``$XDG_CACHE_HOME/polyflap-automata/jax``
(default ``~/.cache/polyflap-automata/jax``). Entries go into a subdirectory per *process
configuration* (:func:`config_tag`: the JAX and jaxlib versions, the platform setting, the
``XLA_FLAGS`` and the number of local devices), e.g. ``jax-0.10.2-cpu-2dev-3f9a1c0d/``.

JAX's cache keys an executable by the lowered module, so a process that hits it still traces and
lowers every program (the paper extraction: 8.5 s of 42 programs, nearly all of it that). So the
same subdirectory also holds ``cryssmex_jax/`` (:data:`MODULE_SUBDIR`): the extractor's units as
serialized executables keyed by their abstract signature and a digest of the package source
(``cryssmex_jax._compiled``), which a later process loads without tracing or lowering. Off
(``POLYFLAP_JAX_CACHE=off``) both caches are off and every unit is the plain ``jax.jit``.

Why the subdirectory (what sharing a directory can and cannot do, investigated for the CI abort,
SIGABRT in XLA while deserialising a cached MJX rollout written by another process):

* JAX's cache key deliberately leaves ``--xla_force_host_platform_device_count`` out
  (``jax._src.cache_key.xla_flags_to_exclude_from_cache_key``), so a process with 2 host devices
  (the tests) and one with 1 (the CLI) can look up each other's entries; the executable is then
  deserialised against the reader's devices and compile options. We could not make that abort
  with small sharded and unsharded programs (2 -> 1 -> 4 devices on one directory: each count
  wrote its own keys, nothing crashed), but nothing guarantees it for every program, and the
  subdirectory takes the question away: differently configured processes never share entries.
* JAX writes an entry with ``Path.write_bytes`` (no temporary file, no rename; the file lock is
  only used when an eviction size is set, which needs the ``filelock`` package), so a reader
  racing a writer can read a partial entry. Measured: a truncated entry, and a validly
  compressed half executable, give ``UserWarning: Error reading persistent compilation cache
  entry`` and a normal compile, not an abort; three processes filling one empty directory at
  once, three times, all finished cleanly. So concurrent use costs at worst a warning and one
  extra compile. The test suite runs with the cache off (``tests/conftest.py``) because warnings
  are errors there.

The cause of the CI abort itself was not reproduced.
"""

from __future__ import annotations

import hashlib
import os
import platform
from pathlib import Path

import jax

from cryssmex_jax._compiled import set_cache_dir

__all__ = [
    "ENV",
    "MODULE_SUBDIR",
    "config_tag",
    "default_cache_dir",
    "enable_compilation_cache",
    "enable_default",
]

ENV = "POLYFLAP_JAX_CACHE"
MODULE_SUBDIR = "cryssmex_jax"  # cryssmex_jax._compiled's serialized executables


def default_cache_dir() -> Path | None:
    """The base directory the cache would use, or ``None`` when ``$POLYFLAP_JAX_CACHE=off``."""
    value = os.environ.get(ENV, "").strip()
    if value.lower() == "off":
        return None
    if value:
        return Path(value).expanduser()
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"]).expanduser()
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "polyflap-automata" / "jax"


def _host_cpu() -> str:
    """The host CPU's model and instruction-set flags: XLA compiles CPU code for the features of
    the machine it runs on, so a cache directory shared between machines (a network home) must
    not hand one machine's executables to another (cryssmex_jax loads them without recompiling)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags", "Features"))]
        return "".join(sorted(set(lines)))
    except OSError:
        return f"{platform.machine()} {platform.processor()}"


def config_tag() -> str:
    """Name of this process configuration's subdirectory: versions, platform, device count and a
    digest of ``XLA_FLAGS`` + ``jax_platforms`` (initialises JAX's backends: call it after the
    process has set its XLA flags)."""
    import jaxlib

    flags = " ".join(sorted(os.environ.get("XLA_FLAGS", "").split()))
    platforms = str(jax.config.jax_platforms or "")
    devices = jax.local_devices()
    digest = hashlib.sha256(f"{flags}|{platforms}|{_host_cpu()}".encode()).hexdigest()[:8]
    return (
        f"jax-{jax.__version__}-jaxlib-{jaxlib.__version__}-{devices[0].platform}-"
        f"{len(devices)}dev-{digest}"
    )


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache under ``path`` (default :func:`default_cache_dir`),
    in its :func:`config_tag` subdirectory (what the first compiled call does by default).

    Every compiled program is cached, however quick its compile (JAX's default skips programs that
    compile in under 1 s, which would leave most of the project's units out), and cryssmex_jax's
    module cache is pointed at the subdirectory's :data:`MODULE_SUBDIR`. Returns the directory
    the entries go to, or ``None`` if the cache is disabled.
    """
    base = Path(path).expanduser() if path is not None else default_cache_dir()
    return _enable(base, jax_too=True)


def enable_default() -> Path | None:
    """What the first compiled call does when the process made no choice: the default directory
    (``POLYFLAP_JAX_CACHE``), JAX's persistent cache included unless the process set JAX's cache
    directory itself (then only the module cache is turned on)."""
    return _enable(default_cache_dir(), jax_too=not jax.config.jax_compilation_cache_dir)


def _enable(base: Path | None, jax_too: bool) -> Path | None:
    """Both caches (JAX's only if ``jax_too``) in ``base``'s configuration subdirectory."""
    if base is None:
        return None
    directory = base / config_tag()
    directory.mkdir(parents=True, exist_ok=True)
    if jax_too:
        jax.config.update("jax_compilation_cache_dir", str(directory))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # cryssmex_jax's units as serialized executables beside JAX's entries: a later process skips
    # their tracing and lowering too (cryssmex_jax._compiled).
    set_cache_dir(directory / MODULE_SUBDIR)
    return directory
