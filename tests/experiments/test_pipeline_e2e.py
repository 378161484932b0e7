"""configs/smoke.toml end to end with the real packages: files, resume, refusal, --force, SIGKILL."""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from support.cli import SMOKE, cli_env, run_and_kill, run_cli

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments import RunDirError, load_config, run
from experiments._io import roundtrip
from experiments.config import canonical_json
from experiments.evaluate import (
    BASE_MAJORITY,
    BASE_PER_SYMBOL,
    BASELINES,
    METHOD_MACHINE,
    MODE_FILTERED,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    MODE_TRAINING,
    MODES,
    find_record,
)
from experiments.report.summary import summary_text
from experiments.stages import STAGES

SUMMARY_FIELDS = (
    "n_actions",
    "n_events",
    "n_inputs",
    "n_outputs",
    "iterations",
    "n_states",
    "converged",
    "stop_reason",
    "timings",
    "package_versions",
    "evaluation",
)


def test_smoke_run_writes_every_file_loadably(smoke):
    config, out, summary = smoke
    assert json.loads((out / "config.json").read_text()) == json.loads(canonical_json(config))
    ds = mp.load_dataset(out / "dataset.npz")
    assert ds.config == config.sim_config() and len(ds.actions) == summary.n_actions == 6
    m = cx.Machine.from_json((out / "machine.json").read_text())
    assert m.n_states == summary.n_states >= 1
    assert m.to_json() == (out / "machine.json").read_text()
    assert (out / "machine.dot").read_text().lstrip().startswith("digraph")
    assert any((out / "checkpoints").iterdir())
    s = json.loads((out / "summary.json").read_text())
    for k in SUMMARY_FIELDS:
        assert k in s, k
    assert set(s["timings"]) >= {"simulate", "events", "extract", "evaluate"}
    assert s["package_versions"]["jax"] and s["n_states"] == m.n_states
    assert s["iterations"] == len(json.loads((out / "extraction.json").read_text())["history"]) - 1
    for f in s["files"]:
        assert (out / f).exists(), f
    listed = {f.split("/")[0] for f in s["files"]}
    assert {p.name for p in out.iterdir() if not p.name.startswith(".")} <= listed
    for png in out.glob("*.png"):
        with Image.open(png) as im:
            im.verify()
    assert {"iterations.png", "outcomes.png", "machine.png"} <= {p.name for p in out.glob("*.png")}
    assert {"frame.png", "push.gif"} <= set(s["files"])  # the scene and one push, animated
    with Image.open(out / "push.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames == int(ds.length[0]) + 1
    report = (out / "report.md").read_text()
    assert "](push.gif)" in report
    for heading in ("Result beside the paper", "## Evaluation", "Input encoding"):
        assert heading in report
    assert "| 90 |" in report and "| 74 |" in report and "| 45 |" in report  # the paper's column


def test_smoke_evaluation_records(smoke):
    config, out, summary = smoke
    recs = summary.evaluation
    k = config.evaluation.folds
    assert {r.mode for r in recs} == set(MODES)
    for method in (METHOD_MACHINE, *BASELINES[:4]):
        assert find_record(recs, method, MODE_ONE_STEP) is not None, method
    assert find_record(recs, METHOD_MACHINE, MODE_TRAINING) is not None
    for r in recs:
        assert len(r.accuracy.folds) == k and len(r.log_likelihood.folds) == k
        assert 0.0 <= r.accuracy.mean <= 1.0 and 0.0 <= r.no_mass_fraction.mean <= 1.0
        assert r.log_likelihood.mean <= 0.0 and r.n_common_steps <= r.n_steps
        assert r.baseline == (r.method in BASELINES)
    assert find_record(recs, BASE_MAJORITY, MODE_OPEN_LOOP).no_mass_fraction.mean == 0.0
    ours = find_record(recs, METHOD_MACHINE, MODE_ONE_STEP)
    assert ours.versus_accuracy in BASELINES and 0.0 <= ours.p_accuracy <= 1.0
    stored = json.loads((out / "evaluation.json").read_text())
    assert stored["folds"] == k and stored["test"].startswith("scipy.stats.ttest_rel")
    assert stored["records"] == roundtrip([r.to_dict() for r in recs])
    ev = json.loads((out / "events.json").read_text())
    assert sorted(i for f in ev["folds"] for i in f) == list(range(summary.n_actions))
    assert len(ev["folds"]) == k
    for f in range(k):
        assert (out / "folds" / str(f) / "scores.json").is_file()
        cx.Machine.from_json((out / "folds" / str(f) / "machine.json").read_text())
    assert "k-fold evaluation" in summary_text(summary)


def test_kfold_resumes_to_the_same_evaluation(smoke, tmp_path):
    """A run stopped inside the evaluation (fold 0 extracted but not scored, fold 1 not
    started) resumes to the same evaluation.json, byte for byte."""
    config, out, _ = smoke
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    for name in ("evaluation.json", "summary.json", "report.md", "folds/0/scores.json"):
        (copy / name).unlink()
    shutil.rmtree(copy / "folds" / "1")
    s = run(config, copy)
    assert s.resumed == ("simulate", "events", "extract")
    assert (copy / "evaluation.json").read_bytes() == (out / "evaluation.json").read_bytes()
    for f in ("folds/0/scores.json", "folds/1/machine.json", "folds/1/scores.json"):
        assert (copy / f).read_bytes() == (out / f).read_bytes(), f


def test_rerun_reuses_every_stage(smoke):
    config, out, _ = smoke
    before = (out / "machine.json").read_bytes()
    s2 = run(config, out)
    assert s2.resumed == STAGES
    assert (out / "machine.json").read_bytes() == before


def test_differing_config_is_refused_naming_keys(smoke, tmp_path):
    config, out, _ = smoke
    other = load_config(SMOKE, ["scene.mass=0.05", "extract.patience=3"])
    with pytest.raises(
        RunDirError, match=r"differs .* in extract\.patience, scene\.mass .*--force"
    ):
        run(other, out)
    not_a_run = tmp_path / "mine"
    not_a_run.mkdir()
    (not_a_run / "notes.txt").write_text("keep me")
    with pytest.raises(RunDirError, match="not a run directory"):
        run(config, not_a_run, force=True)
    assert (not_a_run / "notes.txt").read_text() == "keep me"


def test_report_only_change_redoes_the_report_only(smoke, tmp_path):
    _, out, _ = smoke
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    s = run(load_config(SMOKE, ["report.dpi=60", "report.render_frame=false"]), copy)
    assert s.resumed == ("simulate", "events", "extract", "evaluate")
    assert (copy / "machine.json").read_bytes() == (out / "machine.json").read_bytes()
    with Image.open(copy / "iterations.png") as a, Image.open(out / "iterations.png") as b:
        assert a.size[0] < b.size[0]
    # the figures the new settings leave out are gone with the old report, the rest redrawn
    assert (out / "frame.png").exists() and (out / "push.gif").exists()
    assert not (copy / "frame.png").exists() and not (copy / "push.gif").exists()
    for f in json.loads((copy / "summary.json").read_text())["files"]:
        assert (copy / f).exists(), f


def test_force_starts_over(smoke, tmp_path):
    _, out, _ = smoke
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    (copy / "stray.txt").write_text("from the old run")
    other = load_config(SMOKE, ["evaluation.seed=1"])
    s = run(other, copy, force=True)
    assert s.resumed == ()
    assert not (copy / "stray.txt").exists()
    assert json.loads((copy / "config.json").read_text())["evaluation"]["seed"] == 1
    # same pushes, same physics -> the same dataset bytes; another split
    assert (copy / "dataset.npz").read_bytes() == (out / "dataset.npz").read_bytes()
    ev_a = json.loads((copy / "events.json").read_text())
    ev_b = json.loads((out / "events.json").read_text())
    assert ev_a["folds"] != ev_b["folds"]


def _first_seen(marker: str, delay: float):
    seen: dict[str, float] = {}

    def when(text: str) -> bool:
        if marker in text and "t" not in seen:
            seen["t"] = time.monotonic()
        return "t" in seen and time.monotonic() - seen["t"] >= delay

    return when


def _checkpoint_written(ckpt: Path):
    def when(_text: str) -> bool:
        return ckpt.is_dir() and any(p.name.isdigit() for p in ckpt.iterdir())

    return when


@pytest.mark.slow
def test_sigkill_during_simulation_and_extraction_resumes_to_the_same_machine(smoke, tmp_path):
    """Real subprocesses: SIGKILL inside the simulate stage, rerun and SIGKILL inside extraction
    (after an orbax checkpoint), rerun and SIGKILL inside fold 0's extraction, rerun to the end
    -> machine.json and evaluation.json byte-identical to the uninterrupted run."""
    _, ref_out, _ = smoke
    out = tmp_path / "run"
    env = cli_env(tmp_path / "jax_cache")
    args = [str(SMOKE), "--out", str(out)]

    # The kill must land inside the simulate stage: after the physics, before the stage writes
    # dataset.npz. A fixed delay after the progress bar raced the 6 short pushes (an idle machine
    # finished them in under the 1.5 s it waited), so the run pauses there, through a wrapper of
    # mp.simulate in the test's own process (not through the library).
    paused = [
        "-c",
        "import sys, time, mjx_polyflap as mp, experiments as E; real = mp.simulate\n"
        "def simulate(*a, **k):\n"
        "    ds = real(*a, **k); print('simulated, pausing', file=sys.stderr, flush=True)\n"
        "    time.sleep(120); return ds\n"
        "mp.simulate = simulate; E.run(E.load(sys.argv[1]), sys.argv[2])",
        str(SMOKE),
        str(out),
    ]
    run_and_kill([], env, _first_seen("simulated, pausing", 0.0), python_args=paused)
    assert (out / "config.json").is_file()
    assert not (out / "dataset.npz").exists(), "the kill should land inside the simulate stage"

    # Widen the window in which the kill lands inside extraction: a delay injected through
    # run()'s per-iteration hook (cx.extract's progress callback), not through the library.
    slow = [
        "-c",
        "import sys, time, experiments as E; "
        "E.run(E.load(sys.argv[1]), sys.argv[2], on_iteration=lambda r: time.sleep(2))",
        str(SMOKE),
        str(out),
    ]
    run_and_kill([], env, _checkpoint_written(out / "checkpoints"), python_args=slow)
    assert (out / "dataset.npz").is_file()
    assert not (out / "extraction.json").exists(), "the kill should land inside extraction"
    # and once more inside the k-fold evaluation: fold 0 scored, fold 1 extracting (the hook's
    # 2 s per iteration keeps the kill inside it)
    run_and_kill([], env, _first_seen("evaluate: fold 1 of", 0.5), python_args=slow)
    assert (out / "extraction.json").is_file() and (out / "folds/0/scores.json").is_file()
    assert not (out / "folds/1/scores.json").exists(), "the kill should land inside fold 1"

    r = run_cli(args, env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "simulate: already done" in r.stderr
    assert (out / "machine.json").read_bytes() == (ref_out / "machine.json").read_bytes()
    assert (out / "dataset.npz").read_bytes() == (ref_out / "dataset.npz").read_bytes()
    assert (out / "evaluation.json").read_bytes() == (ref_out / "evaluation.json").read_bytes()
    assert "files:" in r.stdout and "report.md" in r.stdout


def test_cli_refuses_with_exit_code_2(smoke):
    _, out, _ = smoke
    r = run_cli([str(SMOKE), "--out", str(out), "--set", "scene.friction=0.7"], cli_env())
    assert r.returncode == 2 and "scene.friction" in r.stderr and "--force" in r.stderr


def test_sequences_match_dataset(smoke):
    _, out, summary = smoke
    ds = mp.load_dataset(out / "dataset.npz")
    ev = json.loads((out / "events.json").read_text())
    n_train = sum(int(ds.length[i]) for i in ev["train"])
    assert ev["n_events"] == n_train == summary.n_events
    assert sorted(ev["train"] + ev["held_out"]) == list(range(len(ds.actions)))
    assert np.all(ds.inputs[ev["train"][0], : ds.length[ev["train"][0]]] >= 0)


@pytest.mark.slow
def test_sweep_runs_every_combination_in_one_process_simulating_once(smoke, tmp_path, monkeypatch):
    from experiments.sweep import load_sweep, run_sweep

    _, ref_out, _ = smoke
    text = SMOKE.read_text() + '\n[sweep]\n"encoding.position" = [false, true]\n'
    path = tmp_path / "sweep.toml"
    path.write_text(text)
    sweep = load_sweep(path)
    assert [c.encoding.position for c in sweep.configs] == [False, True]
    calls = []
    real_simulate = mp.simulate

    def counting(*a, **k):
        calls.append(1)
        return real_simulate(*a, **k)

    monkeypatch.setattr(mp, "simulate", counting)
    out = tmp_path / "sweep"
    result = run_sweep(sweep, out)
    assert len(calls) == 1, "the second encoding must reuse the simulated pushes"
    assert len(result.runs) == 2 and (out / "sweep.md").is_file() and (out / "sweep.json").is_file()
    a, b = (mp.load_dataset(out / f"{i:02d}" / "dataset.npz") for i in (0, 1))
    np.testing.assert_array_equal(a.poses, b.poses)
    assert a.n_input_symbols < b.n_input_symbols  # position enlarges the alphabet
    # the first combination is the smoke config itself: the same machine as the plain run
    assert (out / "00" / "machine.json").read_bytes() == (ref_out / "machine.json").read_bytes()
    rows = json.loads((out / "sweep.json").read_text())["rows"]
    assert [r["encoding.position"] for r in rows] == [False, True]
    assert rows[0]["n_inputs"] < rows[1]["n_inputs"]
    table = (out / "sweep.md").read_text()
    assert "open-loop acc." in table and "input symbols observed" in table
    # the table's columns are the fold means of the run's k-fold records, keyed (method, mode)
    recs = result.runs[0].evaluation
    for col, method, mode in (
        ("accuracy", METHOD_MACHINE, MODE_OPEN_LOOP),
        ("one_step_accuracy", METHOD_MACHINE, MODE_ONE_STEP),
        ("per_input_accuracy", BASE_PER_SYMBOL, MODE_OPEN_LOOP),
        ("majority_accuracy", BASE_MAJORITY, MODE_OPEN_LOOP),
    ):
        assert rows[0][col] == find_record(recs, method, mode).accuracy.mean, col
    open_loop = find_record(recs, METHOD_MACHINE, MODE_OPEN_LOOP)
    assert rows[0]["unseen_input_fraction"] == open_loop.details["unseen_input_fraction"]


def test_compare_rows_are_scored_by_the_same_evaluation(smoke):
    """[compare] aalpy = true adds IOAlergia's open-loop and filtered records on the same folds,
    scored like every other row."""
    from experiments.evaluate import compare_predictions, fold_data, fold_scores

    _, out, _ = smoke
    ds = mp.load_dataset(out / "dataset.npz")
    ev = json.loads((out / "events.json").read_text())
    cfg = load_config(SMOKE, ["compare.aalpy=true"])
    held = np.asarray(ev["folds"][0])
    fd, _ = fold_data(ds, cfg, np.setdiff1d(np.arange(len(ds.actions)), held), held)
    scores = {(s.method, s.mode): s for s in fold_scores(compare_predictions(cfg, fd))}
    # IOAlergia is scored in every mode (tests/experiments/test_compare_peers.py checks them all)
    stepwise = {("ioalergia", MODE_OPEN_LOOP), ("ioalergia", MODE_FILTERED)}
    assert stepwise <= set(scores)
    for s in (scores[k] for k in stepwise):
        assert 0.0 <= s.accuracy <= 1.0 and s.log_likelihood <= 0.0
        assert s.n_steps == sum(len(ds.inputs[i][ds.inputs[i] >= 0]) for i in held)


def test_stop_text_says_when_deterministic_means_up_to_the_noise_rule(smoke):
    """A machine that stopped "deterministic" but keeps stochastic pairs below the split floor
    is not reported as plainly deterministic: the console and the report say the noise rule's
    part, with its counts; a truly deterministic machine and every other stop keep the reason."""
    import cryssmex_jax as cx
    from experiments.records import ExtractionRecord

    last = cx.IterationRecord(3, 4, 0.5, 0.2, n_nondeterministic=7, n_noise=1234)
    rec = ExtractionRecord(
        converged=True,
        stop_reason="deterministic",
        iterations=3,
        n_states=4,
        n_inputs=2,
        n_outputs=2,
        is_deterministic=False,
        history=(last,),
    )
    assert rec.stop_text == (
        "deterministic up to the noise rule: 1,234 events on 7 stochastic (state, input) pairs "
        "below the split floor"
    )
    assert dataclasses.replace(rec, is_deterministic=True).stop_text == "deterministic"
    assert dataclasses.replace(rec, stop_reason="patience").stop_text == "patience"
    _, out, summary = smoke
    ex = json.loads((out / "extraction.json").read_text())
    shown = summary.stop_text
    assert shown.startswith(ex["stop_reason"])
    assert (ex["stop_reason"] == "deterministic" and not ex["is_deterministic"]) == (
        shown != ex["stop_reason"]
    )
    assert f"({shown}) |" in (out / "report.md").read_text()
