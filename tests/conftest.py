"""Test-wide JAX settings: strict numerics and two host CPU devices.

Two XLA host devices make the sharded code paths (batch axis split with
``NamedSharding``) run in every test session, on a laptop as in CI. The flag
must be set before JAX initialises its backends, hence at import time here.

The tests never touch the persistent compilation cache in the user's home: the CLI tests call
``experiments.__main__.main``, which turns the cache on for the whole process, and an entry another process wrote could
change what a test runs (XLA can abort deserialising a cached MJX rollout). ``POLYFLAP_JAX_CACHE=off`` keeps the suite hermetic; the cache's own test points it at a
temporary directory explicitly.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["POLYFLAP_JAX_CACHE"] = "off"
_flags = os.environ.get("XLA_FLAGS", "")
if "xla_force_host_platform_device_count" not in _flags:
    os.environ["XLA_FLAGS"] = f"{_flags} --xla_force_host_platform_device_count=2".strip()

import jax  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_platforms", "cpu")
