"""experiments.rundir.RunDir: the exclusive lock (real second processes), the one CLI on a run dir."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time

import pytest
from support.cli import ROOT, SMOKE, cli_env, run_cli

from experiments import RunDir, RunDirError, RunDirLocked


def test_second_process_on_a_locked_run_dir_exits_naming_the_holder(smoke):
    """While this process holds the lock, the CLI on the same directory refuses (exit 2),
    names this pid, and writes nothing."""
    _, out, _ = smoke

    def files():
        return {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.name != ".lock"}

    before = files()
    with RunDir(out).locked():
        r = run_cli(["run", str(SMOKE), "--out", str(out)], cli_env())
    assert r.returncode == 2, r.stderr[-2000:]
    assert f"in use by process {os.getpid()}" in r.stderr and str(out) in r.stderr
    assert files() == before
    # released with the block: the same process (and any other) can take it again
    with RunDir(out).locked():
        pass


def test_lock_in_the_same_process_is_refused_too(tmp_path):
    with RunDir(tmp_path / "r").locked(), pytest.raises(RunDirLocked) as e:  # noqa: SIM117
        with RunDir(tmp_path / "r").locked():
            pass
    assert e.value.pid == os.getpid()


def test_a_killed_holder_leaves_the_lock_free(tmp_path):
    """flock dies with its process: SIGKILL the holder, the directory is usable at once."""
    d = tmp_path / "r"
    code = (
        "import sys, time; from experiments.rundir import RunDir\n"
        "with RunDir(sys.argv[1]).locked():\n"
        "    print('locked', flush=True); time.sleep(600)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(d)],
        cwd=ROOT,
        env=cli_env(),
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(RunDirLocked, match=f"process {proc.pid}"), RunDir(d).locked():
            pass
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        proc.stdout.close()
    deadline = time.monotonic() + 10
    while True:
        try:
            with RunDir(d).locked():
                break
        except RunDirLocked:
            assert time.monotonic() < deadline, "the kernel did not release the lock"
            time.sleep(0.05)


def test_writes_need_the_lock_and_bookkeeping_does_not_make_a_run_dir(tmp_path):
    rd = RunDir(tmp_path / "r")
    with pytest.raises(RuntimeError, match="without holding its lock"):
        rd.write_text("x.txt", "no")
    with rd.locked():
        rd.write_text("x.txt", "yes")
    # x.txt without config.json: not a run directory any more (the .lock file alone is fine)
    with pytest.raises(RunDirError, match="not a run directory"), rd.locked():
        pass
    (tmp_path / "r" / "x.txt").unlink()
    with rd.locked():
        pass


def test_run_subcommand_equals_the_short_form(smoke):
    _, out, _ = smoke
    r = run_cli(["run", str(SMOKE), "--out", str(out)], cli_env())
    assert r.returncode == 0, r.stderr[-2000:]
    assert "reused: simulate, events, extract, evaluate, report" in r.stdout
    short = run_cli([str(SMOKE), "--out", str(out)], cli_env())
    assert short.returncode == 0, short.stderr[-2000:]
    assert short.stdout == r.stdout  # the same run directory, reused the same way
    r = run_cli(["--help"], cli_env())
    assert r.returncode == 0 and "rank RUN_DIR" in r.stdout and "compare RUN_DIR" in r.stdout


def test_a_config_stored_before_a_field_existed_reads_as_its_default(tmp_path):
    """A stored config.json that lacks a key (written before the field existed) is that key at
    its default: the run directory is accepted; a key that differs, or that the request sets
    away from the default, is still refused by name."""
    import json

    from experiments.config import load_config

    config = load_config(SMOKE)
    rd = RunDir(tmp_path / "r")
    with rd.locked():
        rd.prepare(config)
    stored = tmp_path / "r" / "config.json"
    old = json.loads(stored.read_text())
    del old["encoding"]["angle_bin_deg"], old["extract"]["next_state_fallback"]
    stored.write_text(json.dumps(old))
    with rd.locked():
        rd.prepare(config)  # accepted, and stored again in full
    assert json.loads(stored.read_text())["encoding"]["angle_bin_deg"] == 10
    stored.write_text(json.dumps(old))
    other = dataclasses.replace(
        config, encoding=dataclasses.replace(config.encoding, angle_bin_deg=5)
    )
    with (
        pytest.raises(
            RunDirError, match=r"differs from the requested one in encoding\.angle_bin_deg"
        ),
        rd.locked(),
    ):
        rd.prepare(other)


def test_a_stored_dataset_under_another_encoding_is_re_encoded_not_simulated(
    smoke, tmp_path, monkeypatch
):
    """The simulate stage on a run directory whose dataset.npz holds the same pushes under
    another [encoding]: re-encoded and written back, no simulation; the rerun reuses it."""
    import shutil

    import numpy as np

    import mjx_polyflap as mp
    from experiments.stages import simulate

    config, out, _ = smoke
    enc = dataclasses.replace(config.encoding, time_step=False, contact_phase=True)
    other = dataclasses.replace(config, encoding=enc)
    rd = RunDir(tmp_path / "r")
    with rd.locked():
        rd.prepare(other)
    shutil.copy(out / "dataset.npz", tmp_path / "r" / "dataset.npz")
    monkeypatch.setattr(mp, "simulate", lambda *a, **k: pytest.fail("must not simulate"))
    with rd.locked():
        ds, reused = simulate.run(other, rd)
        assert not reused and ds.config == other.sim_config()
        stored = mp.load_dataset(tmp_path / "r" / "dataset.npz")
        assert stored.config == other.sim_config()
        want, n = mp.encode_inputs(ds.actions, ds.length, enc, other.push, other.scene)
        np.testing.assert_array_equal(stored.inputs, want[:, : stored.inputs.shape[1]])
        assert stored.n_input_symbols == n
        np.testing.assert_array_equal(stored.poses, mp.load_dataset(out / "dataset.npz").poses)
        assert simulate.run(other, rd)[1]  # reused as it is now
        physics = dataclasses.replace(other, push=dataclasses.replace(other.push, settle=2.0))
        assert simulate.load_dataset_for(physics, tmp_path / "r" / "dataset.npz") is None
