"""The recurrent peer (experiments.peers.network): training time and accuracy, against persistence.

    python benchmarks/bench_recurrent.py synthetic [--lr 1e-3 3e-3 1e-2]   # push-like toy task
    python benchmarks/bench_recurrent.py real DATASET.npz [--no-states]      # an mjx_polyflap dataset
    python benchmarks/bench_recurrent.py synthetic --json benchmarks/out/bench_recurrent.json

Modes (rows of ``RecurrentModel.output_probs``): one-step = observed_until T (teacher forced);
forecast h = the label h steps after the last observed one, from every cut t0 = 1..T_i - h
(reported at h = --horizon and as the mean of the per-h accuracies over h = 1..--horizon);
outcome = observed_until 0 (open loop from s_0). Persistence predicts the last observed label (row
0 of one-step: the training pushes' most frequent first label). Real data: states = the flap pose
(6) and the finger position (3), z-scored on the training pushes' recorded frames; motor = the
dataset's motor features; a seeded 80/20 split of the pushes (seed 0).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from experiments.peers.network import PushSequences, RecurrentConfig, fit_recurrent
from experiments.provenance import benchmark_stamp, provenance


def push_like(n: int, seed: int) -> PushSequences:
    """A deterministic toy with the scenario's shape: motor (position, speed, angle) sets the
    contact step and whether the flap slides or tilts; labels 0 no motion, 1 sliding, 2 tilting,
    3 falling (3 steps), 4 at rest after the fall; states (slide, tilt) with noise sd 0.05."""
    r = np.random.default_rng(seed)
    pos, ang = r.uniform(-1, 1, n), r.uniform(-1, 1, n)
    speed = r.integers(0, 3, n)
    lengths = np.array([60, 50, 40])[speed]
    t_max = 60
    t = np.arange(t_max + 1)[None, :]
    contact = np.round(8 + 6 * (pos + 1))[:, None]
    tilts = (ang > -0.2)[:, None]
    rate = (0.03 * (1 + speed) * (ang + 1.5))[:, None]
    since = np.maximum(t - contact, 0)
    tilt = np.where(tilts, np.minimum(rate * since, 1.0), 0.0)
    fall = np.where(tilts, np.ceil(1.0 / rate) + contact, np.inf)  # step the tilt reaches 1
    slide = np.where(tilts, 0.0, 0.02 * (1 + speed)[:, None] * since)
    tt = t[:, 1:]
    y = np.where(tt <= contact, 0, np.where(~tilts, 1, 2))
    y = np.where(tilts & (tt > fall), 3, y)
    y = np.where(tilts & (tt > fall + 3), 4, y)
    y = np.where(np.arange(t_max)[None, :] < lengths[:, None], y, -1)
    states = np.stack([slide, tilt], -1) + r.normal(0, 0.05, (n, t_max + 1, 2))
    states = (states - states.mean((0, 1))) / states.std((0, 1))
    motor = np.stack([pos, speed - 1.0, ang], -1)
    return PushSequences(states, motor, y.astype(np.int64), lengths, 5)


def scores(model, train: PushSequences, held: PushSequences, horizon: int) -> dict[str, float]:
    """Accuracy of the model and of persistence in the one-step, forecast h and outcome modes."""
    t_steps = held.n_steps
    rec = held.outputs >= 0
    y = held.outputs
    first = np.bincount(train.outputs[:, 0][train.lengths > 0], minlength=train.n_outputs)
    persist = np.concatenate([np.full((len(held), 1), first.argmax()), y[:, :-1]], 1)
    p1 = model.output_probs(held, t_steps).argmax(-1)
    p0 = model.output_probs(held, 0).argmax(-1)
    hit_m, hit_p, n = np.zeros(horizon), np.zeros(horizon), np.zeros(horizon)
    for t0 in range(1, t_steps):
        pf = model.output_probs(held, t0).argmax(-1)  # [B, T]
        for h in range(1, min(horizon, t_steps - t0) + 1):
            row = t0 + h - 1  # predicts y_{t0+h}; the last observed label is y_{t0}
            ok = row < held.lengths
            hit_m[h - 1] += (pf[:, row] == y[:, row])[ok].sum()
            hit_p[h - 1] += (y[:, t0 - 1] == y[:, row])[ok].sum()
            n[h - 1] += ok.sum()
    acc_m, acc_p = hit_m / np.maximum(n, 1), hit_p / np.maximum(n, 1)
    majority = np.bincount(train.outputs[train.outputs >= 0]).argmax()
    return {
        "one_step": float((p1 == y)[rec].mean()),
        "one_step_persistence": float((persist == y)[rec].mean()),
        f"forecast_h{horizon}": float(acc_m[-1]),
        f"forecast_h{horizon}_persistence": float(acc_p[-1]),
        f"forecast_mean_h1-{horizon}": float(acc_m.mean()),
        f"forecast_mean_h1-{horizon}_persistence": float(acc_p.mean()),
        "outcome": float((p0 == y)[rec].mean()),
        "outcome_majority": float((y == majority)[rec].mean()),
    }


def _report(name: str, model, rep, train, held, horizon: int) -> dict:
    """Print one fit's line and return it as a row (the ``--json`` output's)."""
    s = scores(model, train, held, horizon)
    print(
        f"{name}: fit {rep.seconds:.1f} s ({rep.epochs} epochs, best {rep.best_epoch}, "
        f"{rep.n_train} train + {rep.n_validation} validation pushes, "
        f"{model.n_parameters} parameters)"
    )
    print("   " + "  ".join(f"{k} {v:.3f}" for k, v in s.items()))
    return {
        "fit": name,
        "fit_s": rep.seconds,
        "epochs": rep.epochs,
        "best_epoch": rep.best_epoch,
        "parameters": model.n_parameters,
        **s,
    }


def real(path: str, no_states: bool, cfg: RecurrentConfig, horizon: int) -> dict:
    import mjx_polyflap as mp

    ds = mp.load_dataset(path)
    n = len(ds)
    perm = np.random.default_rng(0).permutation(n)
    n_held = round(0.2 * n)
    held_i, train_i = np.sort(perm[:n_held]), np.sort(perm[n_held:])
    raw = np.concatenate([ds.poses, ds.finger[..., :3]], -1)  # [N, F, 9]
    frames = np.arange(raw.shape[1])[None, :] <= ds.length[:, None]
    tr = raw[train_i][frames[train_i]]
    sd = tr.std(0)
    states = (raw - tr.mean(0)) / np.where(sd > 0, sd, 1.0)
    if no_states:
        states = states[..., :0]
    seqs = PushSequences(
        states, np.asarray(ds.motor_features), np.asarray(ds.output_symbols), ds.length, 5
    )
    train, held = seqs.take(train_i), seqs.take(held_i)
    model, rep = fit_recurrent(train, cfg)
    what = "labels only" if no_states else "flap pose + finger"
    name = f"{path} ({what}, {cfg.cell} {cfg.hidden}, teacher forcing {cfg.teacher_forcing:g})"
    return _report(name, model, rep, train, held, horizon)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task", choices=["synthetic", "real"])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--lr", type=float, nargs="+", default=[RecurrentConfig().learning_rate])
    ap.add_argument("--no-states", action="store_true")
    ap.add_argument("--cell", default="lstm")
    ap.add_argument(
        "--teacher-forcing", type=float, nargs="+", default=[RecurrentConfig().teacher_forcing]
    )
    ap.add_argument("--horizon", type=int, default=10)
    ap.add_argument("--max-epochs", type=int, default=RecurrentConfig().max_epochs)
    ap.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="PATH",
        help="also write the rows, stamped (for python -m experiments results --benchmarks)",
    )
    a = ap.parse_args()
    start = provenance(devices=False)  # before anything is measured (the load of other work)
    rows = []
    for lr, tf in [(lr, tf) for lr in a.lr for tf in a.teacher_forcing]:
        cfg = RecurrentConfig(
            cell=a.cell, learning_rate=lr, max_epochs=a.max_epochs, teacher_forcing=tf
        )
        t = time.perf_counter()
        if a.task == "real":
            row = real(a.dataset, a.no_states, cfg, a.horizon)
        else:
            train, held = push_like(300, 0), push_like(100, 1)
            model, rep = fit_recurrent(train, cfg)
            row = _report(
                f"synthetic push-like, lr {lr:g}, teacher forcing {tf:g}",
                model,
                rep,
                train,
                held,
                a.horizon,
            )
        rows.append({**row, "wall_s": time.perf_counter() - t})
        print(f"   wall {rows[-1]['wall_s']:.1f} s")
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"stamp": benchmark_stamp(start), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
