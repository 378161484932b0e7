"""Checkpoints: resume == uninterrupted (in process and after SIGKILL), foreign checkpoints refused."""

import dataclasses
import json
import logging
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


@pytest.mark.slow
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
    """extract is init + step until a stop reason; the state is frozen."""
    events, cfg, full = case
    ctx, st = cx.init(events, cfg)
    reason = None
    while reason is None:
        nxt, reason = cx.step(ctx, st)
        assert nxt is st if reason is not None else nxt.iteration == st.iteration + 1
        st = nxt
    assert reason == full.stop_reason
    assert ctx.machine(st).to_json() == full.machine.to_json()
    assert st.history == full.history and st.iteration == full.iterations == len(st.history) - 1
    with pytest.raises(AttributeError):
        st.iteration = 0


def test_foreign_checkpoint_is_refused(case, tmp_path):
    events, cfg, _ = case
    with pytest.raises(_Stop):
        cx.extract(events, cfg, checkpoint_dir=tmp_path, progress=_stop_after(1))
    _, other, _ = make_case(4, 2)
    with pytest.raises(ValueError, match="event set differs") as e:
        cx.extract(other, cfg, checkpoint_dir=tmp_path)
    # names the directory and the way out
    assert str(e.value).startswith(f"checkpoint_dir {tmp_path}: ")
    assert str(e.value).endswith("(give another checkpoint_dir, or delete this one to start over)")
    (tmp_path / "a file").write_text("x")
    with pytest.raises(ValueError, match="a file, not a directory"):
        cx.extract(events, cfg, checkpoint_dir=tmp_path / "a file")
    with pytest.raises(ValueError, match="progress must be callable, got int"):
        cx.extract(events, cfg, None, 5)
    with pytest.raises(
        ValueError, match=r"config field 'split' differs \(checkpoint 'all', now 'weakest'\)"
    ):
        cx.extract(events, cx.ExtractConfig(split="weakest"), checkpoint_dir=tmp_path)
    # Capacity and chunking only change memory: accepted.
    cx.extract(events, cx.ExtractConfig(chunk_size=100), checkpoint_dir=tmp_path)


def test_a_checkpoint_saved_before_a_config_field_existed_resumes(case, tmp_path):
    """A config field the checkpoint's record lacks counts as its default: the run resumes to
    the uninterrupted machine, and a field set away from its default is still refused."""
    events, cfg, _ = case
    with pytest.raises(_Stop):
        cx.extract(events, cfg, checkpoint_dir=tmp_path, progress=_stop_after(1))
    (record,) = tmp_path.glob("*/meta/metadata")
    meta = json.loads(record.read_text())
    assert meta["config"].pop("next_state_fallback") == cx.ExtractConfig().next_state_fallback
    record.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"config field 'next_state_fallback' differs"):
        cx.extract(
            events, dataclasses.replace(cfg, next_state_fallback=False), checkpoint_dir=tmp_path
        )
    records = []
    resumed = cx.extract(events, cfg, checkpoint_dir=tmp_path, progress=records.append)
    assert records[0].iteration == 2  # from the saved step, not from iteration 0
    assert resumed.machine.to_json() == cx.extract(events, cfg).machine.to_json()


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


def _damage_data(step_dir):
    """Flip bytes in every array data file of a step (orbax's checksum then fails)."""
    files = [p for p in (step_dir / "state").rglob("*") if p.is_file() and p.parent.name == "d"]
    assert files
    for p in files:
        data = bytearray(p.read_bytes())
        for i in range(0, len(data), 7):
            data[i] ^= 0xFF
        p.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", ["data", "meta", "both", "all", "record"])
def test_damaged_steps_fall_back_to_the_latest_intact_one(case, tmp_path, caplog, capfd, damage):
    """Each damaged step after the latest intact one is named in one warning of ours and
    skipped; nothing reaches the user through absl (orbax's logger)."""
    events, cfg, full = case
    with pytest.raises(_Stop):
        cx.extract(events, cfg, checkpoint_dir=tmp_path, progress=_stop_after(3))
    if damage in ("data", "both"):
        _damage_data(tmp_path / "3")
    if damage in ("meta", "both"):
        (tmp_path / "2" / "meta" / "metadata").write_text("{not json")
    if damage == "all":
        for step in "321":
            (tmp_path / step / "meta" / "metadata").write_bytes(b"\x00\xff")
    if damage == "record":  # orbax's own record of the step
        (tmp_path / "3" / "_CHECKPOINT_METADATA").write_text("garbage{")
    bad = {
        "data": ["3"],
        "meta": ["2"],
        "both": ["3", "2"],
        "all": ["3", "2", "1"],
        "record": ["3"],
    }
    bad = bad[damage]
    capfd.readouterr()
    resumed = []
    with caplog.at_level("WARNING", logger="cryssmex_jax._checkpoint"):
        again = cx.extract(events, cfg, checkpoint_dir=tmp_path, progress=resumed.append)
    ours = [r for r in caplog.records if r.name == "cryssmex_jax._checkpoint"]
    warned = [r.getMessage() for r in ours if r.levelname == "WARNING"]
    absl = [r for r in caplog.records if r.name == "absl" and r.levelno >= logging.WARNING]
    assert [r.getMessage() for r in absl] == []
    assert "absl" not in capfd.readouterr().err
    if damage == "meta":  # step 3 is the latest and intact: step 2 is never read
        assert warned == [] and resumed[0].iteration == 4
    else:
        assert len(warned) == len(bad)
        for msg, step in zip(warned, bad, strict=True):
            assert str(tmp_path / step) in msg and "\n" not in msg
        if damage == "record":
            assert "_CHECKPOINT_METADATA is not JSON" in warned[0]
        # Resumed after the latest intact step (none intact: from the start, iteration 0).
        first = {"data": 3, "both": 2, "all": 0, "record": 3}[damage]
        assert resumed[0].iteration == first
    assert again.machine.to_json() == full.machine.to_json()
    assert again.history == full.history and again.stop_reason == full.stop_reason
