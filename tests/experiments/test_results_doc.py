"""docs/results.md and docs/benchmarks.md generated from a hand-written run directory and a
benchmark output: stamped, one table per split, the winner worded from the records."""

from __future__ import annotations

import json
import math

import pytest
from support.cli import SMOKE

from experiments import load_config
from experiments.cli import main as cli_main
from experiments.config import canonical_json
from experiments.evaluate import (
    BASE_MARKOV,
    METHOD_MACHINE,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    EvalRecord,
    Stat,
)
from experiments.provenance import benchmark_stamp, provenance
from experiments.records import EventsRecord

NAN = Stat(math.nan, math.nan, ())


def _record(method: str, mode: str, folds: list[float], split: str = "pushes") -> EvalRecord:
    return EvalRecord(
        method=method,
        mode=mode,
        horizon=None,
        accuracy=Stat.of(folds),
        log_likelihood=NAN,
        accuracy_common=NAN,
        log_likelihood_common=NAN,
        no_mass_fraction=NAN,
        n_states=Stat.of([4.0] * len(folds)) if method == METHOD_MACHINE else NAN,
        n_steps=100,
        n_common_steps=100,
        baseline=method != METHOD_MACHINE,
        split=split,
    )


@pytest.fixture
def run_dir(tmp_path):
    """A run directory of two splits: Markov wins one step clearly on pushes, the machine wins
    open loop on start positions."""
    rd = tmp_path / "fake-run"
    rd.mkdir()
    (rd / "config.json").write_text(canonical_json(load_config(SMOKE)))
    events = EventsRecord(
        dataset_hash="d",
        events_hash="e",
        train=(0, 1, 2, 3),
        held_out=(),
        n_train_pushes=4,
        n_held_out_pushes=0,
        n_events=40,
        state_components=("pose",),
        n_input_symbols=3,
        n_inputs_observed=3,
        n_symbols_in_one_push_only=0,
        mean_pushes_per_symbol=2.0,
        n_outputs_observed=2,
        n_train_events_input_max=10,
        folds=((0, 1), (2, 3)),
        splits=(
            {"kind": "start_positions", "index": 0, "group": "start 0", "table": "start_positions"},
        ),
    )
    (rd / "events.json").write_text(json.dumps(events.to_dict()))
    records = [
        _record(METHOD_MACHINE, MODE_ONE_STEP, [0.60, 0.62, 0.61]),
        _record(BASE_MARKOV, MODE_ONE_STEP, [0.90, 0.93, 0.91]),
        _record(METHOD_MACHINE, MODE_OPEN_LOOP, [0.80, 0.70, 0.75], "start_positions"),
        _record(BASE_MARKOV, MODE_OPEN_LOOP, [0.50, 0.55, 0.52], "start_positions"),
    ]
    (rd / "evaluation.json").write_text(json.dumps({"records": [r.to_dict() for r in records]}))
    (rd / "timings.json").write_text(json.dumps({"simulate": 1.5, "extract": 2.5}))
    summary = {"provenance": provenance(devices=False)}
    summary["provenance"]["commit"] = {"sha": "0123456789abcdef", "dirty": False}
    (rd / "summary.json").write_text(json.dumps(summary))
    return rd


def test_results_doc_is_stamped_with_config_commit_machine_and_wall_time(run_dir, tmp_path):
    out = tmp_path / "docs" / "results.md"
    assert cli_main(["results", str(run_dir), "--out", str(out)]) == 0
    text = out.read_text()
    assert "Config `smoke`" in text
    assert "commit `0123456789ab`" in text
    assert f"machine: {provenance(devices=False)['machine']['cpu']}" in text
    assert "wall time 4.0 s" in text
    assert str(tmp_path) not in text  # names the run directory, never its path


def test_results_doc_has_one_table_per_split_and_names_the_winner(run_dir, tmp_path):
    out = tmp_path / "results.md"
    assert cli_main(["results", str(run_dir), "--out", str(out)]) == 0
    text = out.read_text()
    pushes, starts = text.split("### start_positions")
    assert "### pushes" in pushes and "| **CrySSMEx** |" in pushes and "| **CrySSMEx** |" in starts
    # p 1.2e-04, as the table prints it (not rounded to "0.000")
    assert "one step: Markov 0.913 ahead of **CrySSMEx** 0.610 (significant, p 1.2e-04)" in pushes
    assert "open loop: **CrySSMEx** 0.750 ahead of Markov 0.523" in starts
    assert "CrySSMEx has the best mean in 1 of 1 modes" in starts
    assert "p is optimistic" in text


def test_a_missing_file_is_a_one_line_error_naming_it(run_dir, tmp_path, capsys):
    (run_dir / "evaluation.json").unlink()
    assert cli_main(["results", str(run_dir), "--out", str(tmp_path / "r.md")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {run_dir / 'evaluation.json'}: missing"
    assert not (tmp_path / "r.md").exists()


def test_benchmarks_doc_shows_command_stamp_idleness_and_rows(tmp_path):
    stamp = benchmark_stamp(provenance(devices=False))
    stamp["load_average"], stamp["load_average_end"] = [0.1, 0.2, 0.3], [1.9, 1.0, 0.5]
    bench = tmp_path / "bench_x.json"
    rows = [{"case": "paper", "seconds": 1.23456, "log": [[1, 2]]}, {"case": "synthetic"}]
    bench.write_text(json.dumps({"stamp": stamp, "rows": rows}))
    out = tmp_path / "benchmarks.md"
    assert cli_main(["results", "--benchmarks", str(bench), "--benchmarks-out", str(out)]) == 0
    text = out.read_text()
    assert "- command: `python " in text and str(tmp_path) not in text
    assert "0.10 at the start, 1.90 at the end" in text and ": idle" in text
    assert "| case | seconds |" in text and "| paper | 1.235 |" in text
    assert "| synthetic | – |" in text and "Fields not shown (lists): `log`." in text


def test_sweep_section_is_the_sweep_table_stamped_from_its_first_run(run_dir, tmp_path):
    sweep = tmp_path / "fake-sweep"
    (sweep / "00").mkdir(parents=True)
    base = json.loads(canonical_json(load_config(SMOKE)))
    (sweep / "config.json").write_text(json.dumps({"base": base, "sweep": {"seed": ["0"]}}))
    row = {
        "run": "00",
        "seed": 0,
        "n_input_symbols": 24,
        "n_inputs": 14,
        "one_push_fraction": 0.5,
        "iterations": 5,
        "n_states": 4,
        "converged": True,
        "stop_reason": "deterministic",
        "accuracy": 0.625,
        "per_input_accuracy": 0.5,
        "majority_accuracy": 0.25,
        "unseen_input_fraction": 0.0,
        "log_likelihood_per_step": -1.0,
    }
    (sweep / "sweep.json").write_text(json.dumps({"keys": ["seed"], "rows": [row]}))
    for name in ("summary.json", "timings.json"):
        (sweep / "00" / name).write_text((run_dir / name).read_text())
    out = tmp_path / "results.md"
    assert cli_main(["results", str(sweep), "--out", str(out)]) == 0
    text = out.read_text()
    assert "## sweep smoke (`fake-sweep`)" in text and "commit `0123456789ab`" in text
    assert "| 00 | 0 | 24 | 14 | 50 % | 5 | 4 | yes | 0.625 |" in text
    assert "wall time 4.0 s; 1 run\n" in text  # one run, in the singular
    assert "- in the run directory: `sweep.md` (this table; a sweep draws no figures)" in text
    assert "report.html" not in text.split("## sweep")[1]


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def test_size_column_says_what_each_method_counts_and_dashes_the_lookups(run_dir):
    import dataclasses

    from experiments.evaluate import BASE_PERSISTENCE, LOOKUP_PUSH_K1, label
    from experiments.report.compare import compare_markdown, size_note
    from experiments.report.markdown import evaluation_markdown

    size = {METHOD_MACHINE: 4.0, "lstm": 64.0, BASE_PERSISTENCE: 6.0, LOOKUP_PUSH_K1: 0.0}
    records = [
        dataclasses.replace(
            _record(m, MODE_ONE_STEP, [0.6, 0.62, 0.61]),
            n_states=Stat.of([n] * 3),
            details={"n_parameters": 17_000.0} if m == "lstm" else {},
        )
        for m, n in size.items()
    ]
    events = EventsRecord.from_dict(json.loads((run_dir / "events.json").read_text()))
    report = "\n".join(evaluation_markdown(load_config(SMOKE), events, records))
    for md in (report, compare_markdown(records)):
        rows = [ln for ln in md.splitlines() if ln.startswith("|")]
        head, delim, body = _cells(rows[0]), _cells(rows[1]), [_cells(ln) for ln in rows[2:]]
        assert set(delim) == {"---"} and all(len(r) == len(delim) == len(head) for r in body)
        assert "size" in head and "states" not in head
        sizes = {r[1].strip("*"): r[head.index("size")] for r in body}
        assert sizes[METHOD_MACHINE] == "4.0 states" and sizes[BASE_PERSISTENCE] == "6.0 states"
        assert sizes["LSTM"] == "17,000 params (64 units)"
        assert sizes.get(label(LOOKUP_PUSH_K1), sizes.get(LOOKUP_PUSH_K1)) == "–"
        assert size_note(records) in md
    # the note names only the methods present: a recurrent network here, no IOAlergia
    assert "recurrent network" in size_note(records) and "IOAlergia" not in size_note(records)
    assert "recurrent network" not in size_note(records[:1])


@pytest.mark.parametrize(
    ("folds", "splits", "said"),
    [
        # 2 folds partitioning the pushes: each trains on the other's test set
        (((0, 1), (2, 3)), (), "The 2 folds' training sets share no pushes, and neither do"),
        # 4 equal folds: (k - 2)/(k - 1) of a training set is in another
        (((0,), (1,), (2,), (3,)), (), "Two training sets of the 4 folds share 67 % of"),
        # 2 held-out groups that leave the rest trained by both: not disjoint
        (
            (),
            tuple(
                {"kind": "angle_bands", "index": i, "group": g, "table": "angle_extrapolation"}
                | {"test": [i * 3]}
                for i, g in enumerate(("low", "high"))
            ),
            "Two training sets of the 2 folds share 67 % of",
        ),
    ],
)
def test_fold_overlap_is_stated_for_the_folds_of_the_run(run_dir, folds, splits, said):
    import dataclasses

    from experiments.report.markdown import split_tables_markdown

    events = EventsRecord.from_dict(json.loads((run_dir / "events.json").read_text()))
    events = dataclasses.replace(events, folds=folds, splits=splits)
    table = "angle_extrapolation" if splits else "pushes"
    k = len(folds or splits)
    records = [
        _record(m, MODE_ONE_STEP, [0.5 + 0.01 * i for i in range(k)], table)
        for m in (METHOD_MACHINE, BASE_MARKOV)
    ]
    text = " ".join(split_tables_markdown(records, events))
    assert said in text
    assert ("p is optimistic" in text) == ("share no pushes" not in said)


def _bench(tmp_path):
    """A benchmark output of one row, stamped."""
    bench = tmp_path / "bench_x.json"
    stamp = benchmark_stamp(provenance(devices=False))
    bench.write_text(json.dumps({"stamp": stamp, "rows": [{"case": "paper", "seconds": 1.0}]}))
    return bench


def test_without_out_the_documents_are_printed_and_no_file_is_written(
    run_dir, tmp_path, monkeypatch, capsys
):
    """The committed docs/results.md and docs/benchmarks.md stay as they are unless --out /
    --benchmarks-out names them."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "docs").mkdir()
    for name in ("results.md", "benchmarks.md"):
        (tmp_path / "docs" / name).write_text("committed\n")
    assert cli_main(["results", str(run_dir)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("# Results\n") and "Config `smoke`" in out and "wrote" not in out
    assert cli_main(["results", "--benchmarks", str(_bench(tmp_path))]) == 0
    assert capsys.readouterr().out.startswith("# Benchmarks\n")
    assert sorted(p.name for p in (tmp_path / "docs").iterdir()) == ["benchmarks.md", "results.md"]
    assert {p.read_text() for p in (tmp_path / "docs").iterdir()} == {"committed\n"}
    # one document printed, the other written: the "wrote" line keeps off stdout
    bench = str(_bench(tmp_path))
    args = ["results", str(run_dir), "--benchmarks", bench, "--benchmarks-out", "b.md"]
    assert cli_main(args) == 0
    printed = capsys.readouterr()
    assert printed.out.startswith("# Results\n") and "# Benchmarks" not in printed.out
    assert printed.err.startswith("wrote b.md (") and (tmp_path / "b.md").is_file()


def test_the_generated_stamp_is_the_command_that_regenerates_the_files(
    run_dir, tmp_path, monkeypatch
):
    """Relative paths as given, --out and --benchmarks-out included: rerun as written, it writes
    the same files."""
    import shlex

    monkeypatch.chdir(tmp_path)
    _bench(tmp_path)
    args = ["results", "fake-run", "--out", "docs/r.md"]
    args += ["--benchmarks", "bench_x.json", "--benchmarks-out", "docs/b.md"]
    assert cli_main(args) == 0
    results, benchmarks = (tmp_path / "docs" / "r.md").read_text(), (tmp_path / "docs" / "b.md")
    command = "python -m experiments " + shlex.join(args)
    assert f"Generated by `{command}` at " in results
    assert f"Generated by `{command}` at " in benchmarks.read_text()
    (tmp_path / "docs" / "r.md").unlink()
    stamped = shlex.split(results.split("`")[1])
    assert stamped[:3] == ["python", "-m", "experiments"] and cli_main(stamped[3:]) == 0
    assert (tmp_path / "docs" / "r.md").read_text() == results


def test_a_stamp_names_absolute_paths_by_their_file_name(run_dir, tmp_path):
    out = tmp_path / "docs" / "results.md"
    assert cli_main(["results", str(run_dir), "--out", str(out)]) == 0
    text = out.read_text()
    assert "Generated by `python -m experiments results fake-run --out results.md` at " in text
    assert str(tmp_path) not in text


def test_each_section_names_the_file_of_its_figures(run_dir, tmp_path):
    out = tmp_path / "results.md"
    assert cli_main(["results", str(run_dir), "--out", str(out)]) == 0
    assert "- in the run directory: `report.html` (the report with its figures)" in out.read_text()
