"""One fold of a config's k-fold evaluation, scored as ``python -m experiments`` scores it.

The study behind the full grid's state (README, full-grid bullet; ``configs/full_grid.toml``):
each variant is a ``--set`` override of the config, extracted on one fold's training pushes of
an already simulated dataset by the pipeline's own steps (``fold_data``, its checkpointed
extraction, ``score_fold``), so a row of the study is a row of the run.

``--inner`` chooses a setting without touching a test push: it extracts on the fold's *fit*
part and scores its *selection* part (``experiments.evaluate.inner_positions``, the inner split
every method's smoothing weight is chosen on, drawn as ``--split`` draws it). ``--smooth`` adds that inner machine to score the
smoothed log-likelihood as the run does (a second extraction).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/study_fold.py configs/full_grid.toml \\
        --dataset runs/full_grid/dataset.npz --inner --set 'events.scale=[...]' --out w40.json

Writes the scores, the extraction's stop, states, iterations and seconds as JSON (``--out``)
and prints the machine's, persistence's and Markov's main rows.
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
from experiments.pipeline import _extract, with_encoding
from experiments.rundir import RunDir

SHOWN = (("one_step", None), ("forecast", 10), ("outcome", None))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config", help="a configs/*.toml")
    ap.add_argument("--dataset", required=True, help="dataset.npz of a run of that config")
    ap.add_argument("--fold", type=int, default=0)
    ap.add_argument("--split", default="pushes", help="split kind (experiments.evaluate.splits)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--inner", action="store_true", help="fit / selection split of the fold")
    ap.add_argument("--smooth", action="store_true", help="smoothed log-likelihood (2nd machine)")
    ap.add_argument("--out", default="", help="JSON file of the scores")
    a = ap.parse_args(argv)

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

    # The run's own fold steps (extraction with checkpoints, score_fold with its inner-split
    # machine), in a scratch run directory.
    with tempfile.TemporaryDirectory(prefix="study_fold-") as tmp:
        rd = RunDir(tmp)
        t0 = time.perf_counter()
        result = _extract(cfg, fd.train, rd / "fold" / "checkpoints", None)
        seconds = time.perf_counter() - t0
        machine = cx.Machine.from_json(result.machine.to_json())  # as the run reloads it
        scores = score_fold(cfg, rd, "fold", machine, fd)
    out = {
        "config": a.config,
        "set": a.set,
        "fold": a.fold,
        "split": a.split,
        "inner": a.inner,
        "extract_s": seconds,
        "stop": result.stop_reason,
        "states": machine.n_states,
        "iterations": result.iterations,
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
