"""The compile caches of the project's applications (the ``python -m experiments`` CLI, the
benchmarks): JAX's persistent compilation cache and cryssmex_jax's module cache, one
implementation in :mod:`cryssmex_jax._cache` (switch: ``POLYFLAP_JAX_CACHE``, ``off`` disables
both; directory layout and why there). Applications call :func:`enable_compilation_cache` once at
start, so the simulation's programs are cached too, not only the CrySSMEx units.
"""

from cryssmex_jax._cache import (
    ENV,
    MODULE_SUBDIR,
    config_tag,
    default_cache_dir,
    enable_compilation_cache,
)

__all__ = ["ENV", "MODULE_SUBDIR", "config_tag", "default_cache_dir", "enable_compilation_cache"]
