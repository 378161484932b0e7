"""The persistent compilation cache (experiments._jax_cache): a second process loads what the
first compiled, from a subdirectory per process configuration."""

import os

from support.cli import run_cache_child

# A tiny jitted function in a fresh process; prints the cache directory and JAX's own counts of
# persistent-cache hits and misses for it.
_CHILD = r"""
import jax.numpy as jnp
from jax import monitoring
events = {"hits": 0, "misses": 0}
def listen(name, **kw):
    if name == "/jax/compilation_cache/cache_hits":
        events["hits"] += 1
    if name == "/jax/compilation_cache/cache_misses":
        events["misses"] += 1
monitoring.register_event_listener(listen)
directory = jax_cache.enable_compilation_cache(sys.argv[2])
f = jax.jit(lambda x: jnp.cumsum(jnp.sin(x) * 3.0) + 1.0)
value = float(f(jnp.arange(16, dtype=jnp.float32)).sum())
print(json.dumps({"dir": str(directory), "value": value, **events}))
"""


def _child(cache, flags):
    return run_cache_child(_CHILD, str(cache), timeout=120, XLA_FLAGS=flags)


def test_second_process_hits_the_cache(tmp_path):
    first = _child(tmp_path, "--xla_force_host_platform_device_count=2")
    assert first["misses"] >= 1 and first["hits"] == 0
    assert os.path.dirname(first["dir"]) == str(tmp_path)
    assert "-2dev-" in os.path.basename(first["dir"])  # one subdirectory per device count
    assert os.listdir(first["dir"])  # entries written
    second = _child(tmp_path, "--xla_force_host_platform_device_count=2")
    assert second["dir"] == first["dir"]
    assert second["hits"] >= 1 and second["misses"] == 0  # nothing compiled again
    assert second["value"] == first["value"]


def test_off_leaves_every_cache_off(monkeypatch):
    # POLYFLAP_JAX_CACHE=off (the suite's setting): neither JAX's cache nor cryssmex_jax's module
    # cache is turned on, so every compiled unit stays the plain jax.jit.
    from cryssmex_jax import _compiled
    from experiments._jax_cache import enable_compilation_cache

    monkeypatch.setenv("POLYFLAP_JAX_CACHE", "off")
    assert enable_compilation_cache() is None
    assert _compiled.cache_dir() is None
