"""Test-wide JAX settings: strict numerics and two host CPU devices.

Two XLA host devices make the sharded code paths (batch axis split with
``NamedSharding``) run in every test session, on a laptop as in CI. The flag
must be set before JAX initialises its backends, hence at import time here.

The tests never touch the persistent compilation cache in the user's home: the CLI tests call
``experiments.cli.main``, which turns the cache on for the whole process, and an entry another process wrote could
change what a test runs (XLA can abort deserialising a cached MJX rollout). ``POLYFLAP_JAX_CACHE=off`` keeps the suite hermetic; the cache's own test points it at a
temporary directory explicitly.

The suite runs on pytest-xdist workers (``addopts`` in pyproject.toml). Each test module is one
``xdist_group``, so its module-scoped fixtures and the helper modules' cached simulations are
built on one worker, not on each; the two simulation modules that share the 128-push agreement
sample are one group.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["POLYFLAP_JAX_CACHE"] = "off"
_flags = os.environ.get("XLA_FLAGS", "")
if "xla_force_host_platform_device_count" not in _flags:
    os.environ["XLA_FLAGS"] = f"{_flags} --xla_force_host_platform_device_count=2".strip()

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_platforms", "cpu")


_SHARED_GROUPS = {  # module -> group, where modules share a cached simulation
    "mjx_polyflap/test_sim_agreement": "agreement-sample",
    "mjx_polyflap/test_sim_physics": "agreement-sample",
}


def pytest_collection_modifyitems(items):
    for item in items:
        module = f"{item.path.parent.name}/{item.path.stem}"
        item.add_marker(pytest.mark.xdist_group(_SHARED_GROUPS.get(module, module)))
