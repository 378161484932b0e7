"""Units as tasks (experiments.cluster): in-process by default; on a 2-worker local Dask cluster
the same bytes, a SIGKILLed worker's task rescheduled, clear errors for an unreachable scheduler
or a worker without the run directory, and the driver's lock still refusing a second run."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from support.cli import ROOT, SMOKE, cli_env, run_and_interrupt

import mjx_polyflap as mp
from experiments import load_config, run
from experiments.cli import main
from experiments.cluster import ClusterError, cluster, map_units, task_dir
from experiments.cluster.units import fold_unit
from experiments.rundir import RunDir, RunDirError, RunDirLocked

# What the run computes (extraction.json and timings.json also hold seconds).
COMPARED = ("machine.json", "evaluation.json", "folds/0/machine.json", "folds/1/machine.json")


def _same_bytes(a: Path, b: Path) -> None:
    names = [*COMPARED, *(str(p.relative_to(a)) for p in a.glob("folds/*/scores.json"))]
    for name in sorted(set(names)):
        assert (b / name).read_bytes() == (a / name).read_bytes(), name


def _square(config, run_dir, unit, **local):
    return (config, unit * unit, local)


def test_in_process_units_run_in_order_without_importing_dask():
    code = (
        "import sys; from experiments.cluster import map_units; "
        "from tests.experiments.test_tasks import _square; "
        "out = map_units(_square, 'c', '.', [3, 1, 2], hook=7); "
        "assert out == [('c', 9, {'hook': 7}), ('c', 1, {'hook': 7}), ('c', 4, {'hook': 7})], out; "
        "assert 'distributed' not in sys.modules and 'dask' not in sys.modules"
    )
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'tests'}"}
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True)
    assert r.returncode == 0, r.stderr.decode()[-2000:]


def test_unit_refuses_a_missing_or_foreign_run_directory(tmp_path, smoke):
    config, out, _ = smoke
    with pytest.raises(RunDirError, match=str(tmp_path / "absent")):
        task_dir(config, tmp_path / "absent")
    other = tmp_path / "other"
    other.mkdir()
    (other / "config.json").write_text("{}\n")
    with pytest.raises(RunDirError, match="another run"):
        task_dir(config, other)
    assert task_dir(config, out).path == out


def test_cluster_options_are_checked_before_starting():
    with pytest.raises(ClusterError, match="--workers"):
        cluster(workers=0).__enter__()
    with pytest.raises(ClusterError, match="give one"):
        cluster(workers=1, scheduler="tcp://127.0.0.1:1").__enter__()
    with cluster() as executor:
        assert executor is None


def test_cli_refuses_a_bad_worker_count_with_exit_2(tmp_path, capsys):
    assert main(["run", str(SMOKE), "--out", str(tmp_path / "run"), "--workers", "0"]) == 2
    assert "--workers" in capsys.readouterr().err


@pytest.mark.cluster
@pytest.mark.slow
def test_unreachable_scheduler_exits_2_naming_the_address(tmp_path, capsys):
    address = "tcp://127.0.0.1:9"
    code = main(["run", str(SMOKE), "--out", str(tmp_path / "run"), "--scheduler", address])
    assert code == 2
    assert address in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.fixture(scope="module")
def client():
    pytest.importorskip("distributed")
    with cluster(workers=2) as c:
        yield c


@pytest.mark.slow
@pytest.mark.cluster
def test_two_workers_write_the_in_process_bytes(tmp_path, smoke, client):
    _, ref, _ = smoke
    out = tmp_path / "run"
    summary = run(load_config(SMOKE), out, executor=client)
    assert summary.n_states >= 1
    _same_bytes(ref, out)


@pytest.mark.cluster
def test_worker_without_the_run_directory_names_the_path(tmp_path, smoke, client):
    config, _, _ = smoke
    missing = tmp_path / "not-shared"
    with pytest.raises(RunDirError, match=str(missing / "config.json")):
        map_units(fold_unit, config, missing, [0], executor=client)


def _run_dir_of(config, run_dir, unit):
    return str(run_dir)


@pytest.mark.cluster
def test_tasks_get_the_run_directory_as_an_absolute_path(tmp_path, client, monkeypatch):
    """A worker started in another directory (a cluster's) must find a relative --out."""
    monkeypatch.chdir(tmp_path)
    assert (
        map_units(_run_dir_of, None, "runs/x", [0, 1], executor=client)
        == [str(tmp_path / "runs" / "x")] * 2
    )


@pytest.mark.cluster
def test_driver_lock_refuses_a_second_run_on_the_directory(tmp_path, smoke, client):
    config, _, _ = smoke
    out = tmp_path / "run"
    with RunDir(out).locked(), pytest.raises(RunDirLocked, match=str(os.getpid())):
        run(config, out, executor=client)


def _busy_worker_pid(client, key_prefix: str) -> int | None:
    for address, keys in client.processing().items():
        if any(str(k).startswith(key_prefix) for k in keys):
            return client.run(os.getpid, workers=[address])[address]
    return None


@pytest.mark.slow
@pytest.mark.cluster
def test_killed_worker_task_is_rescheduled_and_the_run_ends_identical(tmp_path, smoke, client):
    config, ref, _ = smoke
    out = tmp_path / "run"
    shutil.copytree(ref, out)  # simulate, events, extract reused: the folds run as tasks
    shutil.rmtree(out / "folds")
    for name in ("evaluation.json", "summary.json", "report.md"):
        (out / name).unlink()
    client.restart()  # cold workers: compiling keeps a fold busy long enough to be killed in it
    result: dict = {}
    thread = threading.Thread(
        target=lambda: result.update(summary=run(config, out, executor=client))
    )
    thread.start()
    killed = None
    deadline = time.monotonic() + 240
    while killed is None and thread.is_alive() and time.monotonic() < deadline:
        if any((out / "folds").glob("*/checkpoints")):  # a fold has started extracting
            time.sleep(1.0)  # well inside its first iteration (compiling on a cold worker)
            killed = _busy_worker_pid(client, "fold_unit-")
            if killed is not None:
                os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    thread.join(300)
    assert killed is not None, "no worker was killed inside a fold"
    assert "summary" in result, "the run did not finish after the kill"
    assert killed not in client.run(os.getpid).values()
    _same_bytes(ref, out)


@pytest.mark.slow
@pytest.mark.cluster
def test_sweep_members_as_tasks_reuse_the_first_members_pushes(tmp_path, smoke, client):
    from experiments.sweep import load_sweep, run_sweep

    _, ref, _ = smoke
    path = tmp_path / "sweep.toml"
    path.write_text(SMOKE.read_text() + '\n[sweep]\n"encoding.position" = [false, true]\n')
    out = tmp_path / "sweep"
    result = run_sweep(load_sweep(path), out, executor=client)
    assert [r["encoding.position"] for r in result.rows] == [False, True]
    _same_bytes(ref, out / "00")  # the first member is the smoke config itself
    a, b = (mp.load_dataset(out / f"{i:02d}" / "dataset.npz") for i in (0, 1))
    assert a.content_hash != b.content_hash and a.n_input_symbols < b.n_input_symbols
    np.testing.assert_array_equal(a.poses, b.poses)


@pytest.mark.slow
@pytest.mark.cluster
@pytest.mark.parametrize(
    ("sig", "status", "line"),
    [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
    ids=["ctrl-c", "sigterm"],
)
def test_a_stop_signal_with_local_workers_ends_in_one_line(tmp_path, sig, status, line):
    """Ctrl-C (or a batch system's SIGTERM) reaches the whole process group, the workers too,
    while they are busy in their units: only the driver answers, with its one line; no worker
    prints a KeyboardInterrupt traceback, nor Dask one of its own (a closing worker's
    heartbeat), nor a log line (a nanny restarting a worker the signal ended)."""
    pytest.importorskip("distributed")
    args = [str(SMOKE), "--out", str(tmp_path / "run"), "--workers", "2"]
    r = run_and_interrupt(args, cli_env(), lambda err: "evaluate: fold" in err, sig=sig)
    assert r.returncode == status, r.stderr[-3000:]
    assert "Traceback" not in r.stderr and "KeyboardInterrupt" not in r.stderr, r.stderr[-3000:]
    assert "distributed." not in r.stderr and "leaked" not in r.stderr, r.stderr[-3000:]
    assert r.stderr.rstrip().splitlines()[-1] == f"{line}; rerun to resume"
