"""What each state of an extracted machine stands for, computed from the events it holds.

:func:`describe_states` quantizes every frame of the machine's training pushes (``Λ(s_t)``,
cryssmex.md §3) and summarises, per state q, the frames that fall into it: the outputs with which
q is entered (the Moore reading of the seed paper's Fig. 2), the mean tilt θ and its rate, the
speed of the fold-line centre, the typical time of visit, and the outcome classes of the pushes
that pass through q. A short description ("resting", "sliding forward", "tilting over",
"falling over", "fallen over", ...) is derived from the dominant output on entry and the mean
tilt, with the thresholds of the run's ``[labels]`` (those that define the outputs and outcomes,
scenario.md), so it means what the labels mean; ``leads_to`` names the outcome most of its
pushes end in. A state's pose (for the gallery and the predicted tilt) is the mean of the recorded
poses of the frames quantized into it (:func:`mean_pose`): what the state holds, in the units of
the scene, whatever the state vector's components or normalisation.

Written as ``states.json`` beside ``machine.json`` (cryssmex_jax's machine format is not
changed by the report).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import mujoco
import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import ExperimentConfig
from experiments.events import push_states
from mjx_polyflap._labels import matrix_to_rpy

__all__ = ["StateInfo", "describe_states", "label_key", "mean_pose", "states_json"]

_POSE = ("flap.x", "flap.y", "flap.z", "flap.roll", "flap.pitch", "flap.yaw")
_FINGER = ("finger.x", "finger.y", "finger.z")


@dataclasses.dataclass(frozen=True)
class StateInfo:
    """One state's summary (units in the names: _s seconds, _rad radians, _mps metres/second).

    entry_outputs: {label value as text: events entering q with it}; outcomes: {outcome class:
    pushes passing through q}; leads_to: the outcome of at least 2/3 of them, else "mixed";
    pose [6] / finger [3] / joints [5]: what the state is drawn as, the mean of the recorded
    polyflap poses (:func:`mean_pose`), ball centres and joint angles of the frames quantized into
    q (a state without frames: its model vector's nearest training frame); tilt_rad: θ of that
    pose (the state's predicted tilt); mean_*: over the frames quantized into q.
    """

    q: int
    description: str
    frames: int
    pushes: int
    entry_outputs: dict[str, int]
    outcomes: dict[str, int]
    leads_to: str
    mean_tilt_rad: float
    mean_tilt_rate_rad_s: float
    mean_speed_mps: float
    mean_time_s: float
    first_time_s: float
    mean_time_fraction: float
    tilt_rad: float
    pose: tuple[float, ...]
    finger: tuple[float, ...]
    joints: tuple[float, ...]

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for k in ("pose", "finger", "joints"):
            d[k] = list(d[k])
        return d


def label_key(y: int) -> str:
    """The key of output ``y`` (an index into LABELS) in ``entry_outputs``: its value as text."""
    v = mp.LABELS[int(y)]
    return f"{v:+g}" if v else "0"


def _tilt_of_pose(pose: np.ndarray) -> float:
    """θ (rad) of a polyflap pose [6] (x, y, z, roll, pitch, yaw), through mp.tilt_from_qpos."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.asarray(mp.rpy_to_matrix(pose[3:6]), np.float64).reshape(9))
    return float(mp.tilt_from_qpos(np.concatenate([pose[:3], quat])[None, :])[0])


def mean_pose(poses: np.ndarray) -> np.ndarray:
    """The mean of recorded polyflap poses [K, 6] -> [6]: the mean position and the rotation
    nearest (Frobenius) to the mean rotation matrix, so angles near ±π average without wrapping."""
    p = np.asarray(poses, np.float64).reshape(-1, 6)
    u, _, vt = np.linalg.svd(np.asarray(mp.rpy_to_matrix(p[:, 3:])).mean(axis=0))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    return np.concatenate([p[:, :3].mean(axis=0), matrix_to_rpy(u @ d @ vt)])


def _describe(entry: np.ndarray, tilt: float, config: ExperimentConfig) -> str:
    """A few words for a state: its dominant output on entry (what the labels say it does) and
    its mean tilt θ (the pose it holds), with the run's ``[labels] tilted`` and
    ``flipped_fraction`` thresholds (the ones that define the outcomes)."""
    lab = config.labels
    fallen_at = lab.flipped_fraction * (math.pi - math.radians(config.scene.fold_angle_deg))
    d = mp.LABELS[int(np.argmax(entry))] if entry.sum() else 0.0
    if tilt >= fallen_at:
        return "fallen over" if d == 0.0 else "falling over"
    if d == 1.0:
        return "tilting over"
    if d == -1.0:
        return "tilting back"
    if d == 0.5:
        return "sliding forward"
    if d == -0.5:
        return "sliding back"
    if tilt >= lab.tilted:
        return "leaning over"
    if tilt <= -lab.tilted:
        return "tipped back"
    return "resting"


def _leads_to(outcomes: dict[str, int]) -> str:
    """The outcome class of at least 2/3 of the state's pushes, else "mixed"."""
    total = sum(outcomes.values())
    if not total:
        return "–"
    name, n = max(outcomes.items(), key=lambda kv: (kv[1], kv[0]))
    return name if 3 * n >= 2 * total else "mixed"


def describe_states(
    machine: cx.Machine,
    dataset: mp.Dataset,
    config: ExperimentConfig,
    pushes: Sequence[int],
) -> tuple[StateInfo, ...]:
    """One :class:`StateInfo` per state of ``machine`` (raw-unit methods: it holds its normaliser)
    from the frames of ``pushes`` (the pushes it was extracted from)."""
    n_q, n_y = int(machine.n_states), len(mp.LABELS)
    comps = list(config.events.components)
    period = float(config.push.sample_period)
    raw = push_states(dataset, config.events, pushes)  # [T_i + 1, D] each
    # one quantize call for all frames (a call per push costs a dispatch each: 36 s on the grid)
    q_flat = np.asarray(machine.quantize(np.concatenate(raw))) if raw else np.zeros(0, np.int64)
    qs = np.split(q_flat, np.cumsum([len(s) for s in raw])[:-1]) if raw else []
    entry = np.zeros((n_q, n_y))
    frames = np.zeros(n_q)
    sums = np.zeros((n_q, 5))  # tilt, tilt rate, speed, time, time fraction
    through: list[set[int]] = [set() for _ in range(n_q)]
    first: list[list[float]] = [[] for _ in range(n_q)]  # per push: time it first enters q (s)
    tilt_all = np.asarray(dataset.tilt, np.float64)
    pos_all = np.asarray(dataset.poses, np.float64)[..., :3]
    y_all = np.asarray(dataset.output_symbols, np.int64)
    for i, q in zip(pushes, qs, strict=True):
        i = int(i)
        t_len = len(q) - 1
        th = tilt_all[i, : t_len + 1]
        rate = np.concatenate([[0.0], np.diff(th) / period])  # entry rate: into frame k from k-1
        step = np.linalg.norm(np.diff(pos_all[i, : t_len + 1], axis=0), axis=1) / period
        speed = np.concatenate([[0.0], step])
        k = np.arange(t_len + 1)
        np.add.at(frames, q, 1.0)
        np.add.at(sums, q, np.stack([th, rate, speed, k * period, k / max(t_len, 1)], axis=1))
        y = y_all[i, :t_len]  # y_k enters frame k (k = 1..T)
        ok = y >= 0
        np.add.at(entry, (q[1:][ok], y[ok]), 1.0)
        states_in, first_k = np.unique(q, return_index=True)
        for s, k0 in zip(states_in, first_k, strict=True):
            through[int(s)].add(i)
            first[int(s)].append(float(k0) * period)
    outcome = np.asarray(dataset.outcome, np.int64)
    all_frames = np.concatenate(raw, axis=0) if raw else np.zeros((0, len(comps)))
    all_q = np.concatenate(qs) if qs else np.zeros(0, np.int64)
    frame_ref = (
        np.concatenate(
            [
                np.stack([np.full(len(q), int(i)), np.arange(len(q))], 1)
                for i, q in zip(pushes, qs, strict=True)
            ]
        )
        if qs
        else np.zeros((0, 2), np.int64)
    )
    poses_all = np.asarray(dataset.poses, np.float64)
    finger_all = np.asarray(dataset.finger, np.float64)[..., :3]
    joints_all = np.asarray(dataset.joints, np.float64)
    out = []
    for q in range(n_q):
        n = frames[q]
        mean = sums[q] / n if n else np.full(5, math.nan)
        mine = np.flatnonzero(all_q == q)
        if not len(mine):  # not visited: the training frame nearest to its first model vector
            mv = np.asarray(machine.model_vectors(q), np.float64).reshape(-1, len(comps))
            norm = machine.normalizer
            ref = norm.apply(mv[:1]) if len(mv) else norm.apply(all_frames[:1])
            mine = np.array([int(np.argmin(((norm.apply(all_frames) - ref) ** 2).sum(1)))])
        pi, fk = frame_ref[mine, 0], frame_ref[mine, 1]
        pose = mean_pose(poses_all[pi, fk])
        finger = finger_all[pi, fk].mean(axis=0)
        joints = joints_all[pi, fk].mean(axis=0)
        outcomes = {
            mp.OUTCOMES[c]: int(sum(outcome[i] == c for i in through[q]))
            for c in range(len(mp.OUTCOMES))
            if any(outcome[i] == c for i in through[q])
        }
        tilt_q = _tilt_of_pose(pose)
        desc = _describe(entry[q], float(mean[0]), config) if n else "not visited"
        out.append(
            StateInfo(
                q=q,
                description=desc,
                frames=int(n),
                pushes=len(through[q]),
                entry_outputs={
                    label_key(y): int(entry[q, y]) for y in range(n_y) if entry[q, y] > 0
                },
                outcomes=outcomes,
                leads_to=_leads_to(outcomes),
                mean_tilt_rad=float(mean[0]),
                mean_tilt_rate_rad_s=float(mean[1]),
                mean_speed_mps=float(mean[2]),
                mean_time_s=float(mean[3]),
                first_time_s=float(np.median(first[q])) if first[q] else math.nan,
                mean_time_fraction=float(mean[4]),
                tilt_rad=tilt_q,
                pose=tuple(float(a) for a in pose),
                finger=tuple(float(a) for a in finger),
                joints=tuple(float(a) for a in joints),
            )
        )
    return tuple(out)


def visit_order(infos: Sequence[StateInfo]) -> list[int]:
    """State ids, most visited (frames) first; ties by id."""
    return sorted(range(len(infos)), key=lambda q: (-infos[q].frames, q))


def short_text(info: StateInfo) -> str:
    """One line: description, θ and time of visit, and the pushes' outcomes."""
    if not info.frames:
        return info.description
    outs = ", ".join(f"{n} {k}" for k, n in sorted(info.outcomes.items(), key=lambda kv: -kv[1]))
    return (
        f"{info.description} (pushes → {info.leads_to}); θ {info.mean_tilt_rad:+z.2f} rad, "
        f"t ≈ {info.mean_time_s:.1f} s; {info.frames} frames of {info.pushes} pushes ({outs})"
    )


def states_json(infos: Sequence[StateInfo]) -> dict:
    """states.json's content: one record per state, in state order."""
    return {
        "format": "polyflap-states",
        "version": 1,
        "fields": {
            "description": "from the dominant output on entry, mean tilt θ and its rate, and the "
            "fold-line speed, with the run's [labels] thresholds (experiments.report.states)",
            "pose": "x, y, z (m), roll, pitch, yaw (rad): the mean of the recorded poses of the "
            "frames quantized into the state (mean position, mean rotation)",
            "tilt_rad": "θ of that pose, the state's predicted tilt",
        },
        "states": [i.to_dict() for i in infos],
    }
