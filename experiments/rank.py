"""Rank every action of the grid by the uncertainty of a trained run's machine.

``python -m experiments.uncertainty RUN_DIR [--out PNG]`` loads the run's ``machine.json``
(``cx.Machine.from_json``), its resolved config and its dataset, then for every action
of the full 18 × 3 × 61 grid builds

* the input sequence: ``mp.encode_inputs`` with the run's ``[encoding]`` and ``[push]``, for
  the push's length (its speed's recorded step count, as in the dataset);
* the start vector: the polyflap's resting pose -- the first recorded frame of the
  dataset, which is the same for every push (the scene always starts at rest) -- cut to
  the run's ``[events]`` state components and scales,

and computes ``cx.action_uncertainty_batch`` (summed entropy of the predicted outputs,
unobserved transitions counted as ``log|Y|`` per step; ``cryssmex_jax._predict``).

Writes beside the run (or where ``--out`` says):

* ``uncertainty_ranking.csv`` / ``.json`` -- every action, most uncertain first (ties by
  action order), with its start position, speed, angle, uncertainty in nats, number of
  steps, the expected steps on observed transitions, and whether the run trained on it
  (its training split, ``experiments.evaluate.split_actions``);
* ``uncertainty.png`` -- the uncertainty over the grid: one panel per speed, start
  position (rows) × push angle (columns); trained actions are marked with dots.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["grid_uncertainty", "main", "plot_grid", "rank_run"]

POSITION_NAMES = tuple(
    f"{side} {height} {lat}"
    for side in ("front", "back")
    for height in ("low", "centre", "top")
    for lat in ("left", "middle", "right")
)  # pos = lateral + 3 * height + 9 * side (contracts.md)
SPEED_NAMES = ("low", "medium", "high")


def _grid_actions():
    import mjx_polyflap as mp

    return mp.select_actions(mp.ActionConfig(mode="grid"))


def _lengths(dataset: Any, speeds: np.ndarray, push_cfg: Any) -> np.ndarray:
    """Recorded steps per action: the dataset's length of its speed (fallback: config)."""
    from mjx_polyflap._records import frames_per_speed

    per_speed = list(frames_per_speed(push_cfg))
    if dataset is not None:
        ds_speed = np.asarray(dataset.actions.speed)
        ds_len = np.asarray(dataset.length)
        for s in range(len(per_speed)):
            if np.any(ds_speed == s):
                per_speed[s] = int(ds_len[ds_speed == s][0])
    return np.asarray(per_speed, dtype=np.int64)[np.asarray(speeds)]


def grid_uncertainty(
    machine: Any, config: Any, start_vector: np.ndarray, dataset: Any = None
) -> dict[str, np.ndarray]:
    """Uncertainty of every grid action: dict of arrays over the 3,294 actions (grid order).

    Keys: position, speed, angle, length (int[N]); uncertainty (float64[N], nats);
    observed_steps (float64[N] = Σ_t mass[t], the expected number of steps on observed
    transitions).
    """
    import cryssmex_jax as cx
    import mjx_polyflap as mp

    actions = _grid_actions()
    length = _lengths(dataset, actions.speed, config.push)
    inputs, _ = mp.encode_inputs(actions, length, config.encoding, config.push)  # [N, T_max]
    table = cx.transition_table(machine)
    pred = cx.predict_batch(
        machine,
        np.asarray(start_vector, dtype=np.float64),
        inputs,
        table=table,
        centroids=np.zeros((table.n_states, 0)),
    )
    u = cx.action_uncertainty_batch(machine, start_vector, inputs, table=table)
    observed = np.where(inputs >= 0, pred.mass, 0.0).sum(axis=1)
    return {
        "position": np.asarray(actions.start_position, dtype=np.int64),
        "speed": np.asarray(actions.speed, dtype=np.int64),
        "angle": np.asarray(actions.angle, dtype=np.int64),
        "length": length,
        "uncertainty": u,
        "observed_steps": observed,
    }


def plot_grid(
    result: dict[str, np.ndarray],
    trained: np.ndarray,
    path: str | Path,
    *,
    title: str = "",
    dpi: int = 110,
) -> None:
    """One panel per speed: start position (rows) × angle (columns), colour = uncertainty (nats)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from experiments._io import write_with

    angles = np.arange(60, 121)
    vmax = float(np.max(result["uncertainty"])) if result["uncertainty"].size else 1.0
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.5), sharey=True)
    im = None
    for s, ax in enumerate(axes):
        img = np.full((18, len(angles)), np.nan)
        sel = result["speed"] == s
        img[result["position"][sel], result["angle"][sel] - 60] = result["uncertainty"][sel]
        im = ax.imshow(
            img,
            aspect="auto",
            origin="upper",
            cmap="viridis",
            vmin=0.0,
            vmax=max(vmax, 1e-9),
            extent=(59.5, 120.5, 17.5, -0.5),
        )
        tsel = sel & trained
        ax.scatter(
            result["angle"][tsel],
            result["position"][tsel],
            s=6,
            c="red",
            marker="o",
            label="trained on",
        )
        ax.set_title(f"speed {s} ({SPEED_NAMES[s]})")
        ax.set_xlabel("push angle Θ (deg)")
        if s == 0:
            ax.set_yticks(range(18))
            ax.set_yticklabels([f"{i}: {n}" for i, n in enumerate(POSITION_NAMES)], fontsize=7)
            ax.set_ylabel("start position")
        if np.any(tsel):
            ax.legend(loc="lower right", fontsize=7)
    fig.colorbar(im, ax=list(axes), label="action uncertainty (nats)")
    fig.suptitle(title or "Action uncertainty over the grid")
    write_with(Path(path), lambda p: fig.savefig(p, dpi=dpi, format="png"))
    plt.close(fig)


def _find(run: Path, names: Sequence[str]) -> Path | None:
    for n in names:
        if (run / n).exists():
            return run / n
    return None


def _load_run(run: Path) -> tuple[Any, Any, Any]:
    """(config, machine, dataset) of a run directory; ValueError naming what is missing."""
    import cryssmex_jax as cx
    import mjx_polyflap as mp
    from experiments.config import config_from_dict, load_config

    if not run.is_dir():
        raise ValueError(f"RUN_DIR {run}: not a directory")
    mpath = run / "machine.json"
    if not mpath.is_file():
        raise ValueError(
            f"RUN_DIR {run}: no machine.json (run the experiment to its extract stage first)"
        )
    machine = cx.Machine.from_json(mpath.read_text(encoding="utf-8"))
    cpath = _find(
        run, ("config.toml", "config.json", "resolved_config.toml", "resolved_config.json")
    )
    if cpath is None:
        raise ValueError(f"RUN_DIR {run}: no resolved config (config.toml / config.json)")
    if cpath.suffix == ".json":
        config = config_from_dict(json.loads(cpath.read_text(encoding="utf-8")), str(cpath))
    else:
        config = load_config(cpath)
    dpath = _find(run, ("dataset", "dataset.npz", "dataset.h5", "data"))
    dataset = mp.load_dataset(dpath) if dpath is not None else None
    if dataset is None:
        raise ValueError(f"RUN_DIR {run}: no dataset (needed for the resting start pose)")
    return config, machine, dataset


def _symbol_note(config: Any) -> str:
    """Which action parts the input symbol lacks: the machine cannot tell those apart."""
    enc = config.encoding
    # (speed off still changes the sequence length, so only position and angle are listed)
    missing = [] if enc.position else ["start position"]
    if enc.angle == "none":
        missing.append("angle")
    if not missing:
        return ""
    return f"\n{', '.join(missing)} not in the input symbol: uncertainty is constant along them"


def rank_run(run_dir: str | Path, out_png: str | Path | None = None) -> dict[str, Any]:
    """Rank the grid by uncertainty for a run directory; returns {"csv", "json", "png", "top"}."""
    from experiments._io import write_json, write_text
    from experiments.evaluate import sequences_from_dataset, split_actions

    run = Path(run_dir)
    config, machine, dataset = _load_run(run)
    start = sequences_from_dataset(dataset, config.events, [0]).states[0][0]  # [D] resting pose
    t0 = time.perf_counter()
    res = grid_uncertainty(machine, config, start, dataset)
    seconds = time.perf_counter() - t0
    ev_path = run / "events.json"  # the run's stored split; else recompute it the same way
    events = json.loads(ev_path.read_text(encoding="utf-8")) if ev_path.is_file() else {}
    if "train" in events:
        train_idx = events["train"]
    else:
        train_idx, _ = split_actions(len(dataset.actions), config.evaluation)
    trained_set = {tuple(int(v) for v in dataset.actions[int(i)]) for i in train_idx}
    trained = np.array(
        [
            (p, s, a) in trained_set
            for p, s, a in zip(res["position"], res["speed"], res["angle"], strict=True)
        ]
    )
    order = np.lexsort((np.arange(len(res["uncertainty"])), -np.round(res["uncertainty"], 9)))
    rows = [
        {
            "rank": k + 1,
            "position": int(res["position"][i]),
            "position_name": POSITION_NAMES[int(res["position"][i])],
            "speed": int(res["speed"][i]),
            "angle": int(res["angle"][i]),
            "uncertainty": float(res["uncertainty"][i]),
            "steps": int(res["length"][i]),
            "observed_steps": float(res["observed_steps"][i]),
            "trained_on": bool(trained[i]),
        }
        for k, i in enumerate(order)
    ]
    png = Path(out_png) if out_png is not None else run / "uncertainty.png"
    png.parent.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = (
        png.with_name("uncertainty_ranking.csv"),
        png.with_name("uncertainty_ranking.json"),
    )
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    write_text(csv_path, buf.getvalue())
    write_json(
        json_path,
        {
            "run_dir": str(run),
            "n_actions": len(rows),
            "n_states": int(machine.n_states),
            "start_vector": [float(v) for v in start],
            "rule": "U = sum_t [mass_t * H(p_t) + (1 - mass_t) * log|Y|] nats (cryssmex_jax._predict)",
            "seconds": seconds,
            "ranking": rows,
        },
    )
    plot_grid(
        res,
        trained,
        png,
        title=f"Action uncertainty, machine of {run.name} "
        f"({int(machine.n_states)} states; dots: its training pushes)" + _symbol_note(config),
    )
    return {"csv": csv_path, "json": json_path, "png": png, "top": rows[:10], "seconds": seconds}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.uncertainty",
        description="Rank every grid action by the action uncertainty of a run's machine.",
    )
    ap.add_argument(
        "run_dir", help="a finished run directory (holds machine.json, config, dataset)"
    )
    ap.add_argument("--out", help="PNG path of the grid picture (CSV/JSON go beside it)")
    args = ap.parse_args(argv)
    try:
        r = rank_run(args.run_dir, args.out)
    except ValueError as e:
        ap.exit(2, f"error: {e}\n")
    print(f"ranked 3294 actions in {r['seconds']:.2f} s; most uncertain:")
    for row in r["top"][:5]:
        print(
            f"  #{row['rank']}: position {row['position']} ({row['position_name']}), speed "
            f"{row['speed']}, angle {row['angle']}: {row['uncertainty']:.3f} nats"
        )
    print(f"wrote {r['csv']}, {r['json']}, {r['png']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
