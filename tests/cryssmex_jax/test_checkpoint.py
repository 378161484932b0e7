"""Checkpoints: resume == uninterrupted (in process and after SIGKILL), foreign checkpoints refused."""

import os
import signal
import subprocess
import sys
import time

import pytest
from _cx_util import kill_case, make_case

import cryssmex_jax as cx


class _Stop(Exception):
    pass


def _stop_after(n):
    def progress(record):
        if record.iteration >= n:
            raise _Stop

    return progress


@pytest.fixture(scope="module")
def case():
    _, events, _ = make_case(2, 2)
    cfg = cx.ExtractConfig()
    return events, cfg, cx.extract(events, cfg)


def test_resume_equals_uninterrupted(case, tmp_path):
    events, cfg, full = case
    assert full.iterations >= 4
    with pytest.raises(_Stop):
        cx.extract(events, cfg, checkpoint_dir=tmp_path, progress=_stop_after(2))
    steps = sorted(int(p.name) for p in tmp_path.iterdir() if p.name.isdigit())
    assert steps == [1, 2]
    resumed = []
    again = cx.extract(events, cfg, checkpoint_dir=tmp_path, progress=resumed.append)
    assert [r.iteration for r in resumed] == list(range(3, full.iterations + 1))
    assert again.machine.to_json() == full.machine.to_json()
    assert again.history == full.history and again.stop_reason == full.stop_reason
    # Only the last few steps are kept.
    steps = sorted(int(p.name) for p in tmp_path.iterdir() if p.name.isdigit())
    assert steps == list(range(full.iterations - 2, full.iterations + 1))
    # A finished directory resumes to the same answer without new iterations.
    assert (
        cx.extract(events, cfg, checkpoint_dir=tmp_path).machine.to_json() == full.machine.to_json()
    )


def test_init_and_step_are_the_loop(case):
    """extract is init + step until a stop reason (issue 13 item 2); the state is frozen."""
    events, cfg, full = case
    ctx = cx.ExtractContext.build(events, cfg)
    st = cx.extract_init(events, cfg, ctx)
    while not isinstance(nxt := cx.extract_step(ctx, st), str):
        assert nxt.iteration == st.iteration + 1
        st = nxt
    assert nxt == full.stop_reason
    assert st.history == full.history and st.iteration == full.iterations == len(st.history) - 1
    with pytest.raises(AttributeError):
        st.iteration = 0


def test_foreign_checkpoint_is_refused(case, tmp_path):
    events, cfg, _ = case
    with pytest.raises(_Stop):
        cx.extract(events, cfg, checkpoint_dir=tmp_path, progress=_stop_after(1))
    _, other, _ = make_case(4, 2)
    with pytest.raises(ValueError, match="event set differs"):
        cx.extract(other, cfg, checkpoint_dir=tmp_path)
    with pytest.raises(
        ValueError, match=r"config field 'split' differs \(checkpoint 'all', now 'weakest'\)"
    ):
        cx.extract(events, cx.ExtractConfig(split="weakest"), checkpoint_dir=tmp_path)
    # Capacity and chunking only change memory: accepted.
    cx.extract(events, cx.ExtractConfig(chunk_size=100), checkpoint_dir=tmp_path)


@pytest.mark.slow
def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    events, cfg = kill_case()
    full = cx.extract(events, cfg)
    assert full.iterations >= 4
    ckpt = tmp_path / "ckpt"
    script = os.path.join(os.path.dirname(__file__), "_cx_kill_script.py")
    log = open(tmp_path / "log.txt", "w")  # noqa: SIM115 (closed in finally)
    proc = subprocess.Popen([sys.executable, script, str(ckpt)], stdout=log, stderr=log)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            if ckpt.exists() and any(p.name.isdigit() and int(p.name) >= 2 for p in ckpt.iterdir()):
                break
            assert proc.poll() is None, (tmp_path / "log.txt").read_text()
            time.sleep(0.05)
        else:
            pytest.fail("no checkpoint appeared")
        time.sleep(0.15)  # land somewhere inside a later iteration or save
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
    assert proc.returncode == -signal.SIGKILL
    steps = [int(p.name) for p in ckpt.iterdir() if p.name.isdigit()]
    assert max(steps) < full.iterations  # really interrupted
    resumed = cx.extract(events, cfg, checkpoint_dir=ckpt)
    assert resumed.machine.to_json() == full.machine.to_json()
    assert resumed.history == full.history
