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
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import mjx_polyflap as mp
from experiments.config import (
    ConfigError,
    ExperimentConfig,
    apply_overrides,
    config_from_dict,
    load_table,
)
from experiments.evaluate import (
    METHOD_MACHINE,
    METHOD_MAJORITY,
    METHOD_ONE_STEP,
    METHOD_PER_INPUT,
    EvalRow,
)
from experiments.pipeline import load_dataset_for, physics_key, run_experiment, with_encoding
from experiments.report import REPORT_FILES
from experiments.rundir import RunDir, log
from experiments.summary import ExperimentSummary, SweepSummary

__all__ = ["Sweep", "load_sweep", "run_sweep"]


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A parsed sweep file: the base config and the validated config of every combination."""

    path: str
    base: ExperimentConfig
    keys: tuple[str, ...]
    combinations: tuple[tuple[Any, ...], ...]
    configs: tuple[ExperimentConfig, ...]

    def spec(self) -> dict[str, Any]:
        """What the sweep's run directory stores as its config: the base and the swept values."""
        values = [
            sorted({json.dumps(c[k]) for c in self.combinations}) for k in range(len(self.keys))
        ]
        return {"base": self.base, "sweep": dict(zip(self.keys, values, strict=True))}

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


def table_markdown(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> str:
    """sweep.md's table: one line per combination."""
    cols = [
        "run",
        *sweep.keys,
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
    for r in rows:
        vals = [
            r["run"],
            *[_short(r[k]) for k in sweep.keys],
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


def _metric(
    summary: ExperimentSummary, method: str, field: Callable[[EvalRow], float]
) -> float | None:
    r = summary.row(method)
    return None if r is None else field(r)


def run_sweep(sweep: Sweep, out_dir: str | Path, *, force: bool = False) -> SweepSummary:
    """Run every combination of `sweep` under `out_dir` (resumable run by run; `out_dir` is a
    run directory of its own, locked while the sweep runs, holding the sweep's spec)."""
    root = RunDir(out_dir)
    with root.locked():
        root.prepare(sweep.spec(), force=force)
        datasets: dict[str, mp.Dataset] = {}
        summaries, rows = [], []
        for i, config in enumerate(sweep.configs):
            run_dir = root / f"{i:02d}"
            log(f"\n== sweep run {i + 1}/{len(sweep.configs)}: {sweep.label(i)} -> {run_dir}")
            key = physics_key(config)
            ds = datasets.get(key)
            if ds is not None:
                ds = with_encoding(
                    ds, config
                )  # same pushes, other input symbols: no new simulation
            elif not force:
                ds = load_dataset_for(config, run_dir / "dataset.npz")
            rd = RunDir(run_dir, report_files=REPORT_FILES)
            with rd.locked():
                rd.prepare(config, force=force)
                summary = run_experiment(config, rd, dataset=ds)
            if ds is None:
                ds = mp.load_dataset(run_dir / "dataset.npz")
            datasets[key] = ds
            summaries.append(summary)
            ev = rd.read_json("events.json")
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
                    "accuracy": _metric(summary, METHOD_MACHINE, lambda r: r.accuracy),
                    "log_likelihood_per_step": _metric(
                        summary, METHOD_MACHINE, lambda r: r.log_likelihood_per_step
                    ),
                    "no_mass_fraction": _metric(
                        summary, METHOD_MACHINE, lambda r: r.no_mass_fraction
                    ),
                    "unseen_input_fraction": _metric(
                        summary, METHOD_MACHINE, lambda r: r.unseen_input_fraction
                    ),
                    "per_input_accuracy": _metric(summary, METHOD_PER_INPUT, lambda r: r.accuracy),
                    "majority_accuracy": _metric(summary, METHOD_MAJORITY, lambda r: r.accuracy),
                    "one_step_accuracy": _metric(summary, METHOD_ONE_STEP, lambda r: r.accuracy),
                    "one_step_no_mass_fraction": _metric(
                        summary, METHOD_ONE_STEP, lambda r: r.no_mass_fraction
                    ),
                }
            )
        table = table_markdown(sweep, rows)
        root.write_json("sweep.json", {"keys": list(sweep.keys), "rows": rows})
        root.write_text(
            "sweep.md", f"# sweep {sweep.base.name}\n\n{sweep.base.description}\n\n{table}\n"
        )
    return SweepSummary(
        out_dir=root.path,
        name=sweep.base.name,
        runs=tuple(summaries),
        rows=tuple(rows),
        table=table,
        files=("config.json", "sweep.md", "sweep.json"),
    )
