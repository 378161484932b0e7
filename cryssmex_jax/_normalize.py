"""The state normaliser: the affine map from raw state components to the quantizer's space (docs/cryssmex.md §1).

``v_norm = (v - offset) / scale`` per component. CrySSMEx quantizes by Euclidean distance, so
components in different units (m, rad, m/s, z-scored motor features) must be put on one scale;
the seed paper normalises every feature to mean 0, sd 1. The fitted map is stored with the
:class:`~cryssmex_jax.Machine`, so every later vector -- held-out pushes, predictions, the
uncertainty map -- goes through the same transform as the training events.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Literal

import numpy as np

__all__ = ["NORMALIZE_MODES", "Normalizer"]

NormalizeMode = Literal["zscore", "none"]
NORMALIZE_MODES: tuple[str, ...] = ("zscore", "none")
_DICT_KEYS = ("names", "offset", "scale")  # Normalizer.to_dict's, in its order


@dataclasses.dataclass(frozen=True, eq=False)
class Normalizer:
    """``v_norm = (v - offset) / scale``, per component.

    offset: float64 [D]; scale: float64 [D], finite and > 0; names: component names, len D.
    """

    offset: np.ndarray
    scale: np.ndarray
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        off = np.array(self.offset, dtype=np.float64).reshape(-1)
        sc = np.array(self.scale, dtype=np.float64).reshape(-1)
        names = tuple(str(n) for n in self.names)
        if not (off.shape == sc.shape == (len(names),)):
            raise ValueError(
                f"Normalizer: offset {off.shape}, scale {sc.shape} and names ({len(names)}) "
                "must have one entry per component"
            )
        if not np.all(np.isfinite(off)):
            raise ValueError(f"Normalizer: offset must be finite, got {off.tolist()}")
        if not np.all(np.isfinite(sc) & (sc > 0)):
            raise ValueError(f"Normalizer: scale must be finite and > 0, got {sc.tolist()}")
        off.setflags(write=False)
        sc.setflags(write=False)
        object.__setattr__(self, "offset", off)
        object.__setattr__(self, "scale", sc)
        object.__setattr__(self, "names", names)

    @property
    def dim(self) -> int:
        return len(self.names)

    @property
    def is_identity(self) -> bool:
        return bool(np.all(self.offset == 0.0) and np.all(self.scale == 1.0))

    @classmethod
    def identity(cls, dim: int, names: Sequence[str] | None = None) -> Normalizer:
        """The identity map on ``dim`` components (named ``s0, s1, ...`` unless ``names``)."""
        names = tuple(names) if names is not None else tuple(f"s{i}" for i in range(int(dim)))
        return cls(np.zeros(len(names)), np.ones(len(names)), names)

    @classmethod
    def fit(
        cls,
        vectors: np.ndarray,
        names: Sequence[str],
        mode: NormalizeMode = "zscore",
        scales: Sequence[float] | None = None,
    ) -> Normalizer:
        """Fit on ``vectors`` float [N, D] (one row per recorded frame).

        ``"zscore"``: offset = mean, scale = sd (population, ddof 0) of each component; a
        component with sd 0 (constant over the data, e.g. the start height of every push) keeps
        scale 1 and offset = its value, so it maps to exactly 0 instead of dividing by zero. ``"none"``: offset 0, scale 1.
        ``scales`` (per component, > 0; the ``[events] scale`` multipliers) are applied after:
        ``v_norm = (v - offset) / scale * scales``, i.e. ``scale /= scales``.
        """
        names = tuple(names)
        v = np.asarray(vectors, dtype=np.float64)
        if v.ndim != 2:
            raise ValueError(f"Normalizer.fit: vectors must be [N, D], got shape {v.shape}")
        if v.shape[1] != len(names):
            raise ValueError(
                f"Normalizer.fit: {len(names)} names for vectors of {v.shape[1]} components "
                "(one name per column)"
            )
        if mode not in NORMALIZE_MODES:
            raise ValueError(f"Normalizer.fit: mode={mode!r}; allowed values are {NORMALIZE_MODES}")
        if not np.all(np.isfinite(v)):
            raise ValueError("Normalizer.fit: vectors contain NaN or inf")
        d = len(names)
        if mode == "zscore":
            if v.shape[0] == 0:
                raise ValueError("Normalizer.fit: 'zscore' needs at least one vector")
            offset = v.mean(axis=0)
            sd = np.sqrt(np.mean((v - offset) ** 2, axis=0))
            # sd below float64 resolution of the values themselves is a constant component.
            tiny = sd <= 1e-12 * np.maximum(np.abs(offset), 1.0)
            scale = np.where(tiny, 1.0, sd)
            offset = np.where(tiny, v[0], offset)  # a constant maps to exactly 0
        else:
            offset, scale = np.zeros(d), np.ones(d)
        if scales is not None and len(scales):
            s = np.asarray(scales, dtype=np.float64).reshape(-1)
            if s.shape != (d,) or not np.all(np.isfinite(s) & (s > 0)):
                raise ValueError(
                    f"Normalizer.fit: scales must be {d} finite values > 0, got {list(scales)}"
                )
            scale = scale / s
        return cls(offset, scale, names)

    def apply(self, v) -> np.ndarray:
        """float64 [..., D] raw -> normalised."""
        a = self._check(v, "apply")
        return (a - self.offset) / self.scale

    def invert(self, v) -> np.ndarray:
        """float64 [..., D] normalised -> raw."""
        a = self._check(v, "invert")
        return a * self.scale + self.offset

    def _check(self, v, where: str) -> np.ndarray:
        a = np.asarray(v, dtype=np.float64)
        if a.ndim < 1 or a.shape[-1] != self.dim:
            raise ValueError(
                f"Normalizer.{where}: expected vectors [..., {self.dim}] ({', '.join(self.names)}), "
                f"got shape {a.shape}"
            )
        return a

    def to_dict(self) -> dict:
        # float64 -> Python float and back is exact: lossless.
        return {
            "names": list(self.names),
            "offset": [float(x) for x in self.offset],
            "scale": [float(x) for x in self.scale],
        }

    @classmethod
    def from_dict(cls, d) -> Normalizer:
        """Inverse of :meth:`to_dict`: exactly the keys ``names`` (a list of strings), ``offset``
        and ``scale`` (lists of numbers); anything else raises ``ValueError`` naming the key."""
        if not isinstance(d, dict):
            raise ValueError(f"Normalizer.from_dict: expected a dict, got {type(d).__name__}")
        missing = [k for k in _DICT_KEYS if k not in d]
        unknown = sorted(set(d) - set(_DICT_KEYS), key=str)
        if missing or unknown:
            what = f"missing key {missing[0]!r}" if missing else f"unknown key {unknown[0]!r}"
            raise ValueError(f"Normalizer.from_dict: {what}")
        names = d["names"]
        if not isinstance(names, list):
            raise ValueError(
                f"Normalizer.from_dict: 'names' must be a list, got {type(names).__name__}"
            )
        for i, n in enumerate(names):
            if not isinstance(n, str):
                raise ValueError(f"Normalizer.from_dict: 'names'[{i}] = {n!r} is not a string")
        for key in ("offset", "scale"):
            v = d[key]
            if not isinstance(v, list):
                raise ValueError(
                    f"Normalizer.from_dict: {key!r} must be a list, got {type(v).__name__}"
                )
            for i, x in enumerate(v):
                if isinstance(x, bool) or not isinstance(x, (int, float)):
                    raise ValueError(f"Normalizer.from_dict: {key!r}[{i}] = {x!r} is not a number")
                try:
                    float(x)
                except OverflowError:  # an integer beyond float64
                    raise ValueError(
                        f"Normalizer.from_dict: {key!r}[{i}] is beyond float64"
                    ) from None
        return cls(np.asarray(d["offset"], np.float64), np.asarray(d["scale"], np.float64), names)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Normalizer):
            return NotImplemented
        return (
            self.names == other.names
            and np.array_equal(self.offset, other.offset)
            and np.array_equal(self.scale, other.scale)
        )

    def __hash__(self) -> int:
        return hash((self.names, self.offset.tobytes(), self.scale.tobytes()))

    def __repr__(self) -> str:
        return f"Normalizer(names={self.names}, identity={self.is_identity})"
