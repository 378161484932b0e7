"""The JAX contract of the MJX rollout: jit == no-jit on one push, vmap == loop, 1 device == 2
devices, no retrace/recompilation on a second call, frames beyond ``n_active`` are not simulated;
non-finite pushes are flagged; backend "auto" picks native on CPU-only JAX and says so."""

import functools
import logging
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_polyflap as mp
from mjx_polyflap import _simulate
from tests.mjx_polyflap._sim_util import (
    SHORT_ACTIONS,
    SHORT_PUSH,
    short_config,
    short_mjx,
    short_mjx_compiles,
    short_native,
)

# One jitted single-push rollout of the short protocol (8 frames of 50 substeps) shared by every
# test below (one compile); tests that need fewer frames pass ``n_active``.
_KW = dict(distance=0.2, n_frames=8, substeps=50)
_ONE_JIT = jax.jit(functools.partial(mp.rollout, **_KW))


def _model_and_line(i: int = 0, n_active: int = 2):
    cfg = short_config()
    mx, d0 = _simulate._device_model(cfg.scene, jax.devices()[0].id)
    lines = mp.push_lines(cfg.scene, SHORT_PUSH, SHORT_ACTIONS)
    args = [jnp.asarray(lines[k][i], jnp.float32) for k in ("start", "direction", "duration")]
    return mx, d0, [*args, jnp.int32(n_active)]


@pytest.mark.slow
def test_jit_equals_no_jit_on_one_push():
    # no-jit: the rollout called as plain Python (its lax.scan/fori_loop still lower as loops,
    # as in optax's jit-vs-no-jit tests); fully op-by-op eager MJX takes minutes per step batch.
    mx, d0, args = _model_and_line(0)
    with _simulate._mjx_numerics():
        q_jit, _, ok_jit = _ONE_JIT(mx, d0, *args)
        q_eager, _, ok_eager = mp.rollout(mx, d0, *args, **_KW)
    assert bool(ok_jit) and bool(ok_eager)
    np.testing.assert_allclose(np.asarray(q_jit), np.asarray(q_eager), atol=1e-5)


@pytest.mark.slow
def test_vmap_equals_loop_and_shapes():
    ds = short_mjx(2)  # batched: vmap over the 4 pushes (one chunk)
    n_frames = ds.poses.shape[1] - 1
    assert n_frames == _KW["n_frames"]  # the shared single-push program runs the whole push
    for i in range(len(SHORT_ACTIONS)):
        mx, d0, args = _model_and_line(i, n_frames)
        with _simulate._mjx_numerics():
            q, _, ok = _ONE_JIT(mx, d0, *args)
        assert bool(ok)
        q = np.asarray(q, np.float64)
        # The unbatched and the vmapped program differ in the last float32 bits (XLA vectorises
        # them differently); contact dynamics then amplify that, so the bound is tight before
        # contact (first 0.1 s: with the 2 dt contact time constant the fast short pushes touch
        # the flap before 0.2 s) and a few mm over the whole push, with the same outcome.
        np.testing.assert_allclose(q[:2, :3], ds.poses[i, :2, :3], atol=1e-5)
        np.testing.assert_allclose(q[:, :3], ds.poses[i, :, :3], atol=5e-3)
        tilt = mp.tilt_from_qpos(q)
        # (2 dt contacts: the 3x-speed pushes rock, and one rocking frame differed by 0.051 rad)
        np.testing.assert_allclose(tilt, ds.tilt[i], atol=6e-2)
    assert ds.poses.shape == (4, n_frames + 1, 6) and ds.inputs.shape == (4, n_frames)


@pytest.mark.slow
def test_one_device_equals_two_devices():
    assert len(jax.devices()) == 2
    one, two = short_mjx(1), short_mjx(2)
    for name, a in one.arrays().items():
        np.testing.assert_array_equal(a, two.arrays()[name], err_msg=name)
    assert one.content_hash == two.content_hash


_EVENTS: list[str] = []
_WATCHED = ("/jax/core/compile/backend_compile_duration", "/jax/core/compile/jaxpr_trace_duration")
jax.monitoring.register_event_duration_secs_listener(
    lambda name, _secs, **_kw: _EVENTS.append(name) if name in _WATCHED else None
)


@pytest.mark.slow
def test_second_call_does_not_recompile():
    short_mjx(2)
    _EVENTS.clear()
    again = mp.simulate(short_config(), progress=False)  # same shapes, fresh ScenarioConfig object
    assert _EVENTS == []  # neither a trace nor an XLA backend compile
    assert again.content_hash == short_mjx(2).content_hash  # deterministic


def test_batches_are_as_small_as_the_fewest_batches_allow():
    """Local batch size: fewest batches of <= chunk_size, then the least padding (it replaced
    chunk_layout, whose chunks of chunk_size x devices padded every speed group to a multiple of
    the device count)."""
    assert _simulate.batch_size([5], 2) == 2
    assert _simulate.batch_size([3], 2) == 2
    assert _simulate.batch_size([1], 64) == 1
    assert _simulate.batch_size([4, 0, 0], 2) == 2
    assert _simulate.batch_size([42, 33, 53], 32) == 27  # the agreement sample: 162, not 192
    assert _simulate.batch_size([1098] * 3, 64) == 61  # the full grid: 18 batches per speed
    for counts, chunk in (([42, 33, 53], 32), ([7, 30, 1], 8), ([1098] * 3, 64)):
        b = _simulate.batch_size(counts, chunk)
        fewest = sum(-(-c // chunk) for c in counts)
        assert b <= chunk and sum(-(-c // b) for c in counts) == fewest
        assert sum(-(-c // (b - 1)) for c in counts) > fewest  # one smaller needs more batches


def test_one_compile_per_device():
    """The batched rollout compiles once per device for all chunks of a run (the chunks share one
    shape); counted while short_mjx(2) ran first in this process (IK compiles are not counted)."""
    compiled = [name for name in short_mjx_compiles() if "rollout" in name]
    assert len(compiled) == len(jax.devices()), compiled
    key = (short_config().scene, "float32", 0.2, 8, 50, 2)  # scene, dtype, line, frames, batch
    assert sorted(_simulate._EXECUTABLES[key]) == [d.id for d in jax.devices()]


def test_short_pushes_match_native():
    mjx, native = short_mjx(2), short_native()
    # 3x the protocol speed here, float32 MJX: contact divergence grows faster than in the real
    # protocol (see test_sim_agreement for the stated tolerance over the first second). The
    # stiffer 2 dt contacts moved the largest difference from < 5 mm to 5.1 mm (measured).
    np.testing.assert_allclose(mjx.poses[..., :3], native.poses[..., :3], atol=7e-3)
    np.testing.assert_array_equal(mjx.outcome, native.outcome)


@pytest.mark.slow
def test_rollout_flags_non_finite():
    mx, d0, args = _model_and_line(0)
    args[1] = jnp.full((3,), jnp.nan, jnp.float32)  # a NaN push direction
    with _simulate._mjx_numerics():
        _, _, ok = _ONE_JIT(mx, d0, *args)
    assert not bool(ok)


def test_frames_beyond_n_active_repeat_the_last_state():
    mx, d0, args = _model_and_line(0)
    with _simulate._mjx_numerics():
        q_all, _, _ = _ONE_JIT(mx, d0, *args)  # 2 frames
        q_one, v_one, ok = _ONE_JIT(mx, d0, *args[:3], jnp.int32(1))  # same program, 1 frame
    assert bool(ok)
    np.testing.assert_array_equal(np.asarray(q_one[:2]), np.asarray(q_all[:2]))
    np.testing.assert_array_equal(np.asarray(q_one[2]), np.asarray(q_one[1]))
    np.testing.assert_array_equal(np.asarray(v_one[2]), np.asarray(v_one[1]))
    assert not np.array_equal(np.asarray(q_all[2]), np.asarray(q_all[1]))  # the finger moved


def test_chunks_hold_one_speed_each():
    speeds = np.array([2, 0, 2, 1, 0, 2, 2])
    plan = _simulate.chunk_plan(speeds, 2)
    assert [(s, ids.tolist()) for s, ids in plan] == [
        (0, [1, 4]),
        (1, [3]),
        (2, [0, 2]),
        (2, [5, 6]),
    ]


def test_auto_backend_is_native_on_cpu_and_logged(caplog):
    assert mp.resolve_backend("auto")[0] == "mujoco"
    gpu = types.SimpleNamespace(platform="gpu")
    backend, why = mp.resolve_backend("auto", [gpu])
    assert backend == "mjx" and "gpu" in why
    assert mp.resolve_backend("mjx")[0] == "mjx"
    cfg = short_config("auto")
    with caplog.at_level(logging.INFO, logger="mjx_polyflap"):
        ds = mp.simulate(cfg, progress=False)
    assert ds.metadata["backend"] == "mujoco"
    assert any(
        "on mujoco" in r.getMessage() and "only CPU" in r.getMessage() for r in caplog.records
    )
    np.testing.assert_array_equal(ds.poses, short_native().poses)


def test_simulate_excludes_failed_pushes(monkeypatch):
    real = _simulate.run_native

    def poisoned(*a, **k):
        out = real(*a, **k)
        out["qpos"][1, 3:, 0] = np.nan
        out["finite"][1] = False
        return out

    monkeypatch.setattr(_simulate, "run_native", poisoned)
    with pytest.warns(UserWarning, match=r"1 push went non-finite and is flagged .*\(13, 2, 80\)"):
        ds = mp.simulate(short_config("mujoco"), progress=False)
    assert len(ds) == 3 and ds.failed == [(13, 2, 80)]
    assert ds.excluded == [((13, 2, 80), "non-finite")]
    assert np.isfinite(ds.poses).all()
