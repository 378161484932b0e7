"""Which state carries over to start positions the data never saw: nearest-neighbour lookups.

With three start positions held out (front and back mixed; ``--folds`` disjoint such folds,
seeded), every held-out push is forecast from each of its frames k, h steps ahead (target
y_{k+h}, every k with k + h <= T_i, as the evaluation's forecast mode) by

* persistence: y_k (y_0 = "no movement": every push starts at rest);
* the nearest training push in the action parameters (the dataset's z-scored motor features:
  start x, y, z, speed, angle): its y_{k+h};
* the nearest training state at the same step k, for a given ``[events] state`` / ``scale``
  (z-scored on the training pushes' frames by ``experiments.events.fit_normalizer``, the
  indicators kept 0/1 as ``indicators = "unit"``): that training push's y_{k+h}.

The shipped state is the config's ``[events]``; the polyflap-frame states are those of
``frame_variants`` ("rel.*" components, ``mjx_polyflap._frame``). ``--drop`` adds the drop-one
rows of the best frame state. NumPy only, no extraction::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/probe_frame.py --dataset runs/x/dataset.npz \\
        --config configs/full_grid.toml --drop --out probe.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import mjx_polyflap as mp
from experiments.config import EventsConfig, load_config
from experiments.events import fit_normalizer

HORIZONS = (1, 5, 10)
OUTPUTS = tuple(n for n in mp.COMPONENTS if n.startswith("output."))
FINGER = ("rel.finger_x", "rel.finger_y", "rel.finger_z")
FINGER_V = ("rel.finger_vx", "rel.finger_vy", "rel.finger_vz")
POSE = ("rel.tilt", "rel.tilt_rate", "flap.roll", "flap.pitch")
DISPLACEMENT = ("rel.dx", "rel.dy", "rel.dz", "rel.dyaw")
FLAP_V = ("rel.flap_vx", "rel.flap_vy", "rel.flap_vz", "rel.yaw_rate")
ACTION = ("rel.push_angle", "motor.speed")
CONTACT = ("rel.contact",)
# the polyflap-frame state: finger relative to the flap, its pose and motion since the start,
# the push direction against its normal and its speed (frame-free), the previous label
FRAME_STATE = FINGER + FINGER_V + ACTION + CONTACT + POSE + DISPLACEMENT + FLAP_V + OUTPUTS


def _weights(state, **by_name) -> tuple[float, ...]:
    return tuple(
        float(by_name.get(n, by_name.get("outputs", 1.0) if n in OUTPUTS else 1.0)) for n in state
    )


def frame_variants() -> dict[str, tuple[tuple[str, ...], tuple[float, ...]]]:
    """name -> (state, scale) of the polyflap-frame states tried: the whole set under a few
    weightings, then smaller sets (what the drop-one rows of the whole set pointed at)."""
    act3 = {n: 3.0 for n in ACTION}
    no_flap_v = tuple(n for n in FRAME_STATE if n not in FLAP_V)
    compact = FINGER + ACTION + ("rel.tilt", "rel.tilt_rate") + DISPLACEMENT + OUTPUTS
    no_rate = tuple(n for n in compact if n != "rel.tilt_rate")
    y2 = {"outputs": 2.0}
    return {
        "frame, all x 1": (FRAME_STATE, _weights(FRAME_STATE)),
        "frame, y_t x 2": (FRAME_STATE, _weights(FRAME_STATE, **y2)),
        "frame, y_t x 2, action x 3": (FRAME_STATE, _weights(FRAME_STATE, **y2, **act3)),
        "frame, y_t x 2, finger x 2": (
            FRAME_STATE,
            _weights(FRAME_STATE, **y2, **{n: 2.0 for n in FINGER}),
        ),
        "frame no flap velocity, y_t x 2": (no_flap_v, _weights(no_flap_v, **y2)),
        "compact, y_t x 2": (compact, _weights(compact, **y2)),
        "compact, y_t x 2, finger x 2": (
            compact,
            _weights(compact, **y2, **{n: 2.0 for n in FINGER}),
        ),
        "compact, y_t x 3, finger x 2": (
            compact,
            _weights(compact, outputs=3.0, **{n: 2.0 for n in FINGER}),
        ),
        "compact - tilt rate, y_t x 2": (no_rate, _weights(no_rate, **y2)),
        "compact, y_t x 2, action x 2": (
            compact,
            _weights(compact, **y2, **{n: 2.0 for n in ACTION}),
        ),
        "compact, y_t x 2, displacement x 2": (
            compact,
            _weights(compact, **y2, **{n: 2.0 for n in DISPLACEMENT}),
        ),
        "compact + contact, y_t x 2": (compact + CONTACT, _weights(compact + CONTACT, **y2)),
        "compact + finger velocity, y_t x 2": (
            compact + FINGER_V,
            _weights(compact + FINGER_V, **y2),
        ),
    }


def start_position_folds(n_folds: int, seed: int) -> list[np.ndarray]:
    """``n_folds`` disjoint sets of 3 start positions, each with front (0..8) and back (9..17)
    ones (2 + 1 and 1 + 2 alternating), drawn with ``seed``."""
    rng = np.random.default_rng(seed)
    front, back = list(rng.permutation(9)), list(rng.permutation(9) + 9)
    folds = []
    for k in range(n_folds):
        n_front = 2 if k % 2 == 0 else 1
        held = [front.pop() for _ in range(n_front)] + [back.pop() for _ in range(3 - n_front)]
        folds.append(np.sort(np.asarray(held, np.int64)))
    return folds


def state_array(ds: mp.Dataset, cfg: EventsConfig, train: np.ndarray) -> np.ndarray:
    """float64 [N, F, D]: every push's frames of ``cfg``'s state, normalised with the normaliser
    fitted on the ``train`` pushes."""
    norm = fit_normalizer(ds, cfg, train)
    n, f = ds.poses.shape[:2]
    cols = [
        np.broadcast_to(np.asarray(ds.component(c)).reshape(n, -1), (n, f)) for c in cfg.components
    ]
    return (np.stack(cols, axis=-1) - norm.offset) / norm.scale


def nearest_same_step(x: np.ndarray, train: np.ndarray, test: np.ndarray) -> np.ndarray:
    """int64 [n_test, F]: for each held-out push and frame k, the training push whose frame k is
    nearest (Euclidean) to it."""
    out = np.empty((len(test), x.shape[1]), np.int64)
    for k in range(x.shape[1]):
        a, b = x[test, k], x[train, k]
        d = (a * a).sum(-1)[:, None] + (b * b).sum(-1)[None, :] - 2.0 * a @ b.T
        out[:, k] = train[np.argmin(d, axis=1)]
    return out


def score(pred_at, y: np.ndarray, length: np.ndarray, test: np.ndarray) -> dict[int, float]:
    """Accuracy per horizon h: ``pred_at(h)`` int [n_test, F - h] predicts y_{k+h} from frame k,
    scored over every k with k + h <= T_i."""
    out = {}
    for h in HORIZONS:
        f = y.shape[1] - h
        valid = np.arange(f)[None, :] + h <= length[test][:, None]
        out[h] = float((pred_at(h) == y[test, h:])[valid].mean())
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--config", default="configs/full_grid.toml")
    ap.add_argument("--folds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--drop", action="store_true", help="drop-one rows of the best frame state")
    ap.add_argument("--out", help="write the table as JSON")
    args = ap.parse_args(argv)

    ds = mp.load_dataset(args.dataset)
    shipped = load_config(args.config).events
    y, length, pos = ds.previous_output, np.asarray(ds.length), ds.actions.start_position
    folds = start_position_folds(args.folds, args.seed)
    splits = [(np.flatnonzero(~np.isin(pos, h)), np.flatnonzero(np.isin(pos, h))) for h in folds]

    def lookup(cfg: EventsConfig) -> list[dict[int, float]]:
        rows = []
        for train, test in splits:
            nn = nearest_same_step(state_array(ds, cfg, train), train, test)
            rows.append(
                score(
                    lambda h, nn=nn: y[nn[:, :-h], np.arange(y.shape[1] - h)[None] + h],
                    y,
                    length,
                    test,
                )
            )
        return rows

    table: dict[str, list[dict[int, float]]] = {}
    table["persistence"] = [score(lambda h, t=t: y[t, :-h], y, length, t) for _, t in splits]
    rows = []
    for train, test in splits:
        m = ds.motor_features
        d = ((m[test, None, :] - m[None, train, :]) ** 2).sum(-1)
        nn = train[np.argmin(d, axis=1)]
        rows.append(score(lambda h, nn=nn: y[nn, h:], y, length, test))
    table["nearest push (action parameters)"] = rows
    table["nearest state, shipped [events]"] = lookup(shipped)
    variants = frame_variants()
    for name, (state, scale) in variants.items():
        table[f"nearest state, {name}"] = lookup(EventsConfig(state=state, scale=scale))
    mean = {k: {h: float(np.mean([r[h] for r in v])) for h in HORIZONS} for k, v in table.items()}
    best = max(variants, key=lambda k: mean[f"nearest state, {k}"][10])
    if args.drop:
        state, scale = variants[best]
        groups = {
            "finger": FINGER,
            "finger velocity": FINGER_V,
            "push angle": ("rel.push_angle",),
            "speed": ("motor.speed",),
            "contact": CONTACT,
            "tilt": ("rel.tilt",),
            "tilt rate": ("rel.tilt_rate",),
            "roll, pitch": ("flap.roll", "flap.pitch"),
            "displacement": DISPLACEMENT,
            "flap velocity": FLAP_V,
            "y_t": OUTPUTS,
        }
        for g, names in groups.items():
            keep = [j for j, n in enumerate(state) if n not in names]
            if len(keep) == len(state):
                continue
            cfg = EventsConfig(
                state=tuple(state[j] for j in keep), scale=tuple(scale[j] for j in keep)
            )
            rows = lookup(cfg)
            mean[f"  {best} - {g}"] = {h: float(np.mean([r[h] for r in rows])) for h in HORIZONS}
    print(f"held-out start positions per fold: {[f.tolist() for f in folds]}")
    print(f"{'accuracy (mean over folds)':58s} " + " ".join(f"h={h:<4d}" for h in HORIZONS))
    for k, v in mean.items():
        print(f"{k:58s} " + " ".join(f"{v[h]:.3f} " for h in HORIZONS))
    out = {
        "folds": [f.tolist() for f in folds],
        "mean": mean,
        "per_fold": table,
        "best": best,
        "variants": {k: {"state": list(s), "scale": list(w)} for k, (s, w) in variants.items()},
    }
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main()
