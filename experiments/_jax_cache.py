"""The compile caches of the project's applications (the ``python -m experiments`` CLI, the
benchmarks): JAX's persistent compilation cache and cryssmex_jax's module cache, one
implementation in cryssmex_jax (switch: ``POLYFLAP_JAX_CACHE``, ``off`` disables both; directory
layout and why: ``cryssmex_jax._cache``). Applications call :func:`enable_compilation_cache` once
at start, so the simulation's programs are cached too, not only the CrySSMEx units.
"""

from cryssmex_jax import enable_compilation_cache

__all__ = ["enable_compilation_cache"]
