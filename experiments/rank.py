"""Rank every action of the grid by the uncertainty of a trained run's machine.

``python -m experiments rank RUN_DIR [--png PNG]`` loads the run (``experiments.stages.load_run``: its
``machine.json``, resolved config, dataset and split), then for every action
of the full 18 × 3 × 61 grid builds

* the input sequence: ``mp.encode_inputs`` with the run's ``[encoding]`` and ``[push]``, for
  the push's length (its speed's recorded step count, as in the dataset);
* the start vector: the action's own first frame (:func:`start_states`) -- the polyflap's
  resting pose (every push starts at rest), the finger at the start of the action's push line
  (``mp.push_lines``) and the action's motor features normalised with the dataset's mean / sd --
  cut to the run's ``[events]`` state components in raw units by ``events.push_states``, the
  code that built the training events (the machine's stored normaliser maps it as it mapped
  them). For an action of the dataset it is its recorded first frame;

and computes the action uncertainty the active loop ranks candidates by
(``experiments.active.acquire.action_uncertainty``: the expected entropy of one predicted output
step plus that of the predicted outcome class, through the outcome table of the run's own pushes,
read as the run's ``[evaluation] outcome`` says; unobserved transitions and unknown final states
count as maximal).

Writes beside the run (or where ``--out`` says):

* ``uncertainty_ranking.csv`` / ``.json`` -- every action, most uncertain first (ties by
  action order), with its start position, speed, angle, uncertainty in nats, number of
  steps, the expected steps on observed transitions, whether the run trained on it
  (its stored training split, ``events.json``) and, for an action the run's own simulation
  could not push (``Dataset.excluded``: out of reach, non-finite, jammed against the arm's
  base), why: those come last, after every action that can be tried;
* ``uncertainty.png`` -- the uncertainty over the grid: one panel per speed, start
  position (rows) × push angle (columns); trained actions are marked with dots, actions
  the run could not push with white crosses.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import time
from collections import Counter
from pathlib import Path

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments import _io
from experiments.active.acquire import action_uncertainty
from experiments.config import EventsConfig, ExperimentConfig
from experiments.evaluate.outcome import machine_outcome_readout
from experiments.events import push_states, sequences_from_dataset
from experiments.report.figures import pyplot
from experiments.rundir import RunDir
from experiments.stages import load_run
from mjx_polyflap._labels import finger_rpy, motor_features

__all__ = [
    "GridUncertainty",
    "RankResult",
    "grid_uncertainty",
    "plot_grid",
    "rank_run",
    "start_record",
    "start_states",
]

POSITION_NAMES = tuple(
    f"{side} {height} {lat}"
    for side in ("front", "back")
    for height in ("low", "centre", "top")
    for lat in ("left", "middle", "right")
)  # pos = lateral + 3 * height + 9 * back (docs/scenario.md, "18 start positions")


@dataclasses.dataclass(frozen=True)
class GridUncertainty:
    """Uncertainty of every grid action (3,294, grid order).

    position, speed, angle, length: int64[N]; uncertainty: float64[N] nats;
    observed_steps: float64[N] = Σ_t mass[t], the expected number of steps on observed transitions.
    """

    position: np.ndarray
    speed: np.ndarray
    angle: np.ndarray
    length: np.ndarray
    uncertainty: np.ndarray
    observed_steps: np.ndarray


def _lengths(dataset: mp.Dataset, speeds: np.ndarray, push_cfg: mp.PushConfig) -> np.ndarray:
    """Recorded steps per action: the dataset's length of its speed (fallback: config)."""
    per_speed = list(mp.frames_per_speed(push_cfg))
    ds_speed = np.asarray(dataset.actions.speed)
    ds_len = np.asarray(dataset.length)
    for s in range(len(per_speed)):
        if np.any(ds_speed == s):
            per_speed[s] = int(ds_len[ds_speed == s][0])
    return np.asarray(per_speed, dtype=np.int64)[np.asarray(speeds)]


# components whose frame-0 value needs the arm's IK at the finger's start point
_ARM = ("finger.roll", "finger.pitch", "finger.yaw")


def start_record(dataset: mp.Dataset, actions: mp.Actions, arm: bool = True) -> mp.Dataset:
    """A one-frame ``mp.Dataset`` (length 0) of ``actions`` as each would start in ``dataset``'s
    scene: the resting polyflap of its first frame (the same for every push), the finger at the
    start of the action's push line, the arm's IK joints there (``arm=False``: NaN, for a state
    without joints or finger orientation; the IK compiles), the action's motor features with
    ``dataset``'s normalisation, and "no movement" as the previous output."""
    cfg = dataset.config
    n = len(actions)
    lines = mp.push_lines(cfg.scene, cfg.push, actions)
    stats = dataset.metadata["motor_features_raw"]
    if arm:
        uniq, inverse = np.unique(lines["start"], axis=0, return_inverse=True)
        joints, err = mp.solve_ik(uniq)  # the start point depends on the start position only
        joints, err = joints[inverse.reshape(-1)], err[inverse.reshape(-1)]
    else:
        joints, err = np.full((n, 5), np.nan), np.full(n, np.nan)

    def rest(a: np.ndarray) -> np.ndarray:  # [N, 1, ...]: the first frame of push 0 for all
        a = np.asarray(a)[:1, :1]
        return np.broadcast_to(a, (n, 1, *a.shape[2:])).copy()

    return dataclasses.replace(
        dataset,
        actions=actions,
        length=np.zeros(n, np.int64),
        poses=rest(dataset.poses),
        flap_velocity=rest(dataset.flap_velocity),
        finger=np.concatenate([lines["start"], finger_rpy(joints)], axis=1)[:, None, :],
        finger_velocity=rest(dataset.finger_velocity),
        tilt=rest(dataset.tilt),
        joints=joints[:, None, :],
        ik_error=err[:, None],
        motor_features=motor_features(
            actions, lines, cfg.push.distance, stats=(stats["mean"], stats["sd"])
        ),
        inputs=np.zeros((n, 0), np.int64),
        outputs=np.zeros((n, 0)),
        output_symbols=np.zeros((n, 0), np.int64),
        outcome=np.zeros(n, np.int64),
    )


def start_states(dataset: mp.Dataset, events: EventsConfig, actions: mp.Actions) -> np.ndarray:
    """float64 [N, D]: the ``[events]`` state each action starts from, raw units, built by
    ``events.push_states`` from :func:`start_record` (so the machine sees the start as it saw
    every training push's first frame)."""
    comps = events.components
    arm = any(c in _ARM or c.startswith("joint.") for c in comps)
    record = start_record(dataset, actions, arm=arm)
    if not len(actions):
        return np.zeros((0, len(comps)))
    return np.stack([s[0] for s in push_states(record, events, range(len(actions)))])


def _outcome_table(machine: cx.Machine, config: ExperimentConfig, dataset: mp.Dataset):
    """(p(o | q) float[Q, O] over the final states of the run's pushes, None), or under the
    run's ``[evaluation] outcome = "label_set"`` the table over (final state, label set) and its
    monitor (``evaluate.outcome.machine_outcome_readout``: the evaluation's readout)."""
    seqs = sequences_from_dataset(dataset, config.events, range(len(dataset)))
    finals = np.stack([s[-1] for s in seqs.states])
    return machine_outcome_readout(
        machine, finals, seqs.outputs, dataset.outcome, len(mp.OUTCOMES), config.evaluation.outcome
    )


def grid_uncertainty(
    machine: cx.Machine, config: ExperimentConfig, dataset: mp.Dataset
) -> GridUncertainty:
    """Uncertainty of every grid action from its own start state (:func:`start_states`; one
    batched forward pass)."""
    actions = mp.select_actions(mp.ActionConfig(mode="grid"))
    length = _lengths(dataset, actions.speed, config.push)
    inputs, _ = mp.encode_inputs(
        actions, length, config.encoding, config.push, config.scene
    )  # [N, T_max]
    sv = start_states(dataset, config.events, actions)
    pred = cx.predict(machine, sv, inputs, pose=False, unseen="no_mass")
    p_o, sets = _outcome_table(machine, config, dataset)
    u = action_uncertainty(machine, sv, inputs, p_o, sets, prediction=pred)
    return GridUncertainty(
        position=np.asarray(actions.start_position, dtype=np.int64),
        speed=np.asarray(actions.speed, dtype=np.int64),
        angle=np.asarray(actions.angle, dtype=np.int64),
        length=length,
        uncertainty=u,
        observed_steps=np.where(inputs >= 0, pred.mass, 0.0).sum(axis=1),
    )


def plot_grid(
    result: GridUncertainty,
    trained: np.ndarray,
    path: str | Path,
    *,
    title: str = "",
    dpi: int = 110,
    excluded: np.ndarray | None = None,
) -> None:
    """One panel per speed: start position (rows) × angle (columns), colour = uncertainty (nats);
    red dots on ``trained`` actions, white crosses on ``excluded`` ones (bool [N], grid order)."""
    excluded = np.zeros(len(result.speed), bool) if excluded is None else excluded
    plt = pyplot()
    angles = np.arange(60, 121)
    vmax = float(np.max(result.uncertainty)) if result.uncertainty.size else 1.0
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.5), sharey=True)
    im = None
    for s, ax in enumerate(axes):
        img = np.full((18, len(angles)), np.nan)
        sel = result.speed == s
        img[result.position[sel], result.angle[sel] - 60] = result.uncertainty[sel]
        im = ax.imshow(
            img,
            aspect="auto",
            origin="lower",  # position 0 at the bottom, as in the report's outcomes.png
            cmap="viridis",
            vmin=0.0,
            vmax=max(vmax, 1e-9),
            extent=(59.5, 120.5, -0.5, 17.5),
        )
        tsel = sel & trained
        ax.scatter(
            result.angle[tsel],
            result.position[tsel],
            s=6,
            c="red",
            marker="o",
            label="trained on",
        )
        xsel = sel & excluded
        ax.scatter(result.angle[xsel], result.position[xsel], s=16, c="white", marker="x", lw=1.2)
        ax.set_title(f"speed {s} ({mp.SPEED_NAMES[s]})")
        ax.set_xlabel("push angle Θ (deg)")
        if s == 0:
            ax.set_yticks(range(18))
            ax.set_yticklabels([f"{i}: {n}" for i, n in enumerate(POSITION_NAMES)], fontsize=7)
            ax.set_ylabel("start position")
    from matplotlib.lines import Line2D

    marks = []
    if np.any(trained):
        marks.append(Line2D([], [], color="red", marker="o", ls="", ms=3, label="trained on"))
    if np.any(excluded):
        cross = Line2D([], [], color="0.4", marker="x", ls="", ms=4, label="the run could not push")
        marks.append(cross)
    if marks:  # below the panels, where they cover no action
        fig.legend(handles=marks, loc="lower left", fontsize=8, frameon=False)
    fig.subplots_adjust(top=0.84 if "\n" in title else 0.9)  # the title above the panels'
    fig.colorbar(im, ax=list(axes), label="action uncertainty (nats)")
    fig.suptitle(title or "Action uncertainty over the grid")
    _io.write_with(Path(path), lambda p: fig.savefig(p, dpi=dpi, format="png"))
    plt.close(fig)


def _symbol_note(config: ExperimentConfig) -> str:
    """Which action parts neither the input symbol nor the start state holds: the machine cannot
    tell those apart."""
    enc, comps = config.encoding, config.events.components
    # (speed off still changes the sequence length, so only position and angle are listed)
    at_rest = ("finger.vx", "finger.vy", "finger.vz")  # 0 at every start
    by_position = [
        c for c in comps if c.startswith(("finger.", "joint.", "motor.start_")) and c not in at_rest
    ]
    missing = [] if enc.position or by_position else ["start position"]
    if enc.angle == "none" and "motor.angle" not in comps:
        missing.append("angle")
    if not missing:
        return ""
    return (
        f"\n{', '.join(missing)} in neither the input symbol nor the start state: "
        "uncertainty is constant along them"
    )


@dataclasses.dataclass(frozen=True)
class RankResult:
    """Where ``rank_run`` wrote, the ten most uncertain actions, and the ranking's seconds;
    ``tied``: per row of ``top``, how many other actions have its uncertainty (to 1e-9 nats, as
    the ranking rounds); ``n_distinct``: the number of distinct uncertainties over the grid;
    ``note``: which action parts the machine cannot tell apart (empty when it can tell all);
    ``excluded``: how many actions the run could not push, per reason (they are ranked last)."""

    csv: Path
    json: Path
    png: Path
    n_actions: int
    top: tuple[dict, ...]
    seconds: float
    tied: tuple[int, ...]
    n_distinct: int
    note: str = ""
    excluded: dict[str, int] = dataclasses.field(default_factory=dict)


def rank_run(run_dir: str | Path, png: str | Path | None = None) -> RankResult:
    """Rank the grid by uncertainty for a finished run.

    png: path of the grid picture (default RUN_DIR/uncertainty.png); the CSV / JSON go beside it.
    Writing into the run directory holds its lock; writing elsewhere only reads the run (its files
    are written atomically), so a ranking to another folder runs beside a process that holds it.
    """
    run = load_run(run_dir)
    config, machine, dataset = run.config, run.machine, run.dataset
    # raw units: machine.json holds the run's normaliser, so the ranking goes through the same
    # transform as the training events.
    t0 = time.perf_counter()
    res = grid_uncertainty(machine, config, dataset)
    seconds = time.perf_counter() - t0
    grid = [tuple(map(int, a)) for a in zip(res.position, res.speed, res.angle, strict=True)]
    trained_set = {tuple(int(v) for v in dataset.actions[int(i)]) for i in run.events.train}
    trained = np.array([a in trained_set for a in grid])
    # an action the run's own simulation could not push is no candidate to try: ranked last
    known = dict(dataset.excluded)
    why = [known.get(a, "") for a in grid]
    excluded = np.array([bool(w) for w in why])
    note = _symbol_note(config)
    rounded = np.round(res.uncertainty, 9)
    order = np.lexsort((np.arange(len(res.uncertainty)), -rounded, excluded))
    values, counts = np.unique(rounded, return_counts=True)
    tied = tuple(int(counts[np.searchsorted(values, rounded[i])]) - 1 for i in order[:10])
    rows = [
        {
            "rank": k + 1,
            "position": int(res.position[i]),
            "position_name": POSITION_NAMES[int(res.position[i])],
            "speed": int(res.speed[i]),
            "angle": int(res.angle[i]),
            "uncertainty": float(res.uncertainty[i]),
            "steps": int(res.length[i]),
            "observed_steps": float(res.observed_steps[i]),
            "trained_on": bool(trained[i]),
            "excluded": why[i],
        }
        for k, i in enumerate(order)
    ]
    rd = RunDir(run_dir)
    out_png = Path(png) if png is not None else rd / "uncertainty.png"
    csv_path = out_png.with_name("uncertainty_ranking.csv")
    json_path = out_png.with_name("uncertainty_ranking.json")
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    inside = out_png.resolve().is_relative_to(rd.path.resolve())
    with rd.locked() if inside else contextlib.nullcontext():
        out_png.parent.mkdir(parents=True, exist_ok=True)
        _io.write_text(csv_path, buf.getvalue())
        _io.write_json(
            json_path,
            {
                "run_dir": str(rd.path),
                "n_actions": len(rows),
                "n_states": int(machine.n_states),
                "state_components": list(config.events.components),
                "rule": "U = sum_t [mass_t * H(p_t) + (1 - mass_t) * log|Y|] nats "
                "(cryssmex_jax.action_uncertainty); actions the run could not push last",
                "n_excluded": int(excluded.sum()),
                "seconds": seconds,
                "ranking": rows,
            },
        )
        plot_grid(
            res,
            trained,
            out_png,
            title=f"Action uncertainty, machine of {rd.path.name} "
            f"({int(machine.n_states)} states; dots: its training pushes)" + note,
            excluded=excluded,
        )
    return RankResult(
        csv_path,
        json_path,
        out_png,
        len(rows),
        tuple(rows[:10]),
        seconds,
        tied,
        len(values),
        note.strip(),
        dict(sorted(Counter(w for w in why if w).items())),
    )
