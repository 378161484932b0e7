"""Sweeps: one config file with a [sweep] table runs every combination in one process.

    [sweep]
    "encoding.angle" = ["exact", "bin", "none"]
    "actions.n" = [30, 90]

Every combination of the listed values (in file order, last key fastest) becomes one full run in
``<out>/<index>-<key=value,...>/``; the runs share one Python process, so compiled JAX functions
(the batched rollout, the extraction step) are reused across them, and a dataset is simulated once
per distinct simulation config (the runs that differ only in extraction / events / evaluation
settings reuse it). ``sweep.md`` / ``sweep.json`` hold the table across the runs: |X|, iterations,
states and held-out accuracy per combination.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from experiments import _io
from experiments.config import (
    ConfigError,
    ExperimentConfig,
    apply_overrides,
    canonical_json,
    config_from_dict,
    load_table,
)

__all__ = ["Sweep", "SweepResult", "load_sweep", "run_sweep"]


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A parsed sweep file: the base config and the validated config of every combination."""

    path: str
    base: ExperimentConfig
    keys: tuple[str, ...]
    combinations: tuple[tuple[Any, ...], ...]
    configs: tuple[ExperimentConfig, ...]

    def label(self, i: int) -> str:
        return ",".join(
            f"{k}={_short(v)}" for k, v in zip(self.keys, self.combinations[i], strict=True)
        )


def _short(v: Any) -> str:
    return json.dumps(v).strip('"').replace(" ", "")


def load_sweep(path: str | Path, overrides: Sequence[str] = ()) -> Sweep:
    """Parse a sweep file; every combination is validated now (errors name the combination)."""
    where = str(path)
    table = apply_overrides(load_table(path), overrides)
    sweep = table.pop("sweep", None)
    if not isinstance(sweep, dict) or not sweep:
        raise ConfigError(f'{where}: [sweep] must be a table of "section.key" = [values, ...]')
    keys, values = [], []
    for k, v in sweep.items():
        if not isinstance(v, list) or not v:
            raise ConfigError(
                f"{where}: sweep.{k!r}: expected a non-empty list of values, got {v!r}"
            )
        keys.append(k)
        values.append(v)
    base = config_from_dict(table, where)
    combos = tuple(itertools.product(*values))
    configs = []
    for i, combo in enumerate(combos):
        sets = [f"{k}={json.dumps(v)}" for k, v in zip(keys, combo, strict=True)]
        label = ", ".join(sets)
        try:
            t = apply_overrides(table, sets)
        except ConfigError as e:
            raise ConfigError(f"{where}: sweep key: {e}") from e
        t["name"] = f"{base.name}-{i:02d}"
        configs.append(config_from_dict(t, f"{where} (sweep combination {i}: {label})"))
    return Sweep(where, base, tuple(keys), combos, tuple(configs))


@dataclasses.dataclass(frozen=True)
class SweepResult:
    sweep: Sweep
    runs: tuple[Any, ...]  # experiments.run.Summary per combination
    rows: tuple[dict[str, Any], ...]

    def table_markdown(self) -> str:
        cols = [
            "run",
            *self.sweep.keys,
            "|X| alphabet",
            "|X| observed",
            "symbols in 1 push",
            "iterations",
            "states",
            "converged",
            "held-out acc.",
            "per-input acc.",
            "majority acc.",
            "unseen-symbol steps",
            "held-out log-lik.",
            "one-step acc.",
            "one-step no-mass",
        ]
        lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        for r in self.rows:
            vals = [
                r["run"],
                *[_short(r[k]) for k in self.sweep.keys],
                r["n_input_symbols"],
                r["n_inputs"],
                f"{100 * r['one_push_fraction']:.0f} %",
                r["iterations"],
                r["n_states"],
                "yes" if r["converged"] else f"no ({r['stop_reason']})",
                _f(r["accuracy"]),
                _f(r["per_input_accuracy"]),
                _f(r["majority_accuracy"]),
                _f(r["unseen_input_fraction"]),
                _f(r["log_likelihood_per_step"]),
                _f(r.get("one_step_accuracy")),
                _f(r.get("one_step_no_mass_fraction")),
            ]
            lines.append("| " + " | ".join(str(v) for v in vals) + " |")
        return "\n".join(lines)


def _f(v: Any) -> str:
    return "–" if v is None else f"{v:.3f}"


def _row(method: str, summary: Any) -> dict[str, Any]:
    for r in summary.evaluation:
        if r.get("method") == method:
            return r
    return {}


def run_sweep(sweep: Sweep, out_dir: str | Path, *, force: bool = False) -> SweepResult:
    """Run every combination of `sweep` under `out_dir` (resumable run by run)."""
    from experiments.pipeline import load_dataset_for, physics_key, run, with_encoding

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _io.write_text(out / "sweep_base.json", canonical_json(sweep.base))
    datasets: dict[str, Any] = {}
    summaries, rows = [], []
    for i, config in enumerate(sweep.configs):
        run_dir = out / f"{i:02d}"
        print(
            f"\n== sweep run {i + 1}/{len(sweep.configs)}: {sweep.label(i)} -> {run_dir}",
            file=sys.stderr,
            flush=True,
        )
        key = physics_key(config)
        ds = datasets.get(key)
        if ds is not None:
            ds = with_encoding(ds, config)  # same pushes, other input symbols: no new simulation
        elif not force:
            ds = load_dataset_for(config, run_dir / "dataset.npz")
        summary = run(config, run_dir, force=force, dataset=ds)
        if ds is None:
            import mjx_polyflap as mp

            ds = mp.load_dataset(run_dir / "dataset.npz")
        datasets[key] = ds
        summaries.append(summary)
        m, per, maj = (
            _row("CrySSMEx", summary),
            _row("baseline: most frequent output per input symbol", summary),
            _row("baseline: majority output", summary),
        )
        one = _row("CrySSMEx (one step from the observed pose)", summary)
        ev = _io.read_json(run_dir / "events.json")
        rows.append(
            {
                "run": f"{i:02d}",
                **dict(zip(sweep.keys, sweep.combinations[i], strict=True)),
                "n_actions": summary.n_actions,
                "n_input_symbols": ev["n_input_symbols"],
                "n_inputs": summary.n_inputs,
                "one_push_fraction": ev["n_symbols_in_one_push_only"]
                / max(ev["n_inputs_observed"], 1),
                "iterations": summary.iterations,
                "n_states": summary.n_states,
                "converged": summary.converged,
                "stop_reason": summary.stop_reason,
                "accuracy": m.get("accuracy"),
                "log_likelihood_per_step": m.get("log_likelihood_per_step"),
                "no_mass_fraction": m.get("no_mass_fraction"),
                "unseen_input_fraction": m.get("unseen_input_fraction"),
                "per_input_accuracy": per.get("accuracy"),
                "majority_accuracy": maj.get("accuracy"),
                "one_step_accuracy": one.get("accuracy"),
                "one_step_no_mass_fraction": one.get("no_mass_fraction"),
            }
        )
    result = SweepResult(sweep, tuple(summaries), tuple(rows))
    _io.write_json(out / "sweep.json", {"keys": list(sweep.keys), "rows": rows})
    _io.write_text(
        out / "sweep.md",
        f"# sweep {sweep.base.name}\n\n{sweep.base.description}\n\n"
        + result.table_markdown()
        + "\n",
    )
    return result
