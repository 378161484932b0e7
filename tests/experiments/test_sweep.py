"""[sweep] stages = "extract": the reproduction grid's machinery (options, aggregate over seeds,
one simulation per physics reused across symbols, resumable, rows = the extraction's own)."""

import dataclasses
import hashlib
import json
import re

import numpy as np
import pytest
from support.cli import SMOKE

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import ConfigError
from experiments.events import fit_normalizer, sequences_from_dataset
from experiments.stages.simulate import physics_key
from experiments.sweep import load_sweep, run_sweep

_GRID = """
[sweep]
stages = "extract"
aggregate = "extract.merge"
"events.state" = [["flap.x", "flap.roll"], ["flap.x", "flap.roll", "flap.vx", "motor.angle"]]
"encoding.speed" = [true, false]
"extract.merge" = ["support", "output"]
"""


def _write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(SMOKE.read_text() + text)
    return p


def test_sweep_options_are_checked(tmp_path):
    with pytest.raises(ConfigError, match=r"sweep\.stage: unknown sweep option"):
        load_sweep(_write(tmp_path, '[sweep]\nstage = "extract"\n"actions.seed" = [0]\n'))
    with pytest.raises(ConfigError, match=r"sweep\.aggregate: needs stages"):
        load_sweep(_write(tmp_path, '[sweep]\naggregate = "actions.seed"\n"actions.seed" = [0]\n'))
    with pytest.raises(ConfigError, match=r"not a swept key"):
        load_sweep(
            _write(
                tmp_path, '[sweep]\nstages = "extract"\naggregate = "a.b"\n"actions.seed" = [0]\n'
            )
        )


@pytest.mark.slow
def test_extract_sweep_grid_aggregates_and_resumes(smoke, tmp_path, monkeypatch):
    sweep = load_sweep(_write(tmp_path, _GRID))
    assert len(sweep.configs) == 8 and sweep.stages == "extract"
    out = tmp_path / "sweep"
    # The smoke run's pushes are this physics: "simulating" returns them (one call for the
    # whole grid; the symbol variants are re-encodings of it).
    smoke_ds = mp.load_dataset(smoke[1] / "dataset.npz")
    calls = []

    def simulate(config, *a, **k):
        calls.append(1)
        assert dataclasses.replace(config, encoding=smoke_ds.config.encoding) == smoke_ds.config
        return smoke_ds

    monkeypatch.setattr(mp, "simulate", simulate)
    result = run_sweep(sweep, out)
    rows = json.loads((out / "sweep.json").read_text())["rows"]
    assert len(rows) == 8 == len(result.rows) and len(calls) == 1
    assert [r["dim"] for r in rows] == [2, 2, 2, 2, 4, 4, 4, 4]
    # A row is the extraction from all pushes with the normaliser fitted on them.
    c = sweep.configs[5]
    name = f"dataset-{hashlib.sha256(physics_key(c).encode()).hexdigest()[:12]}.npz"
    ds = mp.load_dataset(out / name)
    from experiments.stages.simulate import with_encoding

    ds = with_encoding(ds, c)
    idx = range(len(ds.actions))
    seqs = sequences_from_dataset(ds, c.events, idx, fit_normalizer(ds, c.events, idx))
    r = cx.extract(
        cx.Events.from_sequences(list(seqs.states), list(seqs.inputs), list(seqs.outputs)),
        c.extract,
    )
    assert (rows[5]["n_states"], rows[5]["iterations"], rows[5]["converged"]) == (
        r.machine.n_states,
        r.iterations,
        r.converged,
    )
    md = (out / "sweep.md").read_text()
    assert md.count("/2 |") == 4  # 4 aggregate rows, each over the 2 merge rules
    assert "flap.x+flap.roll+flap.vx+motor.angle" in md
    # Resuming reads every row from disk: no extraction runs again.
    monkeypatch.setattr(cx, "extract", lambda *a, **k: pytest.fail("must not extract"))
    again = run_sweep(load_sweep(_write(tmp_path, _GRID)), out)
    assert [r["n_states"] for r in again.rows] == [r["n_states"] for r in rows]
    assert np.all([r["extract_seconds"] > 0 for r in rows])


def _cells(line: str) -> int:
    """The cells of a Markdown table line: its unescaped pipes, less one."""
    return len(re.findall(r"(?<!\\)\|", line)) - 1


def _table_rows_match_the_delimiter(table: str) -> None:
    lines = [ln for ln in table.splitlines() if ln.startswith("|")]
    delim = next(ln for ln in lines if set(ln) <= set("|-"))
    assert all(_cells(ln) == _cells(delim) for ln in lines), table


def test_sweep_tables_have_as_many_cells_per_row_as_the_delimiter():
    from types import SimpleNamespace

    from experiments.report.sweep import sweep_table

    row = {
        "run": "00",
        "seed": "a|b",
        "n_input_symbols": 24,
        "n_inputs": 14,
        "one_push_fraction": 0.5,
        "iterations": 5,
        "n_states": 4,
        "converged": False,
        "stop_reason": "budget",
        "accuracy": 0.625,
        "per_input_accuracy": 0.5,
        "majority_accuracy": 0.25,
        "unseen_input_fraction": 0.0,
        "log_likelihood_per_step": -1.0,
        "n_events": 100,
        "extract_seconds": 1.0,
    }
    every = SimpleNamespace(stages="all", keys=("seed",), aggregate=None)
    table = sweep_table(every, [row])
    _table_rows_match_the_delimiter(table)
    assert "| open-loop acc. |" in table and "| one-step acc. |" in table
    extract = SimpleNamespace(stages="extract", keys=("seed", "merge"), aggregate="merge")
    both = sweep_table(extract, [{**row, "merge": m} for m in ("support", "output")])
    for part in both.split("Every run:"):
        _table_rows_match_the_delimiter(part)
