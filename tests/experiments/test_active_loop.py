"""The active-learning loop end to end on smoke-sized data: 1 round, resume after SIGKILL, same picks."""

import dataclasses
import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments import ActiveSummary, RunDirError, run
from experiments.cli import main as cli_main
from experiments.config import load_config
from experiments.stages import load_run
from experiments.stages.events import events_record

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.toml"
# A 12-push pool on the smoke push settings: 4 start positions x 3 angles at the fast speed.
POOL = [[p, 2, a] for p in (1, 4, 7, 13) for a in (75, 90, 105)]
OVERRIDES = [
    "name=active_smoke",
    f"actions.actions={POOL}",
    "encoding.position=true",  # symbols (position, t): uncertainty tells the start positions apart
    "evaluation.held_out_fraction=0.25",
    "active.initial_pushes=2",
    "active.batch_size=2",
    "active.rounds=1",  # one acquisition round: 6 training sets for the five strategies
    'active.strategies=["information_gain", "uncertainty", "random", "stratified", "farthest"]',
    "active.seeds=[3]",
]

STRATEGIES = ("information_gain", "uncertainty", "random", "stratified", "farthest")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted in-process run (also the reference picks for the kill test)."""
    out = tmp_path_factory.mktemp("active_ref")
    config = load_config(SMOKE, OVERRIDES)
    t0 = time.perf_counter()
    summary = run(config, out, progress=False)
    assert isinstance(summary, ActiveSummary)
    return config, out, summary, time.perf_counter() - t0


def _rounds(out: Path) -> dict:
    recs = {}
    for p in sorted((out / "active").glob("*/seed-*/round-*.json")):
        rec = json.loads(p.read_text())
        metrics = {k: v for k, v in rec["metrics"].items() if k != "extract_seconds"}  # timing
        recs[str(p.relative_to(out))] = (
            rec["train"],
            rec["picks"],
            rec["pick_score"],
            metrics,
        )
    return recs


def test_a_round_runs_and_writes_everything(reference):
    _config, out, summary, _ = reference
    names = ("summary.json", "report.md", "learning_curves.png", "config.json")
    for name in (
        *names,
        "curves/one_step_log_likelihood.png",
        "curves/rare_outcome_log_likelihood.png",
    ):
        assert (out / name).is_file(), name
    recs = _rounds(out)
    assert len(recs) == 5 * 1 * 2  # strategies x seeds x (rounds + 1)
    for strategy in STRATEGIES:
        for metric in ("one_step_log_likelihood", "forecast_accuracy", "outcome_accuracy"):
            c = summary.curves[metric][strategy]
            assert c["n_pushes"] == [2, 4]
            assert all(np.isfinite(c["mean"]))
    for seed in (3,):
        # round 0 is shared: same initial pushes and held-out set for both strategies
        u0 = json.loads((out / f"active/uncertainty/seed-{seed}/round-0.json").read_text())
        r0 = json.loads((out / f"active/random/seed-{seed}/round-0.json").read_text())
        s0 = json.loads((out / f"active/stratified/seed-{seed}/round-0.json").read_text())
        assert u0["train"] == r0["train"] == s0["train"]
        assert u0["held_out"] == r0["held_out"] == s0["held_out"]
        assert u0["metrics"] == r0["metrics"] == s0["metrics"]
        assert 0.0 <= u0["metrics"]["one_step_zero_probability"] <= 1.0
        for strategy in STRATEGIES:
            train = set()
            for r in range(2):
                rec = json.loads(
                    (out / f"active/{strategy}/seed-{seed}/round-{r}.json").read_text()
                )
                assert not set(rec["train"]) & set(rec["held_out"])
                assert not set(rec["picks"]) & set(rec["train"])
                assert set(rec["train"]) >= train
                train = set(rec["train"]) | set(rec["picks"])
                assert len(rec["picks"]) == (2 if r < 1 else 0)
                if strategy == "uncertainty" and rec["picks"]:
                    u = rec["pick_score"]
                    assert all(
                        a >= b - 1e-9 for a, b in itertools.pairwise(u)
                    )  # most uncertain first
                if strategy == "information_gain" and rec["picks"]:
                    assert len(rec["pick_score"]) == 2 and min(rec["pick_score"]) >= 0.0
    # stratified: an untaken (position, speed) cell first, while one is left among the candidates
    pool = mp.load_dataset(out / "active" / "pool.npz")
    srec = [
        json.loads((out / f"active/stratified/seed-3/round-{r}.json").read_text()) for r in (0,)
    ]
    taken = list(srec[0]["train"])
    for pick in srec[0]["picks"]:
        seen = {tuple(pool.actions[i][:2]) for i in taken}
        free = set(range(len(pool.actions))) - set(taken) - set(srec[0]["held_out"])
        if {tuple(pool.actions[i][:2]) for i in free} - seen:
            assert tuple(pool.actions[pick][:2]) not in seen
        taken.append(pick)
    report = (out / "report.md").read_text()
    assert "## Result" in report and "| pushes | strategy |" in report
    assert "information_gain − stratified" in report and "Target" in report
    assert "Holm" in report
    assert (
        "This run differs from `configs/smoke.toml` in " in report
    )  # the description's own config
    # what each strategy picked: 2 pushes per seed (one round of 2), and the whole pool's mix
    assert "| stratified | 2 | " in report and f"| the pool | {len(pool.actions)} | " in report
    rare = np.isin(pool.outcome, [mp.OUTCOMES.index("tilted"), mp.OUTCOMES.index("flipped")])
    assert f"| the pool | {len(pool.actions)} | {rare.mean():.1%} | " in report
    summary_file = json.loads((out / "summary.json").read_text())
    assert summary_file["picks"] == json.loads(json.dumps(summary.picks))


def test_round_metrics_are_the_evaluation_scorers_rows(reference, tmp_path):
    """One score: a round's figures are score_fold's rows of its machine on its scored pushes."""
    from experiments.evaluate import METHOD_MACHINE, MODE_ONE_STEP, MODE_OUTCOME, score_fold
    from experiments.evaluate import fold_data as evaluate_fold_data
    from experiments.rundir import RunDir

    config, out, _, _ = reference
    rec = json.loads((out / "active/random/seed-3/round-1.json").read_text())
    cache = next(
        json.loads(p.read_text())
        for p in (out / "active/cache").glob("*.json")
        if json.loads(p.read_text())["train"] == sorted(rec["train"])
    )
    pool = mp.load_dataset(out / "active" / "pool.npz")
    fd, _ = evaluate_fold_data(pool, config, sorted(rec["train"]), rec["scored"])
    machine = cx.Machine.from_json(cache["machine"]).with_normalizer(None)
    rd = RunDir(tmp_path / "score")
    with rd.locked():
        rows = {s.key: s for s in score_fold(config, rd, "fold", machine, fd)}
    one = rows[(METHOD_MACHINE, MODE_ONE_STEP, None)]
    m = rec["metrics"]
    assert m["one_step_log_likelihood"] == one.log_likelihood_smoothed
    assert m["one_step_log_likelihood_raw"] == one.log_likelihood
    assert m["one_step_accuracy"] == one.accuracy
    assert m["outcome_accuracy"] == rows[(METHOD_MACHINE, MODE_OUTCOME, None)].accuracy


def test_pool_lookup_equals_simulating_the_picks(reference):
    """A pick's pool record is bit-identical to simulating just the picks in one batched call."""
    config, out, _, _ = reference
    pool = mp.load_dataset(out / "active" / "pool.npz")
    rec = json.loads((out / "active/uncertainty/seed-3/round-0.json").read_text())
    picks = rec["picks"]
    sub = mp.simulate(
        config.sim_config(),
        mp.Actions.from_list([tuple(pool.actions[i]) for i in picks]),
        progress=False,
    )
    for j, i in enumerate(picks):
        assert tuple(sub.actions[j]) == tuple(pool.actions[i])
        np.testing.assert_array_equal(sub.poses[j], pool.poses[i])
        np.testing.assert_array_equal(sub.output_symbols[j], pool.output_symbols[i])
        np.testing.assert_array_equal(sub.inputs[j], pool.inputs[i])


def test_resume_after_sigkill_gives_the_same_picks(reference, tmp_path):
    _config, ref_out, ref_summary, _ = reference
    out = tmp_path / "killed"
    (out / "active").mkdir(parents=True)
    for name in ("pool.npz", "pool.json"):  # reuse the simulated pool: the kill targets the rounds
        shutil.copy(ref_out / "active" / name, out / "active" / name)
    shutil.copy(ref_out / "config.json", out / "config.json")  # a run dir killed after the pool
    cmd = [sys.executable, "-m", "experiments", "run", str(SMOKE), "--out", str(out)]
    for o in OVERRIDES:
        cmd += ["--set", o]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    log = tmp_path / "killed.log"
    with open(log, "wb") as f:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT)
        first = out / "active" / "uncertainty" / "seed-3" / "round-0.json"
        deadline = time.monotonic() + 300
        while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        alive = proc.poll() is None
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert alive, log.read_text()[-3000:]
    assert proc.returncode == -signal.SIGKILL
    done = _rounds(out)
    assert 1 <= len(done) < 6  # killed part-way
    rerun = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert _rounds(out) == _rounds(ref_out)
    assert json.loads((out / "summary.json").read_text())["picks"] == json.loads(
        json.dumps(ref_summary.picks)
    )


@pytest.mark.cluster
def test_seeds_as_tasks_on_two_workers_give_the_in_process_rounds(reference, tmp_path):
    pytest.importorskip("distributed")
    from experiments.cluster import cluster

    config, ref_out, ref_summary, _ = reference
    out = tmp_path / "tasks"
    with cluster(workers=2) as client:
        summary = run(config, out, progress=False, executor=client)
    assert _rounds(out) == _rounds(ref_out)
    assert summary.picks == ref_summary.picks


def test_a_differing_config_is_refused(reference):
    _config, out, _, _ = reference
    other = load_config(SMOKE, [*OVERRIDES, "active.batch_size=1"])
    with pytest.raises(RunDirError, match=r"active\.batch_size"):
        run(other, out, progress=False)


def test_uncertainty_ranking_command_over_the_grid(reference, tmp_path, capsys):
    """python -m experiments rank on a run directory built from one of the loop's machines."""
    import csv
    import math

    config, ref_out, _, _ = reference
    rec = json.loads((ref_out / "active/uncertainty/seed-3/round-1.json").read_text())
    cache = next(
        json.loads(p.read_text())
        for p in (ref_out / "active/cache").glob("*.json")
        if json.loads(p.read_text())["train"] == sorted(rec["train"])
    )
    run_dir = _run_dir_of(config, ref_out, tmp_path, rec, cache["machine"])
    assert cli_main(["rank", str(run_dir)]) == 0
    assert "ranked 3294 actions" in capsys.readouterr().out
    with open(run_dir / "uncertainty_ranking.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 18 * 3 * 61
    u = [float(r["uncertainty"]) for r in rows]
    assert all(a >= b - 1e-9 for a, b in itertools.pairwise(u))  # most uncertain first
    assert (run_dir / "uncertainty.png").stat().st_size > 10_000
    pool = mp.load_dataset(run_dir / "dataset.npz")
    trained_pos = {int(pool.actions[i][0]) for i in rec["train"]}
    # the active loop's uncertainty: one step's output entropy plus the outcome's, each at most
    # its maximum (log |Y|, log |O|)
    most = math.log(len(mp.LABELS)) + math.log(len(mp.OUTCOMES))
    for r in rows:
        if int(r["position"]) not in trained_pos:
            # symbols (position, t) never seen: no mass from the first step on, maximal uncertainty
            assert float(r["uncertainty"]) == pytest.approx(most)
            assert float(r["observed_steps"]) == 0.0
        else:
            assert float(r["uncertainty"]) <= most + 1e-9
        assert (r["trained_on"] == "True") == (
            (int(r["position"]), int(r["speed"]), int(r["angle"]))
            in {tuple(int(v) for v in pool.actions[i]) for i in rec["train"]}
        )
    ranking = json.loads((run_dir / "uncertainty_ranking.json").read_text())
    assert ranking["n_actions"] == 3294 and ranking["ranking"][0]["rank"] == 1


def test_rank_compare_and_results_on_the_active_directory(reference, capsys):
    """rank and compare say the directory is an active-learning one (not that its extract
    stage is missing); results names report.md, the file with its figures."""
    _, out, _, _ = reference
    for command in ("rank", "compare"):
        assert cli_main([command, str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"error: RUN_DIR {out}: an active-learning directory; rank and ")
        assert "\n" not in err and "dataset.npz" not in err
    assert cli_main(["results", str(out)]) == 0
    text = capsys.readouterr().out
    assert "- in the run directory: `report.md` (the report with its figures: " in text
    assert "report.html" not in text


def test_aalpy_row_for_a_run_directory(reference, tmp_path, capsys):
    """python -m experiments compare RUN_DIR: IOAlergia on the run's own split."""
    from experiments.config import CompareConfig
    from experiments.evaluate import MODE_OPEN_LOOP, fold_data, fold_scores
    from experiments.peers import ioalergia_predictions

    config, ref_out, _, _ = reference
    rec = json.loads((ref_out / "active/uncertainty/seed-3/round-1.json").read_text())
    cache = next(iter(sorted((ref_out / "active/cache").glob("*.json"))))
    run_dir = _run_dir_of(config, ref_out, tmp_path, rec, json.loads(cache.read_text())["machine"])
    assert cli_main(["compare", str(run_dir)]) == 0
    table = capsys.readouterr().out
    assert "| AALpy IOAlergia |" in table
    loaded = load_run(run_dir)
    # the k-fold peers' IOAlergia row on the run's own (train, held-out) split, open loop
    fd, _ = fold_data(loaded.dataset, config, loaded.events.train, loaded.events.held_out)
    preds = ioalergia_predictions(
        fd, CompareConfig(encodings=("run",)), horizons=(), filter_outputs=True, seed=0
    )
    row = next(s for s in fold_scores(preds) if (s.method, s.mode) == ("ioalergia", MODE_OPEN_LOOP))
    assert row.n_states >= 1 and 0.0 <= row.accuracy <= 1.0
    assert row.n_steps == sum(
        int(mp.load_dataset(run_dir / "dataset.npz").length[i]) for i in rec["held_out"]
    )


def _run_dir_of(config, ref_out: Path, tmp_path: Path, rec: dict, machine_json: str) -> Path:
    """A finished-looking run directory from the loop's pool, one round's split and a machine."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    shutil.copy(ref_out / "config.json", run_dir / "config.json")
    shutil.copy(ref_out / "active/pool.npz", run_dir / "dataset.npz")
    (run_dir / "machine.json").write_text(machine_json)
    ev = events_record(config, mp.load_dataset(run_dir / "dataset.npz"))
    ev = dataclasses.replace(ev, train=tuple(sorted(rec["train"])), held_out=tuple(rec["held_out"]))
    (run_dir / "events.json").write_text(json.dumps(ev.to_dict()))
    return run_dir


def test_the_stored_pool_is_judged_by_its_datasets_config(reference, tmp_path, monkeypatch):
    """A stored pool whose recorded config hash differs (written before a config field
    existed) but whose dataset was simulated with the requested config is reused; a pool of
    another simulation config is refused naming both hashes."""
    from experiments.active.pool import build_pool
    from experiments.rundir import RunDir

    config, out, _, _ = reference
    rd = RunDir(tmp_path / "r")
    with rd.locked():
        rd.prepare(config)
        (rd / "active").mkdir()
        shutil.copy(out / "active/pool.npz", rd / "active/pool.npz")
        (rd / "active/pool.json").write_text(json.dumps({"sim_hash": "0123456789abcdef"}))
        with monkeypatch.context() as m:
            m.setattr(mp, "simulate", lambda *a, **k: pytest.fail("a stored pool is reused"))
            pool = build_pool(config, rd, progress=False)
        assert len(pool.dataset.actions) == len(POOL)
        other = dataclasses.replace(config, push=dataclasses.replace(config.push, distance=0.15))
        with pytest.raises(ValueError, match="pool simulated with config hash 0123456789abcdef"):
            build_pool(other, rd, progress=False)
