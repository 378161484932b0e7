"""JAX's persistent compilation cache for every compiled function of the project.

The first process on a machine compiles the simulation rollout, IK and the CrySSMEx units (tens of
seconds on 2 cores); later processes load the executables from disk. Applications (the
``python -m experiments`` CLI, the benchmarks) call :func:`enable_compilation_cache` once at start;
the libraries themselves never change JAX's global configuration.

Directory: ``$POLYFLAP_JAX_CACHE`` if set (``off`` disables the cache), else JAX's own
``JAX_COMPILATION_CACHE_DIR`` if the user set it, else ``$XDG_CACHE_HOME/polyflap-automata/jax``
(default ``~/.cache/polyflap-automata/jax``). Sharing it between processes is safe: entries are
keyed by a hash of the program, the backend and the JAX version, and JAX writes each entry whole,
so a reader sees either no entry or a complete one (a lost race only means one extra compile).
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

ENV = "POLYFLAP_JAX_CACHE"


def default_cache_dir() -> Path | None:
    """The directory the cache would use, or ``None`` when ``$POLYFLAP_JAX_CACHE=off``."""
    value = os.environ.get(ENV, "").strip()
    if value.lower() == "off":
        return None
    if value:
        return Path(value).expanduser()
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"]).expanduser()
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "polyflap-automata" / "jax"


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``path`` (default :func:`default_cache_dir`).

    Every compiled program is cached, however quick its compile (JAX's default skips programs that
    compile in under 1 s, which would leave most of the project's units out). Returns the directory,
    or ``None`` if the cache is disabled.
    """
    directory = Path(path).expanduser() if path is not None else default_cache_dir()
    if directory is None:
        return None
    directory.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return directory
