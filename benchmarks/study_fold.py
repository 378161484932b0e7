"""One fold of a config's k-fold evaluation, scored as ``python -m experiments`` scores it.

The study behind the full grid's state (docs/design/state-weights.md; ``configs/full_grid.toml``):
each variant is a ``--set`` override of the config, extracted on one fold's training pushes of
an already simulated dataset by the pipeline's own steps (``fold_data``, its checkpointed
extraction, ``score_fold``), so a row of the study is a row of the run.

``--inner`` chooses a setting without touching a test push: it extracts on the fold's *fit*
part and scores its *selection* part (``experiments.evaluate.inner_positions``, the inner split
every method's smoothing weight is chosen on, drawn as ``--split`` draws it). ``--smooth`` adds that inner machine to score the
smoothed log-likelihood as the run does (a second extraction).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/study_fold.py configs/full_grid.toml \\
        --dataset runs/full_grid/dataset.npz --inner --set 'events.scale=[...]' --out w40.json

``--joint-output`` extracts with a richer output symbol, (label, X): X = the push's outcome class
(``outcome``) or the label K steps later (``future:K``, the push's last label past its end), so
the output-entropy splits separate by X too; the machine is then scored as a label machine, X
summed out of its transitions (:func:`label_machine`).

Writes the scores, the extraction's stop, states (after each iteration too), iterations and
seconds as JSON (``--out``), the machine with ``--machine`` (read by ``study_forecast.py``), and
prints the machine's, persistence's and Markov's main rows.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import load_config
from experiments.evaluate import fold_data, inner_fold, inner_positions, outer_folds, score_fold
from experiments.rundir import RunDir
from experiments.stages.extract import extract_events
from experiments.stages.simulate import with_encoding

SHOWN = (("one_step", None), ("forecast", 10), ("outcome", None))


def fold_arguments(description: str) -> argparse.ArgumentParser:
    """The arguments that name one fold of a config (shared with ``study_forecast.py``)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("config", help="a configs/*.toml")
    ap.add_argument("--dataset", required=True, help="dataset.npz of a run of that config")
    ap.add_argument("--fold", type=int, default=0)
    ap.add_argument("--split", default="pushes", help="split kind (experiments.evaluate.splits)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--inner", action="store_true", help="fit / selection split of the fold")
    ap.add_argument("--smooth", action="store_true", help="smoothed log-likelihood (2nd machine)")
    ap.add_argument("--out", default="", help="JSON file of the scores")
    ap.add_argument("--machine", default="", help="machine JSON (written after the extraction)")
    ap.add_argument(
        "--joint-output",
        default="",
        metavar="outcome|future:K",
        help="extract with the output symbol (label, X), score with X summed out",
    )
    return ap


def joint_outputs(fd, spec: str) -> tuple[tuple[np.ndarray, ...], int]:
    """(the training pushes' output symbols label * k + X, k) for ``--joint-output`` ``spec``."""
    tr = fd.train
    if spec == "outcome":
        k = fd.n_outcomes
        return tuple(y * k + o for y, o in zip(tr.outputs, fd.outcome_train, strict=True)), k
    kind, _, h = spec.partition(":")
    if kind != "future" or not h.isdigit() or int(h) < 1:
        raise SystemExit(f"--joint-output {spec!r}: expected 'outcome' or 'future:K', K >= 1")
    k, h = fd.n_outputs, int(h)
    later = (np.concatenate([y[h:], np.repeat(y[-1:], min(h, len(y)))]) for y in tr.outputs)
    return tuple(y * k + z for y, z in zip(tr.outputs, later, strict=True)), k


def label_machine(machine: cx.Machine, k: int, n_labels: int) -> cx.Machine:
    """``machine`` (output symbols label * k + X) with X summed out of its transitions."""
    d = json.loads(machine.to_json())
    t = d["transitions"]
    key = np.stack([t["q"], t["x"], np.asarray(t["y"]) // k, t["next_q"]], axis=1)
    rows, inv = np.unique(key, axis=0, return_inverse=True)  # sorted (q, x, y, q'), as stored
    count = np.zeros(len(rows), np.int64)
    np.add.at(count, inv.reshape(-1), t["count"])
    d["transitions"] = dict(zip(("q", "x", "y", "next_q"), rows.T.tolist(), strict=True))
    d["transitions"]["count"] = count.tolist()
    d["n_outputs"] = n_labels
    return cx.Machine.from_json(json.dumps(d))


def study_fold(a: argparse.Namespace):
    """(config, FoldData) of the fold ``a`` names (the inner split's with ``a.inner``)."""
    cfg = load_config(a.config, a.set)
    ev = dataclasses.replace(cfg.evaluation, smoothing=a.smooth)
    cfg = dataclasses.replace(cfg, evaluation=ev)
    ds = with_encoding(mp.load_dataset(a.dataset), cfg)
    n = len(ds.actions)
    folds = outer_folds(ds.actions, a.split, ev.folds, ev.seed)
    if not 0 <= a.fold < len(folds):
        raise SystemExit(f"--fold {a.fold}: the {a.split} split has {len(folds)} folds")
    held = folds[a.fold].test
    fd, _ = fold_data(ds, cfg, np.setdiff1d(np.arange(n), held), held, a.split)
    if a.inner:
        fd = inner_fold(fd, *inner_positions(fd, ev.selection_fraction, ev.seed))
    return cfg, fd


def main(argv=None) -> dict:
    a = fold_arguments(__doc__.split("\n\n")[0]).parse_args(argv)
    if a.joint_output and a.smooth:  # the inner machine of --smooth is extracted on the labels
        raise SystemExit("--joint-output and --smooth: not together")
    cfg, fd = study_fold(a)

    # The run's own fold steps (extraction with checkpoints, score_fold with its inner-split
    # machine), in a scratch run directory.
    with tempfile.TemporaryDirectory(prefix="study_fold-") as tmp:
        rd = RunDir(tmp)
        train, k = fd.train, 1
        if a.joint_output:
            outputs, k = joint_outputs(fd, a.joint_output)
            train = dataclasses.replace(train, outputs=outputs)
        t0 = time.perf_counter()
        result = extract_events(cfg, train, rd / "fold" / "checkpoints", None)
        seconds = time.perf_counter() - t0
        machine = cx.Machine.from_json(result.machine.to_json())  # as the run reloads it
        if k > 1:
            machine = label_machine(machine, k, fd.n_outputs)
        if a.machine:
            with open(a.machine, "w") as f:
                f.write(machine.to_json())
        scores = score_fold(cfg, rd, "fold", machine, fd)
    out = {
        "config": a.config,
        "set": a.set,
        "fold": a.fold,
        "split": a.split,
        "inner": a.inner,
        "joint_output": a.joint_output,
        "extract_s": seconds,
        "stop": result.stop_reason,
        "states": machine.n_states,
        "iterations": result.iterations,
        "states_by_iteration": [r.n_states for r in result.history],
        "scores": [s.to_dict() for s in scores],
    }
    print(
        f"{out['stop']}: {out['states']} states, {out['iterations']} iterations, "
        f"{seconds:.0f} s extraction"
    )
    for s in scores:
        if s.method in ("CrySSMEx", "persistence", "Markov") and (s.mode, s.horizon) in SHOWN:
            h = "" if s.horizon is None else f" h = {s.horizon}"
            smoothed = s.to_dict().get("log_likelihood_smoothed", float("nan"))
            print(
                f"  {s.mode}{h:<7} {s.method:<12} accuracy {s.accuracy:.3f}  "
                f"log-lik. {s.log_likelihood:.3f}  smoothed {smoothed:.3f}"
            )
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
