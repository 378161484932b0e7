"""The module cache of cryssmex_jax._compiled (issue 10 item 2): a compiled unit is stored as a
serialized executable and a later process (or a fresh unit) loads it instead of tracing, lowering
and compiling; damaged entries are recompiled and rewritten; off, a unit is the plain jit."""

import os

import jax.numpy as jnp
import numpy as np
import pytest
from support.cli import ROOT, run_cache_child

from cryssmex_jax import _compiled


def _unit():
    """A new function object each call (as in a new process: jax.jit shares its trace cache
    between wrappers of one function object); the module cache keys it by name."""

    def _kernel(a, b, scale, k):
        # A static argument, a Python scalar (weakly typed) and a tuple output: the shapes of
        # the extractor's calls.
        return jnp.cumsum(a * scale)[:k] + b.sum(), a.shape[0]

    return _compiled.cached_jit(_kernel, static_argnames="k")


@pytest.fixture
def module_cache(tmp_path):
    _compiled.set_cache_dir(tmp_path)
    try:
        yield tmp_path
    finally:
        _compiled.set_cache_dir(None)


def _entries(directory):
    return sorted(p for p in os.listdir(directory) if p.endswith(".jaxexe"))


def _call(unit):
    a = jnp.arange(8, dtype=jnp.float32)
    b = jnp.ones(3, jnp.float32)
    return unit(a, b, 3, k=5)


def _delta(before):
    after = _compiled.cache_stats()
    return {k: after[k] - before[k] for k in ("hits", "misses", "bad", "written")}


def test_off_is_the_plain_jit(tmp_path):
    assert _compiled.cache_dir() is None  # the suite runs with the module cache off
    unit = _unit()
    before = _compiled.cache_stats()
    out = _call(unit)
    assert _delta(before) == {"hits": 0, "misses": 0, "bad": 0, "written": 0}
    assert unit._cache_size() == 1  # the jit's own cache
    expected = np.cumsum(np.arange(8, dtype=np.float32) * 3)[:5] + 3
    np.testing.assert_array_equal(np.asarray(out[0]), expected)
    assert not os.listdir(tmp_path)


def test_a_fresh_unit_loads_the_entry(module_cache):
    before = _compiled.cache_stats()
    first = _call(_unit())
    assert _delta(before) == {"hits": 0, "misses": 1, "bad": 0, "written": 1}
    (entry,) = _entries(module_cache)
    assert entry.startswith("_kernel-")
    # A new unit (as in a new process) loads the file: nothing traced or compiled.
    before = _compiled.cache_stats()
    unit = _unit()
    second = _call(unit)
    assert _delta(before) == {"hits": 1, "misses": 0, "bad": 0, "written": 0}
    assert unit._jit._cache_size() == 0  # the jit never traced
    np.testing.assert_array_equal(np.asarray(second[0]), np.asarray(first[0]))
    assert int(second[1]) == int(first[1]) == 8
    # Another static value or shape is another entry.
    unit(jnp.arange(8, dtype=jnp.float32), jnp.ones(3, jnp.float32), 3, k=6)
    unit(jnp.arange(9, dtype=jnp.float32), jnp.ones(3, jnp.float32), 3, k=5)
    assert len(_entries(module_cache)) == 3


def test_program_log_lists_each_program_once_with_how_it_was_made(module_cache):
    """The benchmark's program table (issue 10): one row per program of the module-cache path,
    compiled (lower and XLA seconds) or loaded (load seconds), with its static arguments and
    argument shapes; with profile_programs on, its runs are timed and counted."""
    start = len(_compiled.program_log())
    _call(_unit())
    unit = _unit()  # as in a new process: loads the entry
    _compiled.profile_programs(True)
    try:
        _call(unit)
        _call(unit)
    finally:
        _compiled.profile_programs(False)
    compiled, loaded = _compiled.program_log()[start:]
    assert compiled["made"] == "compiled" and loaded["made"] == "loaded"
    assert compiled["compile_s"] > 0 and compiled["load_s"] == 0
    assert loaded["load_s"] > 0 and loaded["compile_s"] == loaded["lower_s"] == 0
    for row in (compiled, loaded):
        assert row["unit"] == "_kernel" and row["static"] == {"k": 5}
        assert row["shapes"] == [[3], [8]]
    assert compiled["calls"] == 0 and loaded["calls"] == 2 and loaded["run_s"] > 0


def test_a_static_argument_passed_by_position(module_cache):
    # Machine.quantize passes its static chunk by position; the loaded executable takes the
    # dynamic arguments only, so the wrapper must recognise the static one by its place.
    a = jnp.arange(8, dtype=jnp.float32)
    b = jnp.ones(3, jnp.float32)
    by_name = _call(_unit())
    before = _compiled.cache_stats()
    by_place = _unit()(a, b, 3, 5)
    assert _delta(before) == {"hits": 1, "misses": 0, "bad": 0, "written": 0}  # the same entry
    np.testing.assert_array_equal(np.asarray(by_place[0]), np.asarray(by_name[0]))
    by_place_kw = _unit()(a, b, scale=3, k=5)
    np.testing.assert_array_equal(np.asarray(by_place_kw[0]), np.asarray(by_name[0]))


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage"])
def test_a_damaged_entry_is_recompiled_and_rewritten(module_cache, damage):
    expected = np.asarray(_call(_unit())[0])
    (entry,) = _entries(module_cache)
    path = module_cache / entry
    data = path.read_bytes()
    if damage == "truncate":
        damaged = data[: len(data) // 2]
    elif damage == "flip":
        damaged = data[:-10] + bytes([data[-10] ^ 0xFF]) + data[-9:]
    else:
        damaged = b"not an entry"
    path.write_bytes(damaged)
    before = _compiled.cache_stats()
    out = _call(_unit())
    assert _delta(before) == {"hits": 0, "misses": 1, "bad": 1, "written": 1}
    np.testing.assert_array_equal(np.asarray(out[0]), expected)
    assert path.read_bytes() != damaged  # rewritten (the executable's bytes vary per compile)
    before = _compiled.cache_stats()
    _call(_unit())
    assert _delta(before)["hits"] == 1


def test_key_includes_the_package_source(module_cache, monkeypatch):
    _call(_unit())
    # An edited package (another source digest) must not load the old executable.
    monkeypatch.setattr(_compiled, "source_digest", lambda: "0123456789abcdef")
    before = _compiled.cache_stats()
    _call(_unit())
    assert _delta(before) == {"hits": 0, "misses": 1, "bad": 0, "written": 1}
    assert len(_entries(module_cache)) == 2


# A small extraction in a fresh process with the project's caches on; prints the machine and
# counters.
_CHILD = r"""
import numpy as np
directory = jax_cache.enable_compilation_cache(sys.argv[2])
sys.path.insert(0, sys.argv[3])
import cryssmex_jax as cx
from cryssmex_jax import _compiled
from _cx_util import ground_truth, sample
gt = ground_truth(3, 3, 2, 2, 2)
states, inputs, outputs, _ = sample(gt, np.random.default_rng(0), 40, 20)
r = cx.extract(cx.Events.from_sequences(states, inputs, outputs), cx.ExtractConfig(max_iterations=1))
# Machine.quantize (a unit with a static argument passed by position) through the cache too.
q = r.machine.quantize(np.concatenate(states)).tolist()
print(json.dumps({"dir": str(_compiled.cache_dir()), "machine": r.machine.to_json(),
                  "stop": r.stop_reason, "q": q, **_compiled.cache_stats()}))
"""


def _child(cache):
    return run_cache_child(_CHILD, str(cache), str(ROOT / "tests" / "cryssmex_jax"))


@pytest.mark.slow
def test_second_process_loads_every_unit_and_gives_the_same_machine(tmp_path):
    first = _child(tmp_path)
    assert first["misses"] >= 4 and first["hits"] == 0 and first["bad"] == 0
    assert first["written"] == first["misses"]
    assert os.path.dirname(os.path.dirname(first["dir"])) == str(tmp_path)  # per-setup subdir
    assert len(_entries(first["dir"])) == first["misses"]
    second = _child(tmp_path)
    assert second["dir"] == first["dir"]
    assert second["hits"] == first["misses"] and second["misses"] == 0  # nothing compiled
    assert second["machine"] == first["machine"]
    assert second["stop"] == first["stop"]
    assert second["q"] == first["q"] and len(set(first["q"])) >= 2


# A unit in a fresh process with JAX's persistent cache on and the module cache on or off.
_SMALL_CHILD = r"""
import jax.numpy as jnp
jax_cache.enable_compilation_cache(sys.argv[2])
from cryssmex_jax import _compiled
if sys.argv[3] == "jax-only":
    _compiled.set_cache_dir(None)
def kernel(v):
    return jnp.sort(v * jnp.arange(v.shape[0], dtype=jnp.float32))[::-1].cumsum()
out = _compiled.cached_jit(kernel)(jnp.linspace(0, 1, 1000, dtype=jnp.float32))
print(json.dumps({"value": float(out[-1]), **_compiled.cache_stats()}))
"""


def _small_child(cache, mode):
    return run_cache_child(_SMALL_CHILD, str(cache), mode, timeout=300)


def test_entry_written_after_a_jax_cache_hit_runs(tmp_path):
    # The program is in JAX's persistent cache before the module cache sees it. An executable
    # JAX loaded from its cache re-serializes into an entry that fails when run (XLA CPU), so
    # the module cache compiles afresh; the third process loads and runs that entry.
    first = _small_child(tmp_path, "jax-only")
    second = _small_child(tmp_path, "module")
    assert second["misses"] == 1 and second["written"] == 1
    third = _small_child(tmp_path, "module")
    assert third["hits"] == 1 and third["misses"] == 0
    assert first["value"] == second["value"] == third["value"]


def test_crowded_process_releases_its_programs_and_reloads_them(module_cache, monkeypatch):
    """Near the kernel's memory-mapping limit the units drop their executables (and JAX its
    caches: replaced by a recorder here, so the rest of the suite keeps its compiled programs)
    and the next call loads the unit again from the module cache, same result."""
    cleared = []
    monkeypatch.setattr(_compiled.jax, "clear_caches", lambda: cleared.append(1))
    unit = _unit()
    want = _call(unit)
    monkeypatch.setattr(_compiled, "_map_pressure", lambda: 0.1)
    assert not _compiled.release_if_crowded() and not cleared
    monkeypatch.setattr(_compiled, "_map_pressure", lambda: 0.9)
    before = _compiled.cache_stats()
    assert _compiled.release_if_crowded() and cleared
    assert len(unit._loaded) == 0  # nothing held: the loaded executable is gone
    monkeypatch.setattr(_compiled, "_map_pressure", lambda: 0.1)
    got = _call(unit)
    np.testing.assert_array_equal(np.asarray(got[0]), np.asarray(want[0]))
    after = _compiled.cache_stats()
    assert after["released"] == before["released"] + 1
    assert after["hits"] >= before["hits"] + 1 and after["misses"] == before["misses"]


def test_map_pressure_reads_this_process():
    assert 0.0 < _compiled._map_pressure() < _compiled.MAP_SHARE  # a test process is far below


# A library user's process: no cache call at all (POLYFLAP_JAX_CACHE unset, the cache directory
# under XDG_CACHE_HOME); the first compiled call turns both caches on.
_DEFAULT_CHILD = r"""
import numpy as np
import cryssmex_jax as cx
from cryssmex_jax import _compiled
m = cx.Machine(kind=[1, 2, 2], mv_start=[0, 0, 0], mv_count=[2, 0, 0],
               vectors=[[0.0, 0.0], [1.0, 1.0]], child=[1, 2],
               transitions=cx.Transitions(q=[0], x=[0], y=[0], next_q=[1], count=[1]),
               n_inputs=1, n_outputs=1, capacity=4)
q = m.quantize(np.array([[0.1, 0.0], [0.9, 1.0]])).tolist()
print(json.dumps({"dir": str(_compiled.cache_dir()), "q": q,
                  "jax_dir": str(jax.config.jax_compilation_cache_dir), **_compiled.cache_stats()}))
"""


def test_library_use_turns_the_caches_on_by_default(tmp_path):
    first = run_cache_child(_DEFAULT_CHILD, timeout=300, XDG_CACHE_HOME=str(tmp_path))
    base = tmp_path / "polyflap-automata" / "jax"
    assert os.path.dirname(first["dir"]) == first["jax_dir"]
    assert os.path.dirname(first["jax_dir"]) == str(base)
    assert first["misses"] == 1 and first["written"] == 1 and first["q"] == [0, 1]
    second = run_cache_child(_DEFAULT_CHILD, timeout=300, XDG_CACHE_HOME=str(tmp_path))
    assert second["hits"] == 1 and second["misses"] == 0 and second["q"] == [0, 1]
