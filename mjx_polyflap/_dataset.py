"""The push dataset: a frozen record of numpy arrays, saved as one self-describing ``.npz``.

Arrays (N pushes, T = longest recorded step count among the simulated speeds, F = T + 1 frames;
frames after a push's own ``length`` repeat its last frame, "edge padding"):

=================  ==================  ====================================================
name               dtype / shape       meaning
=================  ==================  ====================================================
start_position     int64 [N]           action start position 0..17
speed              int64 [N]           action speed 0..2
angle              int64 [N]           action push angle Θ, deg, 60..120
length             int64 [N]           recorded steps T_i of push i (frames = T_i + 1)
poses              float64 [N, F, 6]   polyflap pose (x, y, z m; roll, pitch, yaw rad, ZYX)
finger             float64 [N, F, 6]   finger ball pose (x, y, z m; roll, pitch, yaw = 0)
tilt               float64 [N, F]      tilt θ about the fold line, rad (+ = falling over)
joints             float64 [N, F, 5]   Katana joint angles from IK, rad
ik_error           float64 [N, F]      IK position error of the ball centre, m
motor_features     float64 [N, 5]      start x, y, z, speed, Θ; mean 0 sd 1 over the dataset
inputs             int64 [N, T]        input symbol x_t (t = 1..T_i), -1 padding
outputs            float64 [N, T]      y_t in LABELS, NaN padding
output_symbols     int64 [N, T]        index of y_t in LABELS, -1 padding
outcome            int64 [N]           index into OUTCOMES
excluded_actions   int64 [K, 3]        actions not in the data (unreachable / non-finite)
excluded_reasons   str [K]             why
=================  ==================  ====================================================

plus ``__meta__`` (a uint8 array holding UTF-8 JSON): the config, ``n_input_symbols``, package
versions, format version and ``content_hash`` (SHA-256 over every array's name, dtype, shape and
bytes and the config JSON; package versions are not hashed). The zip is written with fixed
timestamps and order, so the same config and seed give a byte-identical file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from mjx_polyflap._actions import Actions
from mjx_polyflap._config import Config
from mjx_polyflap._records import (
    LABELS,
    OUTCOMES,
    encode_inputs,
    label_symbols,
    motor_features,
    outcome_classes,
    output_labels,
    poses_from_qpos,
    tilt_from_qpos,
)

FORMAT = "mjx_polyflap.dataset/1"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)

# name -> (dtype kind, ndim)
_ARRAYS = {
    "start_position": ("i", 1),
    "speed": ("i", 1),
    "angle": ("i", 1),
    "length": ("i", 1),
    "poses": ("f", 3),
    "finger": ("f", 3),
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
    finger: np.ndarray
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
    config: Config
    metadata: dict

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def excluded(self) -> list[tuple[tuple[int, int, int], str]]:
        """Actions not in the data, with the reason ("unreachable" / "non-finite")."""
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
        return _hash(self.arrays(), self.config, self.n_input_symbols)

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


def _hash(arrays: dict[str, np.ndarray], config: Config, n_symbols: int) -> str:
    h = hashlib.sha256()
    for name in _ARRAYS:
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    h.update(config.to_json().encode())
    h.update(str(int(n_symbols)).encode())
    return h.hexdigest()


def _edge_pad(x: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Repeat frame ``length[i]`` of push i after it (x [N, F, ...])."""
    f = np.arange(x.shape[1])[None, :]
    src = np.minimum(f, length[:, None])  # [N, F]
    return np.take_along_axis(x, src.reshape(src.shape + (1,) * (x.ndim - 2)), axis=1)


def build_dataset(
    *,
    config: Config,
    actions: Actions,
    lines: dict[str, np.ndarray],
    qpos: np.ndarray,
    finger_pos: np.ndarray,
    joints: np.ndarray,
    ik_error: np.ndarray,
    excluded: list,
) -> Dataset:
    """Records of simulated pushes (``qpos`` [N, F, 7], ``finger_pos`` [N, F, 3])."""
    from mjx_polyflap._records import frames_per_speed

    fps = np.asarray(frames_per_speed(config.push), dtype=np.int64)
    length = fps[actions.speed] if len(actions) else np.zeros(0, np.int64)
    n, f = qpos.shape[:2]
    qpos = _edge_pad(qpos, length)
    tilt = tilt_from_qpos(qpos)  # [N, F]
    position = qpos[..., :3]
    outputs = output_labels(tilt, position, lines["direction"], length, config.labels)
    inputs, n_symbols = encode_inputs(actions, length, config.encoding, config.push)
    inputs = inputs[:, : f - 1] if inputs.shape[1] >= f - 1 else inputs
    finger = np.concatenate([_edge_pad(finger_pos, length), np.zeros((n, f, 3))], axis=-1)
    exc_a = np.array([a for a, _ in excluded], dtype=np.int64).reshape(-1, 3)
    data = Dataset(
        actions=actions,
        length=length.astype(np.int64),
        poses=poses_from_qpos(qpos),
        finger=finger,
        tilt=tilt,
        joints=_edge_pad(np.asarray(joints, np.float64), length),
        ik_error=_edge_pad(np.asarray(ik_error, np.float64), length),
        motor_features=motor_features(actions, lines) if n else np.zeros((0, 5)),
        inputs=inputs.astype(np.int64),
        n_input_symbols=n_symbols,
        outputs=outputs,
        output_symbols=label_symbols(outputs),
        outcome=outcome_classes(tilt, position, length, config.labels),
        excluded_actions=exc_a,
        excluded_reasons=tuple(r for _, r in excluded),
        config=config,
        metadata={"versions": _versions()},
    )
    _validate(data.arrays(), data.n_input_symbols, where="build_dataset")
    return data


def _validate(a: dict[str, np.ndarray], n_symbols: int, *, where: str) -> None:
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
        "finger": (n, f, 6),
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
    if n and (length.min() < 1 or length.max() > t):
        fail(f"length values must be in [1, {t}]")
    for name in ("poses", "finger", "tilt", "joints", "ik_error", "motor_features"):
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
    config = Config.from_dict(meta["config"])
    n_symbols = int(meta["n_input_symbols"])
    _validate(raw, n_symbols, where=where)
    digest = _hash(raw, config, n_symbols)
    if digest != meta.get("content_hash"):
        raise ValueError(f"{where}: content hash mismatch (file altered or corrupt)")
    metadata = {k: v for k, v in meta.items() if k not in ("config", "n_input_symbols")}
    return Dataset(
        actions=Actions(raw["start_position"], raw["speed"], raw["angle"]),
        length=raw["length"],
        poses=raw["poses"],
        finger=raw["finger"],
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
