"""A committee of machines on one fold (``study_fold.py``'s): does averaging cells help?

Each member is a machine extracted, by the run's own checkpointed extraction, on a random part
of the fold's training pushes (``--keep`` of the pushes, or of the start positions with ``--by
positions``); the committee forecasts by the mean of its members' per-step distributions (each
filled by its fallback where it has no mass, as the evaluation scores it). Every member's cells
cut the state space elsewhere, so the mean is a finer, smoother partition than one machine's:
the question is whether that carries over to held-out start positions better than one machine
of all the training pushes, which is scored beside it (``full``), alone and as one more member.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/study_committee.py configs/full_grid_frame.toml \\
        --dataset runs/gen-frame/dataset.npz --split start_positions --inner --fold 0 \\
        --members 10 --keep 0.7 --out committee.json
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time

import numpy as np

import cryssmex_jax as cx
from benchmarks.study_fold import fold_arguments, study_fold
from experiments.evaluate.modes import machine_predictions
from experiments.evaluate.scoring import score, smoothed
from experiments.rundir import RunDir
from experiments.stages.extract import extract_events

ROWS = (("one_step", None), ("forecast", 5), ("forecast", 10))


def _part(fd, idx: np.ndarray):
    """The fold with only the training pushes at positions ``idx`` (the test pushes kept)."""
    grid = None if fd.grid_train is None else fd.grid_train[idx]
    return dataclasses.replace(
        fd,
        train=fd.train.subset(idx),
        outcome_train=fd.outcome_train[idx],
        actions_train=fd.actions_train[idx],
        grid_train=grid,
        inner=None,
    )


def _filled(cfg, fd, rd: RunDir, name: str) -> tuple[dict, int]:
    """({(mode, horizon): the filled distributions [B, T, L] and targets}, states) of a machine
    extracted on ``fd``'s training pushes."""
    ev = cfg.evaluation
    result = extract_events(cfg, fd.train, rd / name / "checkpoints", None)
    machine = cx.Machine.from_json(result.machine.to_json())
    preds = machine_predictions(
        machine,
        fd,
        horizons=ev.horizons,
        filter_outputs=ev.filter_outputs,
        backoff=ev.backoff,
        outcome=ev.outcome,
        modes=("one_step", "forecast"),
    )
    out = {(p.mode, p.horizon): (smoothed(p, 0.0), p.targets) for p in preds}
    return out, machine.n_states


def main(argv=None) -> dict:
    ap = fold_arguments(__doc__.split("\n\n")[0])
    ap.add_argument("--members", type=int, default=10)
    ap.add_argument("--keep", type=float, default=0.7, help="share of the pushes a member sees")
    ap.add_argument("--by", choices=("pushes", "positions"), default="pushes")
    ap.add_argument("--member-seed", type=int, default=0)
    a = ap.parse_args(argv)
    cfg, fd = study_fold(a)
    rng = np.random.default_rng(a.member_seed)
    positions = fd.grid_train[:, 0]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="study_committee-") as tmp:
        rd = RunDir(tmp)
        full, full_states = _filled(cfg, fd, rd, "full")
        members, states = [], []
        for k in range(a.members):
            if a.by == "positions":
                groups = np.unique(positions)
                kept = rng.choice(groups, size=max(1, round(a.keep * len(groups))), replace=False)
                idx = np.flatnonzero(np.isin(positions, kept))
            else:
                n_train = len(fd.train)
                idx = np.sort(rng.choice(n_train, size=round(a.keep * n_train), replace=False))
            m, n = _filled(cfg, _part(fd, idx), rd, f"member{k}")
            members.append(m)
            states.append(n)
    rows = {}
    for key in ROWS:
        if key not in full:
            continue
        p_full, targets = full[key]
        mean = np.mean([m[key][0] for m in members], axis=0)
        with_full = (mean * len(members) + p_full) / (len(members) + 1)
        rows[f"{key[0]} h={key[1] or 1}"] = {
            "full": score(p_full, targets).accuracy,
            "committee": score(mean, targets).accuracy,
            "committee_and_full": score(with_full, targets).accuracy,
        }
    out = {
        "config": a.config,
        "set": a.set,
        "split": a.split,
        "fold": a.fold,
        "inner": a.inner,
        "members": a.members,
        "keep": a.keep,
        "by": a.by,
        "states_full": full_states,
        "states_members": states,
        "seconds": time.perf_counter() - t0,
        "accuracy": rows,
    }
    print(f"full: {full_states} states; members: {states}")
    for name, r in rows.items():
        print(
            f"  {name:<14} full {r['full']:.3f}  committee {r['committee']:.3f}  "
            f"committee + full {r['committee_and_full']:.3f}"
        )
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
