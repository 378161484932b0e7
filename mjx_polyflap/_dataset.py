"""The push dataset: a frozen record of numpy arrays, saved as one self-describing ``.npz``.

Arrays (N pushes, T = longest recorded step count among the simulated speeds, F = T + 1 frames;
frame k is time k x ``sample_period``; frames after a push's own ``length`` repeat its last frame,
"edge padding"). World frame = the arm's base frame (z up, the table at z = 0). Poses are
(x, y, z, roll, pitch, yaw) with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (ZYX), m and rad.

=================  ==================  ====================================================
name               dtype / shape       meaning (columns)
=================  ==================  ====================================================
start_position     int64 [N]           action start position 0..17
speed              int64 [N]           action speed 0..2 (0 = slowest)
angle              int64 [N]           action push angle Θ, deg, 60..120
length             int64 [N]           recorded steps T_i = frames_per_speed[speed]
poses              float64 [N, F, 6]   polyflap pose of its fold-line centre (x, y, z, roll,
                                       pitch, yaw)
flap_velocity      float64 [N, F, 6]   polyflap velocity from the simulation (free-joint qvel):
                                       vx, vy, vz (m/s, world) of the fold-line centre; wx, wy,
                                       wz (rad/s, world frame)
finger             float64 [N, F, 6]   finger pose: ball centre x, y, z (m) from the simulated
                                       ball; roll, pitch, yaw (rad) of the finger rod from the IK
                                       joints (``_labels.finger_rpy``)
finger_velocity    float64 [N, F, 3]   ball centre velocity vx, vy, vz (m/s, world)
tilt               float64 [N, F]      tilt θ about the fold line, rad (+ = falling over)
joints             float64 [N, F, 5]   Katana joint angles J1..J5 from IK, rad
ik_error           float64 [N, F]      IK position error of the ball centre, m
motor_features     float64 [N, 5]      start x, y, z (m), speed (m/s), Θ (rad); mean 0 sd 1
                                       over the dataset (mean/sd in the metadata)
inputs             int64 [N, T]        input symbol x_t (t = 1..T_i), -1 padding
outputs            float64 [N, T]      y_t in LABELS, NaN padding
output_symbols     int64 [N, T]        index of y_t in LABELS, -1 padding
outcome            int64 [N]           index into OUTCOMES
excluded_actions   int64 [K, 3]        actions not in the data (unreachable / non-finite / arm base)
excluded_reasons   str [K]             why
=================  ==================  ====================================================

plus ``__meta__`` (a uint8 array holding UTF-8 JSON): the config, ``n_input_symbols``, package
versions, format version, ``content_hash`` (SHA-256 over every array's name, dtype, shape and
bytes and the config JSON as written; package versions are not hashed), the backend that
simulated it, ``contact_rate_by_position`` (share of each start position's pushes that touched
the flap, null for a position without pushes; ``mjx_polyflap.contact_rates``) and, under
``"columns"``, each array's column names and units (``COLUMNS``), the names behind the
``outcome`` and ``output_symbols`` codes, the pose conventions and the mean/sd used for
``motor_features``; a loader maps a component name such as ``"flap.roll"`` to an array and column
with ``COMPONENTS``. The zip is written with fixed timestamps and order, so the same config and
seed give a byte-identical file.

Computed on first use, not stored (so they add nothing to the file or its hash):
``previous_output`` (the "output.*" indicators) and ``relative`` [N, F, 17], the "rel.*" state in
the polyflap's own frame (``_frame``; units in ``COLUMNS["relative"]``, frames in the metadata's
``"relative_frames"``):

=====================  =====  =========================================================
component              unit   frame / meaning
=====================  =====  =========================================================
rel.finger_x|y|z       m      ball centre relative to the fold-line centre, flap body frame
rel.finger_vx|vy|vz    m/s    its rate of change (ball velocity relative to the flap point
                              it is at), flap body frame
rel.push_angle         rad    push direction against the flap normal at frame 0, about the
                              vertical (0 = square on), constant in a push
rel.tilt, tilt_rate    rad,   tilt θ about the fold line (= "flap.tilt") and its rate
                       rad/s
rel.contact            m      ball surface to the nearest flap surface, < 0 = penetration
rel.dx|dy|dz           m      fold-line centre displacement since frame 0, start frame
rel.dyaw               rad    yaw change since frame 0 (about the vertical)
rel.flap_vx|vy|vz      m/s    fold-line centre velocity, start frame
rel.yaw_rate           rad/s  angular velocity about the vertical
=====================  =====  =========================================================

None of them changes when the whole scene is turned about the vertical or moved; the absolute
action ("motor.start_x|y|z") stays available beside them.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from mjx_polyflap._actions import Actions, push_lines
from mjx_polyflap._config import ScenarioConfig
from mjx_polyflap._frame import RELATIVE, relative_state
from mjx_polyflap._labels import (
    LABELS,
    MOTOR_FEATURES,
    MOTOR_UNITS,
    OUTCOMES,
    contact_rates,
    encode_inputs,
    finger_rpy,
    flap_velocity_from_qvel,
    frames_per_speed,
    label_symbols,
    motor_feature_stats,
    motor_features,
    outcome_classes,
    output_labels,
    poses_from_qpos,
    tilt_from_qpos,
)

LABEL_NAMES = ("tilts back", "tilts over", "no movement", "moves backwards", "moves forwards")
_POSE = ("x", "y", "z", "roll", "pitch", "yaw")
_POSE_UNITS = ("m", "m", "m", "rad", "rad", "rad")
# array -> (column names, units): what each trailing column of a per-frame array holds.
COLUMNS = {
    "poses": (_POSE, _POSE_UNITS),
    "flap_velocity": (("vx", "vy", "vz", "wx", "wy", "wz"), ("m/s",) * 3 + ("rad/s",) * 3),
    "finger": (_POSE, _POSE_UNITS),
    "finger_velocity": (("vx", "vy", "vz"), ("m/s",) * 3),
    "joints": (("J1", "J2", "J3", "J4", "J5"), ("rad",) * 5),
    "motor_features": (MOTOR_FEATURES, ("1",) * 5),
    # computed from the arrays above, not stored (``Dataset.relative``, ``_frame``)
    "relative": (tuple(RELATIVE), tuple(u for u, _ in RELATIVE.values())),
}
_COMPONENT_PREFIX = {
    "flap": "poses",
    "flap_velocity": "flap_velocity",
    "finger": "finger",
    "finger_velocity": "finger_velocity",
    "joint": "joints",
    "motor": "motor_features",
}
# "flap.roll" -> ("poses", 3), "flap.vx" -> ("flap_velocity", 0), "finger.z" -> ("finger", 2),
# "motor.angle" -> ("motor_features", 4), "flap.tilt" -> ("tilt", None): component name ->
# (array, column; None for a per-frame scalar array).
COMPONENTS: dict[str, tuple[str, int | None]] = {"flap.tilt": ("tilt", None)}
for _prefix, _array in _COMPONENT_PREFIX.items():
    for _j, _col in enumerate(COLUMNS[_array][0]):
        COMPONENTS[f"{_prefix}.{_col}"] = (_array, _j)
for _j, _col in enumerate(COLUMNS["flap_velocity"][0]):
    COMPONENTS[f"flap.{_col}"] = ("flap_velocity", _j)
for _j, _col in enumerate(COLUMNS["finger_velocity"][0]):
    COMPONENTS[f"finger.{_col}"] = ("finger_velocity", _j)
# The previous output y_t as one-hot indicators at frame t ("output.no_movement" = 1.0 where
# y_t = 0.0): the label of the step that ended at frame t, frame 0 = "no movement" (every push
# starts at rest), edge-padded after a push's length like the other per-frame arrays. With
# them a state s_t carries what persistence and the Markov baseline read (y_t) beside the pose.
OUTPUT_COMPONENTS = tuple("output." + n.replace(" ", "_") for n in LABEL_NAMES)
for _j, _name in enumerate(OUTPUT_COMPONENTS):
    COMPONENTS[_name] = ("previous_output", _j)
# The polyflap-frame components ("rel.finger_x", "rel.contact", ...; ``_frame`` documents each
# column's unit and frame): ``Dataset.relative``, computed on first use from the recorded arrays.
# "rel.tilt" is the tilt θ (already about the polyflap's own fold line).
RELATIVE_PREFIX = "rel."
for _j, _col in enumerate(RELATIVE):
    COMPONENTS[RELATIVE_PREFIX + _col] = ("relative", _j)
COMPONENTS[RELATIVE_PREFIX + "tilt"] = ("tilt", None)
# The time since the push started, s (frame k -> k * push.sample_period): the time step as a
# state feature, for an input symbol without it ([encoding] time_step = false).
COMPONENTS["push.time"] = ("time", None)

FORMAT = "mjx_polyflap.dataset/2"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)

# name -> (dtype kind, ndim)
_ARRAYS = {
    "start_position": ("i", 1),
    "speed": ("i", 1),
    "angle": ("i", 1),
    "length": ("i", 1),
    "poses": ("f", 3),
    "flap_velocity": ("f", 3),
    "finger": ("f", 3),
    "finger_velocity": ("f", 3),
    "tilt": ("f", 2),
    "joints": ("f", 3),
    "ik_error": ("f", 2),
    "motor_features": ("f", 2),
    "inputs": ("i", 2),
    "outputs": ("f", 2),
    "output_symbols": ("i", 2),
    "outcome": ("i", 1),
    "excluded_actions": ("i", 2),
    "excluded_reasons": ("U", 1),
}


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {}
    for p in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy"):
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            out[p] = "?"
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class Dataset:
    """Recorded pushes (see module docstring for every array's shape and meaning)."""

    actions: Actions
    length: np.ndarray
    poses: np.ndarray
    flap_velocity: np.ndarray
    finger: np.ndarray
    finger_velocity: np.ndarray
    tilt: np.ndarray
    joints: np.ndarray
    ik_error: np.ndarray
    motor_features: np.ndarray
    inputs: np.ndarray
    n_input_symbols: int
    outputs: np.ndarray
    output_symbols: np.ndarray
    outcome: np.ndarray
    excluded_actions: np.ndarray
    excluded_reasons: tuple[str, ...]
    config: ScenarioConfig
    metadata: dict

    def component(self, name: str) -> np.ndarray:
        """The per-frame values [N, F] of a named state component (``COMPONENTS``: e.g.
        ``"flap.roll"``, ``"flap.vx"``, ``"finger.z"``, ``"joint.J2"``, ``"flap.tilt"``, the
        previous-output indicator ``"output.tilts_over"``: 1.0 where y_t is that label, see
        :attr:`previous_output`; ``"push.time"``: frame k's time k x sample_period, s; the
        polyflap-frame ``"rel.*"`` components of :attr:`relative`, e.g. ``"rel.finger_x"``) or
        the per-push motor feature [N] (``"motor.speed"``)."""
        if name not in COMPONENTS:
            raise ValueError(f"unknown dataset component {name!r}; known: {sorted(COMPONENTS)}")
        array, col = COMPONENTS[name]
        if array == "previous_output":
            return (self.previous_output == col).astype(np.float64)
        if array == "time":
            n, f = self.poses.shape[:2]
            k = np.arange(f, dtype=np.float64) * self.config.push.sample_period
            return np.broadcast_to(k, (n, f)).copy()
        a = getattr(self, array)
        return a if col is None else a[..., col]

    @functools.cached_property
    def previous_output(self) -> np.ndarray:
        """int64 [N, F]: at frame t the index into LABELS of y_t, the output of the step that
        ended at frame t; frame 0 holds "no movement" (0.0: the push starts at rest) and the
        frames after a push's length repeat its last output (edge padding)."""
        n, f = self.poses.shape[:2]
        out = np.full((n, f), LABELS.index(0.0), dtype=np.int64)
        out[:, 1:] = self.output_symbols[:, : f - 1]
        if n and f > 1:
            last = np.take_along_axis(out, self.length[:, None], axis=1)  # frame length_i
            pad = np.arange(f)[None, :] > self.length[:, None]
            out = np.where(pad, last, out)
        out.setflags(write=False)  # cached: read by every previous-output component
        return out

    @functools.cached_property
    def relative(self) -> np.ndarray:
        """float64 [N, F, len(RELATIVE)]: the state in the polyflap's own frame (finger relative
        to the flap, push direction against its normal, tilt rate, contact distance, displacement
        since the start pose; ``_frame`` documents each column's unit and frame), from the
        recorded poses, velocities and the push lines of ``config``; read-only."""
        direction = push_lines(self.config.scene, self.config.push, self.actions)["direction"]
        out = relative_state(
            self.poses,
            self.flap_velocity,
            self.finger,
            self.finger_velocity,
            direction,
            self.config.scene,
        )
        out.setflags(write=False)
        return out

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def excluded(self) -> list[tuple[tuple[int, int, int], str]]:
        """Actions not in the data, with the reason ("unreachable" / "non-finite" / "arm base")."""
        return [
            (tuple(int(v) for v in a), r)
            for a, r in zip(self.excluded_actions, self.excluded_reasons, strict=True)
        ]

    @property
    def failed(self) -> list[tuple[int, int, int]]:
        """Actions whose simulation went non-finite."""
        return [a for a, r in self.excluded if r == "non-finite"]

    def arrays(self) -> dict[str, np.ndarray]:
        """Every stored array by file name (fixed order)."""
        a = {
            "start_position": self.actions.start_position,
            "speed": self.actions.speed,
            "angle": self.actions.angle,
        }
        for k in _ARRAYS:
            if k not in a:
                a[k] = getattr(self, k)
        a["excluded_reasons"] = np.asarray(self.excluded_reasons, dtype="<U16").reshape(-1)
        return a

    @property
    def content_hash(self) -> str:
        return _hash(self.arrays(), self.config.to_json(), self.n_input_symbols)

    def save(self, path) -> Path:
        """Write the ``.npz`` (byte-identical for identical content)."""
        path = Path(path)
        meta = dict(self.metadata)
        meta.update(
            format=FORMAT,
            config=self.config.to_dict(),
            n_input_symbols=int(self.n_input_symbols),
            content_hash=self.content_hash,
        )
        entries = dict(self.arrays())
        entries["__meta__"] = np.frombuffer(
            json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8
        )
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name, arr in entries.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
                info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue())
        return path


def _hash(arrays: dict[str, np.ndarray], config_json: str, n_symbols: int) -> str:
    """The content hash of the arrays, the config's JSON (sorted keys) and the symbol count."""
    h = hashlib.sha256()
    for name in _ARRAYS:
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    h.update(config_json.encode())
    h.update(str(int(n_symbols)).encode())
    return h.hexdigest()


def _edge_pad(x: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Repeat frame ``length[i]`` of push i after it (x [N, F, ...])."""
    f = np.arange(x.shape[1])[None, :]
    src = np.minimum(f, length[:, None])  # [N, F]
    return np.take_along_axis(x, src.reshape(src.shape + (1,) * (x.ndim - 2)), axis=1)


def build_dataset(
    *,
    config: ScenarioConfig,
    actions: Actions,
    lines: dict[str, np.ndarray],
    qpos: np.ndarray,
    qvel: np.ndarray,
    joints: np.ndarray,
    ik_error: np.ndarray,
    excluded: list,
    backend: str,
) -> Dataset:
    """Records of simulated pushes (``qpos`` [N, F, 10], ``qvel`` [N, F, 9]: polyflap free joint
    then ball slides, see ``_scene``)."""
    fps = np.asarray(frames_per_speed(config.push), dtype=np.int64)
    length = fps[actions.speed] if len(actions) else np.zeros(0, np.int64)
    n, f = qpos.shape[:2]
    qpos, qvel = _edge_pad(qpos, length), _edge_pad(qvel, length)
    tilt = tilt_from_qpos(qpos)  # [N, F]
    position = qpos[..., :3]
    outputs = output_labels(
        tilt, position, lines["direction"], length, config.labels, config.push.sample_period
    )
    inputs, n_symbols = encode_inputs(actions, length, config.encoding, config.push, config.scene)
    inputs = inputs[:, : f - 1] if inputs.shape[1] >= f - 1 else inputs
    joints = _edge_pad(np.asarray(joints, np.float64), length)
    finger = np.concatenate([qpos[..., 7:10], finger_rpy(joints)], axis=-1)
    _, mean, sd = motor_feature_stats(actions, lines, config.push.distance)
    exc_a = np.array([a for a, _ in excluded], dtype=np.int64).reshape(-1, 3)
    data = Dataset(
        actions=actions,
        length=length.astype(np.int64),
        poses=poses_from_qpos(qpos),
        flap_velocity=flap_velocity_from_qvel(qpos, qvel),
        finger=finger,
        finger_velocity=np.ascontiguousarray(qvel[..., 6:9]),
        tilt=tilt,
        joints=joints,
        ik_error=_edge_pad(np.asarray(ik_error, np.float64), length),
        motor_features=(
            motor_features(actions, lines, config.push.distance) if n else np.zeros((0, 5))
        ),
        inputs=inputs.astype(np.int64),
        n_input_symbols=n_symbols,
        outputs=outputs,
        output_symbols=label_symbols(outputs),
        outcome=outcome_classes(tilt, position, length, config.labels, config.scene.fold_angle_deg),
        excluded_actions=exc_a,
        excluded_reasons=tuple(r for _, r in excluded),
        config=config,
        metadata={
            "versions": _versions(),
            "backend": backend,
            **describe(mean, sd),
        },
    )
    rates = contact_rates(data)
    data.metadata["contact_rate_by_position"] = [None if r != r else float(r) for r in rates]
    _validate(data.arrays(), data.n_input_symbols, config, where="build_dataset")
    return data


def describe(mean: np.ndarray, sd: np.ndarray) -> dict:
    """The self-description stored in the metadata (see module docstring)."""
    return {
        "columns": {k: {"names": list(c), "units": list(u)} for k, (c, u) in COLUMNS.items()},
        "labels": {"values": list(LABELS), "names": list(LABEL_NAMES)},
        "outcomes": list(OUTCOMES),
        "motor_features_raw": {
            "names": list(MOTOR_FEATURES),
            "units": list(MOTOR_UNITS),
            "mean": [float(v) for v in mean],
            "sd": [float(v) for v in sd],
        },
        "conventions": {
            "frame": "world = arm base frame, z up, table at z = 0",
            "pose": "x, y, z, roll, pitch, yaw; R = Rz(yaw) Ry(pitch) Rx(roll)",
            "tilt": "rotation about the fold line, rad, (-pi, pi]; + = falling over onto the "
            "standing flap; fallen rests at pi - fold",
            "finger_orientation": "z along the rod from ball to flange; from IK joints",
            "time": "frame k at k * push.sample_period s; labels y_t for t = 1..length",
            "padding": "frames after length repeat the last frame; inputs/output_symbols -1, "
            "outputs NaN",
            "relative": "computed, not stored: the rel.* components in the polyflap's frame",
        },
        "relative_frames": {k: f for k, (_, f) in RELATIVE.items()},
    }


def _validate(
    a: dict[str, np.ndarray], n_symbols: int, config: ScenarioConfig, *, where: str
) -> None:
    def fail(msg):
        raise ValueError(f"{where}: {msg}")

    for name, (kind, ndim) in _ARRAYS.items():
        if name not in a:
            fail(f"missing array {name!r}")
        x = a[name]
        if x.dtype.kind != kind or x.ndim != ndim:
            fail(
                f"array {name!r} has dtype {x.dtype} ndim {x.ndim}; expected kind {kind!r} ndim {ndim}"
            )
    n = a["length"].shape[0]
    f = a["poses"].shape[1] if a["poses"].ndim == 3 else 0
    t = max(f - 1, 0)
    expect = {
        "start_position": (n,),
        "speed": (n,),
        "angle": (n,),
        "poses": (n, f, 6),
        "flap_velocity": (n, f, 6),
        "finger": (n, f, 6),
        "finger_velocity": (n, f, 3),
        "tilt": (n, f),
        "joints": (n, f, 5),
        "ik_error": (n, f),
        "motor_features": (n, 5),
        "inputs": (n, t),
        "outputs": (n, t),
        "output_symbols": (n, t),
        "outcome": (n,),
    }
    for name, shape in expect.items():
        if a[name].shape != shape:
            fail(f"array {name!r} has shape {a[name].shape}; expected {shape}")
    if (
        a["excluded_actions"].shape[1:] != (3,)
        or a["excluded_reasons"].shape[0] != a["excluded_actions"].shape[0]
    ):
        fail("excluded_actions must be [K, 3] with K excluded_reasons")
    Actions(a["start_position"], a["speed"], a["angle"])  # range check
    length = a["length"]
    fps = np.asarray(frames_per_speed(config.push), dtype=np.int64)
    if n and not np.array_equal(length, fps[a["speed"]]):
        i = int(np.flatnonzero(length != fps[a["speed"]])[0])
        fail(
            f"length[{i}]={int(length[i])} does not match speed {int(a['speed'][i])}'s "
            f"{int(fps[a['speed'][i]])} recorded steps ((duration + settle) / sample_period)"
        )
    if n and length.max() > t:
        fail(f"length values must be <= {t} (frames - 1)")
    for name in (
        "poses",
        "flap_velocity",
        "finger",
        "finger_velocity",
        "tilt",
        "joints",
        "ik_error",
        "motor_features",
    ):
        if not np.isfinite(a[name]).all():
            fail(f"array {name!r} holds non-finite values")
    valid = np.arange(t)[None, :] < length[:, None]
    y, ys, x = a["outputs"], a["output_symbols"], a["inputs"]
    if np.isnan(y[valid]).any() or not np.isnan(y[~valid]).all():
        fail("outputs must be finite for t < length and NaN after")
    if not np.isin(y[valid], np.asarray(LABELS)).all():
        fail(f"outputs hold values outside LABELS={LABELS}")
    if (ys[~valid] != -1).any() or (ys[valid] < 0).any() or (ys[valid] >= len(LABELS)).any():
        fail("output_symbols must index LABELS for t < length and be -1 after")
    if valid.any() and not np.array_equal(np.asarray(LABELS)[ys[valid]], y[valid]):
        fail("output_symbols disagree with outputs")
    if (x[~valid] != -1).any() or (x[valid] < 0).any() or (x[valid] >= n_symbols).any():
        fail(f"inputs must be in [0, {n_symbols}) for t < length and -1 after")
    if ((a["outcome"] < 0) | (a["outcome"] >= len(OUTCOMES))).any():
        fail(f"outcome values must index OUTCOMES={OUTCOMES}")


def load_dataset(path) -> Dataset:
    """Load and validate a dataset written by :meth:`Dataset.save`.

    Raises ``ValueError`` on a truncated, foreign or inconsistent file (the message says what)."""
    path = Path(path)
    where = f"load_dataset({str(path)!r})"
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            if "__meta__.npy" not in names:
                raise ValueError(f"{where}: not an mjx_polyflap dataset (no __meta__ entry)")
            raw = {}
            for name in [*_ARRAYS, "__meta__"]:
                if name + ".npy" not in names:
                    raise ValueError(f"{where}: missing array {name!r}")
                with zf.open(name + ".npy") as fh:
                    raw[name] = np.lib.format.read_array(io.BytesIO(fh.read()), allow_pickle=False)
    except (zipfile.BadZipFile, EOFError, OSError, zipfile.LargeZipFile) as e:
        raise ValueError(
            f"{where}: not a readable .npz dataset (truncated or foreign file): {e}"
        ) from e
    except ValueError as e:
        if str(e).startswith(where):
            raise
        raise ValueError(f"{where}: corrupt array data: {e}") from e
    try:
        meta = json.loads(raw.pop("__meta__").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{where}: metadata is not JSON: {e}") from e
    if meta.get("format") != FORMAT:
        raise ValueError(f"{where}: format {meta.get('format')!r}; expected {FORMAT!r}")
    try:
        config = ScenarioConfig.from_dict(meta["config"])
        n_symbols = int(meta["n_input_symbols"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{where}: metadata lacks a valid config / n_input_symbols: {e}") from e
    _validate(raw, n_symbols, config, where=where)
    # Checked against the config as the file holds it, not as this version writes it back: a
    # config field added since the file was written (loaded at its default) is not an alteration.
    digest = _hash(raw, json.dumps(meta["config"], sort_keys=True), n_symbols)
    if digest != meta.get("content_hash"):
        raise ValueError(f"{where}: content hash mismatch (file altered or corrupt)")
    metadata = {k: v for k, v in meta.items() if k not in ("config", "n_input_symbols")}
    return Dataset(
        actions=Actions(raw["start_position"], raw["speed"], raw["angle"]),
        length=raw["length"],
        poses=raw["poses"],
        flap_velocity=raw["flap_velocity"],
        finger=raw["finger"],
        finger_velocity=raw["finger_velocity"],
        tilt=raw["tilt"],
        joints=raw["joints"],
        ik_error=raw["ik_error"],
        motor_features=raw["motor_features"],
        inputs=raw["inputs"],
        n_input_symbols=n_symbols,
        outputs=raw["outputs"],
        output_symbols=raw["output_symbols"],
        outcome=raw["outcome"],
        excluded_actions=raw["excluded_actions"],
        excluded_reasons=tuple(str(s) for s in raw["excluded_reasons"]),
        config=config,
        metadata=metadata,
    )
