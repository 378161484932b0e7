"""Outer folds over pushes or over unseen actions, and the inner split drawn the same way.

Kinds (``[evaluation] split``):

* ``pushes``: the seeded k-fold partition of the pushes (``kfold_split``); on a dense grid
  every test push has a near twin in training, so this split rewards memory.
* ``start_positions``: the 18 start positions (``mp.Actions.start_position``; ``pos // 9`` is
  the back row) dealt into ``folds`` groups: the front positions permuted by the seed, then
  the back ones, dealt round-robin, so with ``folds`` <= 9 every group holds front and back
  starts and group sizes differ by at most one.
* ``angle_bands``: contiguous bands of :data:`ANGLE_BAND_DEG` degrees over 60..120 (the last
  band takes 120 too), one fold per band present: the interior bands (interpolation) form
  table ``angle_bands``, the lowest and the highest band (extrapolation) ``angle_extrapolation``.
* ``speeds``: the middle speed held out, the outer two trained: one fold, so no paired test
  over folds exists for that table.

:func:`inner_split` draws the inner (fit, selection) split of a fold's training pushes that
every smoothing weight and peer setting is chosen on, in whole groups of the same kind.
"""

from __future__ import annotations

import dataclasses

import numpy as np

import mjx_polyflap as mp
from experiments.config import SPLIT_KINDS
from mjx_polyflap._config import ANGLE_MAX, ANGLE_MIN

__all__ = [
    "ANGLE_BAND_DEG",
    "SPLIT_KINDS",
    "SPLIT_TABLES",
    "Fold",
    "fold_groups",
    "inner_split",
    "kfold_split",
    "outer_folds",
    "selection_split",
    "unit_name",
]

# The results tables, in report order (angle_bands' outer bands are reported apart).
SPLIT_TABLES = ("pushes", "start_positions", "angle_bands", "angle_extrapolation", "speeds")
# 12 degrees: five bands over 60..120 (three interior), each about 1/5 of the grid's angles.
ANGLE_BAND_DEG = 12
_N_BANDS = (ANGLE_MAX - ANGLE_MIN) // ANGLE_BAND_DEG
_MIDDLE_SPEED = 1
_BACK_FROM = 9  # start positions >= 9 are the back row (mp.decode_position)


@dataclasses.dataclass(frozen=True)
class Fold:
    """One outer fold: its held-out push indices ``test`` (int64, sorted), a human label of
    the held-out group, and the results table it is reported in (:data:`SPLIT_TABLES`)."""

    kind: str
    index: int
    test: np.ndarray
    group: str
    table: str


def kfold_split(n: int, folds: int, seed: int) -> tuple[np.ndarray, ...]:
    """Seeded k-fold partition of pushes 0..n-1: the held-out pushes of each fold, sorted.

    A permutation by ``numpy.random.default_rng(seed)`` cut into ``folds`` parts of sizes
    differing by at most one (``numpy.array_split``); every push is held out exactly once.
    """
    if folds < 2 or folds > n:
        raise ValueError(f"kfold_split: need 2 <= folds <= n pushes, got folds={folds}, n={n}")
    perm = np.random.default_rng(seed).permutation(n)
    return tuple(np.sort(p).astype(np.int64) for p in np.array_split(perm, folds))


def selection_split(n: int, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded (fit, selection) positions of a fold's n training pushes, sorted; >= 1 in each.

    The inner split every method's settings are chosen on (IOAlergia's (encoding, eps) in
    ``experiments.peers``, the smoothing weight λ of every method): ``round(fraction * n)``
    pushes, drawn by ``numpy.random.default_rng([seed, 11])``, are scored, the rest fit.
    """
    if n < 2:
        raise ValueError(f"selection_split: need at least 2 training pushes, got {n}")
    n_sel = min(max(round(fraction * n), 1), n - 1)
    perm = np.random.default_rng([seed, 11]).permutation(n)
    return np.sort(perm[n_sel:]), np.sort(perm[:n_sel])


def _check_kind(kind: str) -> None:
    if kind not in SPLIT_KINDS:
        raise ValueError(f"evaluation.split: unknown kind {kind!r}; allowed: {SPLIT_KINDS}")


def _band(angle: np.ndarray) -> np.ndarray:
    return np.minimum((np.asarray(angle, np.int64) - ANGLE_MIN) // ANGLE_BAND_DEG, _N_BANDS - 1)


def fold_groups(actions: mp.Actions, kind: str) -> np.ndarray:
    """int64 [N]: the group of each push under ``kind`` (its start position, angle band or
    speed; ``pushes``: every push its own group)."""
    _check_kind(kind)
    if kind == "start_positions":
        return np.asarray(actions.start_position, np.int64)
    if kind == "angle_bands":
        return _band(actions.angle)
    if kind == "speeds":
        return np.asarray(actions.speed, np.int64)
    return np.arange(len(actions.angle), dtype=np.int64)


def _position_groups(present: np.ndarray, folds: int, seed: int) -> list[np.ndarray]:
    front, back = present[present < _BACK_FROM], present[present >= _BACK_FROM]
    if not 2 <= folds <= min(len(front), len(back)):
        raise ValueError(
            f"evaluation.folds: start_positions needs 2 <= folds <= {min(len(front), len(back))}"
            f" (every fold mixes front and back starts), got {folds}"
        )
    rng = np.random.default_rng([seed, 23])
    order = np.concatenate([rng.permutation(front), rng.permutation(back)])
    return [np.sort(order[g::folds]) for g in range(folds)]


def outer_folds(actions: mp.Actions, kind: str, folds: int, seed: int) -> tuple[Fold, ...]:
    """The outer folds of ``kind`` (module docstring); ``folds`` and ``seed`` act on ``pushes``
    and ``start_positions`` (the bands and the speeds are fixed by the grid)."""
    _check_kind(kind)
    n = len(actions.angle)
    if kind == "pushes":
        parts = kfold_split(n, folds, seed)
        return tuple(
            Fold(kind, k, t, f"{len(t)} random push{'' if len(t) == 1 else 'es'}", "pushes")
            for k, t in enumerate(parts)
        )
    group = fold_groups(actions, kind)
    if kind == "start_positions":
        sets = _position_groups(np.unique(group), folds, seed)
        out = []
        for k, g in enumerate(sets):
            test = np.flatnonzero(np.isin(group, g)).astype(np.int64)
            label = "start positions " + ", ".join(str(int(p)) for p in g)
            out.append(Fold(kind, k, test, label, "start_positions"))
        return tuple(out)
    if kind == "angle_bands":
        bands = np.unique(group)
        if len(bands) < 2:
            raise ValueError("evaluation.split: angle_bands needs pushes in at least two bands")
        out = []
        for k, b in enumerate(bands):
            test = np.flatnonzero(group == b).astype(np.int64)
            lo = ANGLE_MIN + int(b) * ANGLE_BAND_DEG
            hi = ANGLE_MAX if b == _N_BANDS - 1 else lo + ANGLE_BAND_DEG - 1
            outer = b in (0, _N_BANDS - 1)
            table = "angle_extrapolation" if outer else "angle_bands"
            out.append(Fold(kind, k, test, f"angles {lo}..{hi} deg", table))
        return tuple(out)
    test = np.flatnonzero(group == _MIDDLE_SPEED).astype(np.int64)
    if not len(test) or len(test) == n:
        raise ValueError("evaluation.split: speeds needs pushes at the middle and an outer speed")
    return (Fold(kind, 0, test, f"speed {_MIDDLE_SPEED} (outer speeds trained)", "speeds"),)


def inner_split(
    actions: mp.Actions, train_idx, kind: str, fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """(fit, selection): sorted POSITIONS into ``train_idx`` (as :func:`inner_fold` takes them)
    of the inner split of a fold's training pushes. ``pushes``: :func:`selection_split`
    exactly; grouped kinds: ``round(fraction * G)`` (at least 1, at most G - 1) of the G groups
    among the training pushes, drawn by ``default_rng([seed, 11])``, are selected whole."""
    _check_kind(kind)
    train_idx = np.asarray(train_idx, np.int64)
    if kind == "pushes":
        return selection_split(len(train_idx), fraction, seed)
    group = fold_groups(actions, kind)[train_idx]
    present = np.unique(group)
    if len(present) < 2:
        raise ValueError(
            f"inner_split: {kind} needs training pushes in 2 groups or more, got {len(present)}"
        )
    n_sel = min(max(round(fraction * len(present)), 1), len(present) - 1)
    chosen = np.random.default_rng([seed, 11]).permutation(present)[:n_sel]
    sel = np.isin(group, chosen)
    return np.flatnonzero(~sel).astype(np.int64), np.flatnonzero(sel).astype(np.int64)


def unit_name(fold: Fold) -> str:
    """The fold's run sub-directory: ``folds/<k>`` for ``pushes``, else ``folds/<kind>/<k>``."""
    if fold.kind == "pushes":
        return f"folds/{fold.index}"
    return f"folds/{fold.kind}/{fold.index}"
