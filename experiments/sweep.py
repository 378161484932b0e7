"""Sweeps: one config file with a [sweep] table runs every combination in one process.

    [sweep]
    "encoding.angle" = ["exact", "bin", "none"]
    "actions.n" = [30, 90]

Every combination of the listed values (in file order, last key fastest) becomes one full run in
``<out>/<index>-<key=value,...>/``; the runs share one Python process, so compiled JAX functions
(the batched rollout, the extraction step) are reused across them, and a dataset is simulated once
per distinct simulation config (the runs that differ only in extraction / events / evaluation
settings reuse it); with an executor (``--workers`` / ``--scheduler``, ``experiments.cluster``)
each combination is one task instead. ``sweep.md`` / ``sweep.json`` hold the table across the
runs: |X|, iterations, states and held-out accuracy per combination.

Keys without a dot in [sweep] are options of the sweep itself, not swept:

    stages = "extract"        # "all" (default): every stage of every run (evaluation, report);
                              # "extract": simulate + extract only, from ALL pushes of the sample
                              # (the paper's setting: no held-out split), each run's normaliser
                              # fitted on them; the table gives converged, accepted iterations,
                              # states and extraction seconds
    aggregate = "actions.seed"  # with stages = "extract": also one row per combination of the
                              # other keys over this key's values (converged k/n, mean and range)
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.cluster import map_units
from experiments.cluster.units import sweep_member
from experiments.config import (
    ConfigError,
    ExperimentConfig,
    apply_overrides,
    config_from_dict,
    load_table,
)
from experiments.evaluate import (
    BASE_MAJORITY,
    BASE_PER_SYMBOL,
    METHOD_MACHINE,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    find_record,
)
from experiments.events import fit_normalizer, sequences_from_dataset
from experiments.report import REPORT_FILES
from experiments.report.sweep import short_value, sweep_markdown, sweep_table
from experiments.rundir import RunDir, log, show_bars
from experiments.stages import run_experiment
from experiments.stages.simulate import load_dataset_for, physics_key, with_encoding
from experiments.summary import ExperimentSummary, SweepSummary

__all__ = ["SWEEP_STAGES", "Sweep", "load_sweep", "run_member", "run_sweep"]

SWEEP_STAGES = ("all", "extract")
_OPTIONS = ("stages", "aggregate")


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A parsed sweep file: the base config and the validated config of every combination."""

    path: str
    base: ExperimentConfig
    keys: tuple[str, ...]
    combinations: tuple[tuple[Any, ...], ...]
    configs: tuple[ExperimentConfig, ...]
    stages: str = "all"
    aggregate: str | None = None

    def spec(self) -> dict[str, Any]:
        """What the sweep's run directory stores as its config: the base and the swept values."""
        values = [
            sorted({json.dumps(c[k]) for c in self.combinations}) for k in range(len(self.keys))
        ]
        spec: dict[str, Any] = {
            "base": self.base,
            "sweep": dict(zip(self.keys, values, strict=True)),
        }
        if self.stages != "all" or self.aggregate is not None:
            spec["options"] = {"stages": self.stages, "aggregate": self.aggregate}
        return spec

    def label(self, i: int) -> str:
        return ",".join(
            f"{k}={short_value(v)}" for k, v in zip(self.keys, self.combinations[i], strict=True)
        )


def load_sweep(path: str | Path, overrides: Sequence[str] = ()) -> Sweep:
    """Parse a sweep file; every combination is validated now (errors name the combination)."""
    where = str(path)
    table = apply_overrides(load_table(path), overrides)
    sweep = table.pop("sweep", None)
    if not isinstance(sweep, dict) or not sweep:
        raise ConfigError(f'{where}: [sweep] must be a table of "section.key" = [values, ...]')
    options = {k: sweep.pop(k) for k in list(sweep) if "." not in k}
    for k in options:
        if k not in _OPTIONS:
            raise ConfigError(
                f"{where}: sweep.{k}: unknown sweep option; allowed: {_OPTIONS} "
                '(swept keys are "section.key")'
            )
    stages = options.get("stages", "all")
    if stages not in SWEEP_STAGES:
        raise ConfigError(f"{where}: sweep.stages: expected one of {SWEEP_STAGES}, got {stages!r}")
    aggregate = options.get("aggregate")
    if aggregate is not None:
        if stages != "extract":
            raise ConfigError(f'{where}: sweep.aggregate: needs stages = "extract"')
        if aggregate not in sweep:
            raise ConfigError(
                f"{where}: sweep.aggregate: {aggregate!r} is not a swept key; swept: {list(sweep)}"
            )
    if not sweep:
        raise ConfigError(f'{where}: [sweep] must list at least one "section.key" = [values, ...]')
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
    return Sweep(where, base, tuple(keys), combos, tuple(configs), stages, aggregate)


def _metric(summary: ExperimentSummary, method: str, mode: str, stat: str) -> float | None:
    """The fold mean of ``stat`` of the (method, mode) record of the run's evaluation.json
    (None when the run has no such record); ``details.<name>`` reads a record's details."""
    r = find_record(summary.evaluation, method, mode)
    if r is None:
        return None
    if stat.startswith("details."):
        return r.details.get(stat.removeprefix("details."))
    return getattr(r, stat).mean


def run_sweep(
    sweep: Sweep, out_dir: str | Path, *, force: bool = False, executor: Any = None
) -> SweepSummary:
    """Run every combination of `sweep` under `out_dir` (resumable run by run; `out_dir` is a
    run directory of its own, locked while the sweep runs, holding the sweep's spec).

    executor: None (one member after another in this process, sharing datasets in memory) or a
    ``distributed.Client`` (``experiments.cluster``): each member one task; the first member of
    each distinct physics runs first, so the others re-encode its dataset instead of simulating.
    """
    if sweep.stages == "extract":
        return _run_extract_sweep(sweep, out_dir, force=force)
    root = RunDir(out_dir)
    with root.locked():
        root.prepare(sweep.spec(), force=force)  # with force the members' directories go too
        members = range(len(sweep.configs))
        if executor is None:
            done = map_units(sweep_member, sweep, root.path, members, datasets={})
        else:
            first: dict[str, int] = {}
            for i, config in enumerate(sweep.configs):
                first.setdefault(physics_key(config), i)
            lead = sorted(first.values())
            waves = (lead, [i for i in members if i not in first.values()])
            by_member: dict[int, Any] = {}
            for wave in waves:
                results = map_units(
                    sweep_member, sweep, root.path, wave, executor=executor, desc="sweep"
                )
                by_member.update(zip(wave, results, strict=True))
            done = [by_member[i] for i in members]
        summaries = [summary for summary, _ in done]
        rows = [row for _, row in done]
        table = sweep_table(sweep, rows)
        root.write_json("sweep.json", {"keys": list(sweep.keys), "rows": rows})
        root.write_text("sweep.md", sweep_markdown(sweep, rows))
    return SweepSummary(
        out_dir=root.path,
        name=sweep.base.name,
        runs=tuple(summaries),
        rows=tuple(rows),
        table=table,
        files=("config.json", "sweep.md", "sweep.json"),
    )


def _member_dataset(
    sweep: Sweep, root: Path, i: int, datasets: dict[str, mp.Dataset]
) -> mp.Dataset | None:
    """Member i's dataset without simulating: one of the same physics in ``datasets`` or on disk
    (its own ``dataset.npz``, else a finished member's of the same physics), re-encoded for it;
    None = the member simulates."""
    config = sweep.configs[i]
    key = physics_key(config)
    ds = datasets.get(key)
    if ds is not None:
        return with_encoding(ds, config)  # same pushes, other input symbols: no new simulation
    ds = load_dataset_for(config, root / f"{i:02d}" / "dataset.npz")
    if ds is not None:
        return ds
    for j, other in enumerate(sweep.configs):
        path = root / f"{j:02d}" / "dataset.npz"
        if j != i and physics_key(other) == key and path.is_file():
            try:
                return with_encoding(mp.load_dataset(path), config)
            except (ValueError, OSError) as e:
                log(f"simulate: ignoring {path} ({e})")
    return None


def run_member(
    sweep: Sweep, root: Path, i: int, datasets: dict[str, mp.Dataset]
) -> tuple[ExperimentSummary, dict[str, Any]]:
    """Run (or resume) member i of ``sweep`` in ``root/<i>``: (its summary, its sweep.json row).
    ``datasets`` (by physics key) gains the member's dataset."""
    config = sweep.configs[i]
    run_dir = root / f"{i:02d}"
    log(f"\n== sweep run {i + 1}/{len(sweep.configs)}: {sweep.label(i)} -> {run_dir}")
    ds = _member_dataset(sweep, root, i, datasets)
    rd = RunDir(run_dir, report_files=REPORT_FILES)
    with rd.locked():
        rd.prepare(config)
        summary = run_experiment(config, rd, dataset=ds)
    if ds is None:
        ds = mp.load_dataset(run_dir / "dataset.npz")
    datasets[physics_key(config)] = ds
    ev = rd.read_json("events.json")
    row = {
        "run": f"{i:02d}",
        **dict(zip(sweep.keys, sweep.combinations[i], strict=True)),
        "n_actions": summary.n_actions,
        "n_input_symbols": ev["n_input_symbols"],
        "n_inputs": summary.n_inputs,
        "one_push_fraction": ev["n_symbols_in_one_push_only"] / max(ev["n_inputs_observed"], 1),
        "iterations": summary.iterations,
        "n_states": summary.n_states,
        "converged": summary.converged,
        "stop_reason": summary.stop_reason,
        # held-out = the machine open loop, one step = the machine reset to the
        # observed pose, per-input / majority = the baselines open loop
        "accuracy": _metric(summary, METHOD_MACHINE, MODE_OPEN_LOOP, "accuracy"),
        "log_likelihood_per_step": _metric(
            summary, METHOD_MACHINE, MODE_OPEN_LOOP, "log_likelihood"
        ),
        "no_mass_fraction": _metric(summary, METHOD_MACHINE, MODE_OPEN_LOOP, "no_mass_fraction"),
        "unseen_input_fraction": _metric(
            summary, METHOD_MACHINE, MODE_OPEN_LOOP, "details.unseen_input_fraction"
        ),
        "per_input_accuracy": _metric(summary, BASE_PER_SYMBOL, MODE_OPEN_LOOP, "accuracy"),
        "majority_accuracy": _metric(summary, BASE_MAJORITY, MODE_OPEN_LOOP, "accuracy"),
        "one_step_accuracy": _metric(summary, METHOD_MACHINE, MODE_ONE_STEP, "accuracy"),
        "one_step_no_mass_fraction": _metric(
            summary, METHOD_MACHINE, MODE_ONE_STEP, "no_mass_fraction"
        ),
    }
    return summary, row


# --------------------------------------------------------------------------- stages = "extract"


def _dataset_for(
    config: ExperimentConfig, root: RunDir, datasets: dict[str, mp.Dataset], force: bool
) -> mp.Dataset:
    """The run's dataset: one simulation per distinct physics (``root/dataset-<hash>.npz``),
    re-encoded for the run's [encoding]; reloaded from disk when a sweep resumes."""
    key = physics_key(config)
    ds = datasets.get(key)
    if ds is None:
        name = f"dataset-{hashlib.sha256(key.encode()).hexdigest()[:12]}.npz"
        if root.exists(name) and not force:
            try:
                ds = with_encoding(mp.load_dataset(root / name), config)
            except (ValueError, OSError) as e:
                log(f"simulate: ignoring {name} ({e}); simulating again")
                ds = None
        if ds is None:
            log(f"simulate: {config.actions.mode} actions, backend {config.simulation.backend}")
            ds = mp.simulate(config.sim_config(), progress=show_bars())
            root.write_with(name, ds.save)
        datasets[key] = ds
    return with_encoding(ds, config)


def extraction_row(config: ExperimentConfig, dataset: mp.Dataset) -> dict[str, Any]:
    """Extract from ALL pushes of ``dataset`` (normaliser fitted on them): the row of the
    stages = "extract" table (converged, accepted iterations, states, extraction seconds).

    ``extract_seconds`` is the first call (it includes XLA compilation whenever the event count
    or the state dimension is new to the process: most of it on the paper's 90 pushes);
    ``warm_seconds`` repeats the same extraction compiled (same result, deterministic)."""
    index = range(len(dataset.actions))
    normalizer = fit_normalizer(dataset, config.events, index)
    seqs = sequences_from_dataset(dataset, config.events, index, normalizer)
    events = cx.Events.from_sequences(list(seqs.states), list(seqs.inputs), list(seqs.outputs))
    t0 = time.perf_counter()
    result = cx.extract(events, config.extract)
    seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    again = cx.extract(events, config.extract)
    warm = time.perf_counter() - t0
    m = result.machine
    if again.machine.to_json() != m.to_json():
        raise RuntimeError("extraction_row: the same extraction gave another machine")
    return {
        "n_pushes": len(seqs),
        "n_events": int(events.n_events),
        "dim": int(m.dim),
        "n_input_symbols": int(dataset.n_input_symbols),
        "n_inputs": len(np.unique(events.input)),
        "iterations": int(result.iterations),
        "n_states": int(m.n_states),
        "converged": bool(result.converged),
        "deterministic": bool(m.is_deterministic),
        "stop_reason": str(result.stop_reason),
        "extract_seconds": seconds,
        "warm_seconds": warm,
    }


def _run_extract_sweep(sweep: Sweep, out_dir: str | Path, *, force: bool) -> SweepSummary:
    root = RunDir(out_dir)
    t_sweep = time.perf_counter()
    with root.locked():
        root.prepare(sweep.spec(), force=force)
        datasets: dict[str, mp.Dataset] = {}
        rows = []
        for i, config in enumerate(sweep.configs):
            rd = RunDir(root / f"{i:03d}")
            with rd.locked():
                rd.prepare(config, force=force)
                if rd.exists("row.json") and not force:
                    row = rd.read_json("row.json")  # resumed: this combination is done
                else:
                    log(f"== sweep run {i + 1}/{len(sweep.configs)}: {sweep.label(i)}")
                    ds = _dataset_for(config, root, datasets, force)
                    row = {
                        "run": f"{i:03d}",
                        **dict(zip(sweep.keys, sweep.combinations[i], strict=True)),
                        **extraction_row(config, ds),
                    }
                    rd.write_json("row.json", row)
            rows.append(row)
        seconds = time.perf_counter() - t_sweep
        table = sweep_table(sweep, rows)
        root.write_json(
            "sweep.json",
            {"keys": list(sweep.keys), "rows": rows, "seconds_this_invocation": seconds},
        )
        root.write_text("sweep.md", sweep_markdown(sweep, rows, seconds=seconds))
    return SweepSummary(
        out_dir=root.path,
        name=sweep.base.name,
        runs=(),
        rows=tuple(rows),
        table=table,
        files=("config.json", "sweep.md", "sweep.json"),
    )
