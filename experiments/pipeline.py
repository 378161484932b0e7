"""The experiment driver: simulate -> events -> extract -> evaluate -> report, resumable.

This is the one impure host-side wrapper of the project (house style): it times the stages,
draws the progress bars, writes every stage's output atomically into the run directory, and skips
a stage on rerun when its output is present and consistent. Run directory layout::

    config.json        the resolved config (canonical JSON); a rerun with another config is refused
    dataset.npz        mjx_polyflap Dataset (reused when its stored sim config matches)
    events.json        train/held-out split + event-set summary (dataset hash it was built from)
    checkpoints/       orbax checkpoints of the extraction (cx.extract resumes from them)
    machine.json       the extracted machine (cx.Machine.from_json), written once extraction ends
    extraction.json    converged, stop_reason, per-iteration history
    evaluation.json    held-out table (CrySSMEx, baselines, AALpy if [compare])
    timings.json       seconds per stage (a stage skipped on resume keeps its first timing)
    summary.json, report.md, *.png, machine.dot   (report stage)

Killed at any moment and rerun, a run ends with the same machine.json byte for byte: the stages
before extraction are deterministic functions of the config, and extraction resumes from its last
orbax checkpoint (cryssmex_jax guarantees resume == uninterrupted run).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments import _io
from experiments.config import (
    ConfigError,
    ExperimentConfig,
    canonical_json,
    config_diff,
    config_hash,
    config_to_dict,
)
from experiments.evaluate import (
    Sequences,
    evaluate_machine,
    evaluate_machine_one_step,
    evaluate_majority,
    evaluate_per_input,
    sequences_from_dataset,
    split_actions,
)

__all__ = ["RunDirError", "Summary", "load_dataset_for", "run"]

STAGES = ("simulate", "events", "extract", "evaluate", "report")
# Keys that only change what the report draws: a rerun with a change here redoes the report only.
_REPORT_ONLY = ("description", "report.")


class RunDirError(ValueError):
    """The run directory cannot be used for this config (differs, or is not a run directory)."""


@dataclasses.dataclass(frozen=True)
class Summary:
    """What a finished run produced (also written as summary.json)."""

    out_dir: Path
    name: str
    n_actions: int
    n_events: int
    n_inputs: int
    n_outputs: int
    iterations: int
    n_states: int
    converged: bool
    stop_reason: str
    timings: dict[str, float]
    evaluation: tuple[dict[str, Any], ...]
    files: tuple[str, ...]
    resumed: tuple[str, ...]


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- run directory


def _prepare_dir(config: ExperimentConfig, out: Path, force: bool) -> None:
    """Create / check the run directory; refuse a differing stored config (unless force)."""
    stored_path = out / "config.json"
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not stored_path.is_file():
        raise RunDirError(
            f"{out}: not empty and has no config.json, so it is not a run directory; "
            "refusing to write into it (choose another --out)"
        )
    if force and stored_path.is_file():
        _log(f"--force: removing the previous run in {out}")
        for child in out.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    out.mkdir(parents=True, exist_ok=True)
    new = config_to_dict(config)
    if stored_path.is_file():
        old = _io.read_json(stored_path)
        diff = config_diff(old, new)
        hard = [k for k in diff if not (k == "description" or k.startswith("report."))]
        if hard:
            raise RunDirError(
                f"{out}: the stored config differs from the requested one in "
                + ", ".join(hard)
                + " (use --force to start over, or another --out)"
            )
        if diff:  # only report settings changed: keep the results, redo the report
            for name in ("summary.json", "report.md"):
                (out / name).unlink(missing_ok=True)
    _io.write_text(stored_path, canonical_json(config))


# --------------------------------------------------------------------------- stages


def load_dataset_for(config: ExperimentConfig, path: Path) -> Any | None:
    """The dataset at `path` if it exists, loads, and was simulated with this config; else None."""
    if not path.is_file():
        return None
    try:
        ds = mp.load_dataset(path)
    except (ValueError, OSError) as e:
        _log(f"simulate: ignoring unreadable {path.name} ({e}); simulating again")
        return None
    if ds.config != config.sim_config():
        _log(f"simulate: {path.name} was simulated with another config; simulating again")
        return None
    return ds


def physics_key(config: ExperimentConfig) -> str:
    """Canonical JSON of the sim config without its encoding: equal keys = the same physics."""
    return canonical_json(dataclasses.replace(config.sim_config(), encoding=mp.EncodingConfig()))


def with_encoding(dataset: Any, config: ExperimentConfig) -> Any:
    """`dataset` re-encoded for `config` when it holds the same physics (only [encoding] differs).

    The input symbols are a pure function of the actions, lengths, encoding and push protocol
    (mp.encode_inputs), so a dataset of the same simulated pushes needs no new simulation.
    Raises ValueError if the physics differ.
    """
    target = config.sim_config()
    if dataset.config == target:
        return dataset
    if dataclasses.replace(dataset.config, encoding=target.encoding) != target:
        raise ValueError("with_encoding: the dataset was simulated with other physics")
    inputs, n_symbols = mp.encode_inputs(
        dataset.actions, dataset.length, target.encoding, target.push
    )
    # encode_inputs pads to the config's longest push; the dataset stores its own longest only.
    inputs = inputs[:, : dataset.inputs.shape[1]]
    return dataclasses.replace(dataset, inputs=inputs, n_input_symbols=n_symbols, config=target)


def _stage_simulate(config: ExperimentConfig, out: Path, dataset: Any | None) -> tuple[Any, bool]:
    path = out / "dataset.npz"
    ds = load_dataset_for(config, path)
    if ds is not None:
        return ds, True
    if dataset is None:
        _log(f"simulate: {config.actions.mode} actions, backend {config.simulation.backend}")
        dataset = mp.simulate(config.sim_config(), progress=True)
    _io.write_with(path, dataset.save)
    return dataset, False


def _events_record(config: ExperimentConfig, dataset: Any) -> dict[str, Any]:
    n = len(dataset.actions)
    train_idx, held_idx = split_actions(n, config.evaluation)
    train = sequences_from_dataset(dataset, config.events, train_idx)
    x_train = np.concatenate(train.inputs) if train.n_steps else np.zeros(0, np.int64)
    # How often an input symbol recurs across pushes: the encoding point.
    pushes_per_symbol: dict[int, int] = {}
    for xs in train.inputs:
        for x in np.unique(xs):
            pushes_per_symbol[int(x)] = pushes_per_symbol.get(int(x), 0) + 1
    counts = np.asarray(list(pushes_per_symbol.values()) or [0])
    return {
        "dataset_hash": dataset.content_hash,
        "events_hash": config_hash(config.events) + config_hash(config.evaluation),
        "train": [int(i) for i in train_idx],
        "held_out": [int(i) for i in held_idx],
        "n_train_pushes": len(train_idx),
        "n_held_out_pushes": len(held_idx),
        "n_events": int(train.n_steps),
        "state_components": list(config.events.state),
        "n_input_symbols": int(dataset.n_input_symbols),
        "n_inputs_observed": len(pushes_per_symbol),
        "n_symbols_in_one_push_only": int((counts == 1).sum()) if pushes_per_symbol else 0,
        "mean_pushes_per_symbol": float(counts.mean()) if pushes_per_symbol else 0.0,
        "n_outputs_observed": len(np.unique(np.concatenate(train.outputs))) if train.n_steps else 0,
        "n_train_events_input_max": int(x_train.max()) if len(x_train) else -1,
    }


def _stage_events(config: ExperimentConfig, out: Path, dataset: Any) -> tuple[dict, bool]:
    path = out / "events.json"
    fresh = _events_record(config, dataset)
    if path.is_file():
        old = _io.read_json(path)
        if old == _io.roundtrip(fresh):
            return old, True
        _log("events: dataset or split changed; discarding the extraction")
        for name in ("machine.json", "extraction.json", "evaluation.json", "summary.json"):
            (out / name).unlink(missing_ok=True)
        shutil.rmtree(out / "checkpoints", ignore_errors=True)
    _io.write_json(path, fresh)
    return fresh, False


def _sequences(config: ExperimentConfig, dataset: Any, record: dict) -> tuple[Sequences, Sequences]:
    train = sequences_from_dataset(dataset, config.events, record["train"])
    held = sequences_from_dataset(dataset, config.events, record["held_out"])
    return train, held


def _record_dict(rec: Any) -> dict[str, Any]:
    if dataclasses.is_dataclass(rec):
        d = {f.name: getattr(rec, f.name) for f in dataclasses.fields(rec)}
    elif isinstance(rec, dict):
        d = dict(rec)
    else:
        d = dict(vars(rec))
    return {k: (v.item() if hasattr(v, "item") else v) for k, v in d.items()}


def remaining_entropy(rec: dict[str, Any]) -> float:
    """Σ n·H_Y + Σ n·H_Q of an iteration record (in nats or bits, as cryssmex_jax reports)."""
    return float(rec.get("sum_n_HY", 0.0)) + float(rec.get("sum_n_HQ", 0.0))


def _progress_bar(config: ExperimentConfig) -> tuple[Callable[[Any], None], Callable[[], None]]:
    from tqdm.auto import tqdm

    total = getattr(config.extract, "max_iterations", None)
    bar = tqdm(total=total, desc="extract", unit="it", file=sys.stderr, dynamic_ncols=True)
    delay = float(os.environ.get("EXPERIMENTS_TEST_ITERATION_DELAY", "0") or 0)

    def progress(rec: Any) -> None:
        d = _record_dict(rec)
        bar.update(1)
        bar.set_postfix_str(f"|Q|={d.get('n_states')} H={remaining_entropy(d):.4g}")
        if delay:  # test hook: widen the window in which a SIGKILL lands inside extraction
            time.sleep(delay)

    return progress, bar.close


def _stage_extract(config: ExperimentConfig, out: Path, train: Sequences) -> tuple[Any, dict, bool]:
    mpath, xpath = out / "machine.json", out / "extraction.json"
    if mpath.is_file() and xpath.is_file():
        return cx.Machine.from_json(mpath.read_text(encoding="utf-8")), _io.read_json(xpath), True
    if train.n_steps == 0:
        raise ValueError("extract: the training pushes have no recorded steps (no events)")
    events = cx.Events.from_sequences(list(train.states), list(train.inputs), list(train.outputs))
    progress, close = _progress_bar(config)
    try:
        result = cx.extract(
            events, config.extract, checkpoint_dir=out / "checkpoints", progress=progress
        )
    finally:
        close()
    machine = result.machine
    history = [_record_dict(r) for r in result.history]
    record = {
        "converged": bool(result.converged),
        "stop_reason": str(result.stop_reason),
        "iterations": len(history),
        "n_states": int(machine.n_states),
        "n_inputs": int(machine.n_inputs),
        "n_outputs": int(machine.n_outputs),
        "is_deterministic": bool(machine.is_deterministic),
        "history": history,
    }
    # extraction.json last: its presence marks the stage done (machine.json alone is not enough).
    _io.write_text(mpath, machine.to_json())
    _io.write_json(xpath, record)
    return machine, record, False


def _stage_evaluate(
    config: ExperimentConfig, out: Path, machine: Any, train: Sequences, held: Sequences
) -> tuple[list[dict], bool]:
    path = out / "evaluation.json"
    if path.is_file():
        return _io.read_json(path)["rows"], True
    eps = config.evaluation.eps
    n_out = len(mp.LABELS)
    rows = []
    if len(held):
        rows.append(evaluate_machine(machine, train, held, eps, method="CrySSMEx"))
        rows.append(evaluate_machine_one_step(machine, train, held, eps))
        rows.append(evaluate_majority(train, held, n_out, eps))
        rows.append(evaluate_per_input(train, held, n_out, eps))
        if config.compare is not None and config.compare.aalpy:
            rows.append(_compare_row(config, train, held))
    # The fit on the training pushes themselves: a lookup table scores 1.0 here.
    rows.append(evaluate_machine(machine, train, train, eps, method="CrySSMEx (training pushes)"))
    _io.write_json(path, {"eps": eps, "rows": rows})
    return _io.read_json(path)["rows"], False


def _compare_row(config: ExperimentConfig, train: Sequences, held: Sequences) -> dict[str, Any]:
    try:
        from experiments.compare import compare_aalpy
    except ImportError as e:
        _log(f"evaluate: [compare] needs experiments.compare ({e}); row left out")
        return {"method": "AALpy IOAlergia", "error": f"experiments.compare unavailable: {e}"}
    row = dict(compare_aalpy(train.pairs(), held.pairs(), config.compare, n_outputs=len(mp.LABELS)))
    row.setdefault(
        "unseen_input_fraction",
        evaluate_majority(train, held, len(mp.LABELS), 1e-6)["unseen_input_fraction"],
    )
    return row


# --------------------------------------------------------------------------- entry point


def run(
    config: ExperimentConfig,
    out_dir: str | Path,
    *,
    force: bool = False,
    dataset: Any | None = None,
) -> Summary:
    """Run (or resume) the experiment `config` in `out_dir`; returns the Summary.

    force:   start over (removes the previous run's files in `out_dir` first).
    dataset: an already simulated mp.Dataset for exactly config.sim_config() (the sweep passes
             one to reuse physics across runs); None = simulate (or reuse out_dir/dataset.npz).
    If config.active is set, delegates to experiments.active.run_active(config, out_dir).
    Raises RunDirError when out_dir holds a run of a different config (naming the keys).
    """
    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"run: config must be an ExperimentConfig, got {type(config).__name__}")
    out = Path(out_dir)
    if config.active is not None:
        from experiments.active import run_active

        if force and (out / "config.json").is_file():
            shutil.rmtree(out)
        return run_active(config, out)
    if dataset is not None and dataset.config != config.sim_config():
        raise ConfigError("run: the dataset passed in was simulated with another config")
    _prepare_dir(config, out, force)
    timings_path = out / "timings.json"
    timings: dict[str, float] = _io.read_json(timings_path) if timings_path.is_file() else {}
    resumed: list[str] = []

    def timed(stage: str, fn: Callable[[], Any]) -> Any:
        t0 = time.perf_counter()
        value, skipped = fn()
        if skipped:
            resumed.append(stage)
            _log(f"{stage}: already done, reused")
        else:
            timings[stage] = time.perf_counter() - t0
            _io.write_json(timings_path, timings)
            _log(f"{stage}: done in {timings[stage]:.1f} s")
        return value

    ds = timed("simulate", lambda: _stage_simulate(config, out, dataset))
    record = timed("events", lambda: _stage_events(config, out, ds))
    train, held = _sequences(config, ds, record)
    machine, extraction = _timed_extract(timed, config, out, train)
    rows = timed("evaluate", lambda: _stage_evaluate(config, out, machine, train, held))

    from experiments.report import write_report

    files = timed(
        "report",
        lambda: write_report(
            config, out, ds, machine, record, extraction, rows, timings, tuple(resumed)
        ),
    )
    summary = Summary(
        out_dir=out,
        name=config.name,
        n_actions=len(ds.actions),
        n_events=int(record["n_events"]),
        n_inputs=int(record["n_inputs_observed"]),
        n_outputs=int(extraction["n_outputs"]),
        iterations=int(extraction["iterations"]),
        n_states=int(extraction["n_states"]),
        converged=bool(extraction["converged"]),
        stop_reason=str(extraction["stop_reason"]),
        timings={k: timings[k] for k in STAGES if k in timings},
        evaluation=tuple(rows),
        files=tuple(files),
        resumed=tuple(resumed),
    )
    return summary


def _timed_extract(timed: Callable, config: ExperimentConfig, out: Path, train: Sequences):
    def fn() -> tuple[tuple[Any, dict], bool]:
        machine, record, skipped = _stage_extract(config, out, train)
        return (machine, record), skipped

    return timed("extract", fn)
