"""The active-learning pool: simulated once, up front; a pick is a lookup of its recorded push."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

import mjx_polyflap as mp
from experiments.config import ExperimentConfig, canonical_json
from experiments.evaluate.splits import outer_folds
from experiments.events import Sequences, sequences_from_dataset
from experiments.rundir import RunDir
from experiments.stages.simulate import load_dataset_for

__all__ = [
    "SPLITS",
    "TAG_HELD",
    "TAG_INIT",
    "TAG_RANDOM",
    "TAG_STRATA",
    "TAG_TIES",
    "ActivePool",
    "build_pool",
    "held_out",
    "rng",
    "split_pool",
]

# Streams of numpy.random.default_rng([config.seed, seed_k, tag, round]).
TAG_HELD, TAG_INIT, TAG_TIES, TAG_RANDOM, TAG_STRATA = 1, 2, 3, 4, 5
TAG_COMMITTEE = 6
# The held-out kinds of ``[active] split`` (those of the evaluation's split kinds whose folds
# a seed draws).
SPLITS = ("pushes", "start_positions")


def rng(config_seed: int, seed: int, tag: int, r: int = 0) -> np.random.Generator:
    """The seeded generator of one (seed, purpose, round)."""
    return np.random.default_rng([int(config_seed), int(seed), int(tag), int(r)])


@dataclasses.dataclass(frozen=True)
class ActivePool:
    """The simulated candidate pool (``N`` pushes) as event sequences.

    Fields:
        dataset: the pool's dataset
        seqs: event sequences of all N pushes (states [T_i+1, D] etc.)
        inputs: int64[N, T_max] input symbols, -1 padding
        starts: float64[N, D] start state vectors (first recorded frame)
    """

    dataset: mp.Dataset
    seqs: Sequences
    inputs: np.ndarray
    starts: np.ndarray

    def __len__(self) -> int:
        return len(self.seqs)

    def subset(self, index) -> Sequences:
        """Sequences of the pool pushes ``index`` (in that order)."""
        return self.seqs.subset(index)


def _pool_from_dataset(dataset: mp.Dataset, events_cfg) -> ActivePool:
    n = len(np.asarray(dataset.length))
    seqs = sequences_from_dataset(dataset, events_cfg, range(n))
    return ActivePool(
        dataset=dataset, seqs=seqs, inputs=seqs.padded_inputs(), starts=seqs.first_states()
    )


def _sim_hash(config: ExperimentConfig) -> str:
    return hashlib.sha256(canonical_json(config.sim_config()).encode()).hexdigest()[:16]


def build_pool(config: ExperimentConfig, rd: RunDir, *, progress: bool = True) -> ActivePool:
    """Simulate the ``[actions]`` pool once (one batched ``mp.simulate``), or reload it.

    The dataset is kept in ``active/pool.npz`` with the hash of the simulation config; a stored
    pool simulated with another config is refused (``ValueError`` naming both hashes). The
    dataset's own config decides, so a pool from before a config field existed (the field at
    its default) is the same config. A run directory's ``dataset.npz`` simulated with the same
    config (the pipeline's simulate stage reuses it the same way, ``load_dataset_for``) is
    taken instead of simulating.
    """
    (rd / "active").mkdir(parents=True, exist_ok=True)
    meta_path, data_path = "active/pool.json", "active/pool.npz"
    want = _sim_hash(config)
    if rd.exists(meta_path, data_path):
        meta = rd.read_json(meta_path)
        dataset = mp.load_dataset(rd / data_path)
        if dataset.config != config.sim_config():
            raise ValueError(
                f"{rd / meta_path}: pool simulated with config hash {meta.get('sim_hash')}, "
                f"requested {want}; use a fresh --out directory"
            )
    else:
        dataset = load_dataset_for(config, rd / "dataset.npz")
        if dataset is None:
            dataset = mp.simulate(config.sim_config(), None, progress=progress)
        rd.write_with(data_path, dataset.save)
        rd.write_json(meta_path, {"sim_hash": want, "n_pushes": len(dataset.actions)})
    return _pool_from_dataset(dataset, config.events)


def held_out(actions: mp.Actions, config: ExperimentConfig, seed: int) -> np.ndarray:
    """The seed's held-out pushes int64[H] (sorted): fold 0 of ``round(1 / held_out_fraction)``
    outer folds of ``[active] split``'s kind (``evaluate.splits.outer_folds``), the partition
    seeded by ``(config.seed, seed)``."""
    a, ev = config.active, config.evaluation
    if a is None:
        raise ValueError("held_out: the config has no [active] table")
    if ev.held_out_fraction <= 0:
        raise ValueError(
            f"evaluation.held_out_fraction={ev.held_out_fraction}: the active loop needs > 0"
        )
    folds = max(2, round(1.0 / ev.held_out_fraction))
    split_seed = int(rng(config.seed, seed, TAG_HELD).integers(2**31))
    return np.sort(outer_folds(actions, a.split, folds, split_seed)[0].test).astype(np.int64)


def split_pool(
    actions: mp.Actions, config: ExperimentConfig, seed: int, speeds: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per-seed (held_out int[n_held], initial int[initial_pushes]) pool indices, seeded.

    ``actions`` the pool's actions; the held-out pushes are :func:`held_out`'s.
    ``speeds`` int[N] (the pool's speed of every push; ``[active] balance_speeds``): the initial
    pushes are equal shares of every speed. Raises ``ValueError`` naming the keys when the pool is
    too small for ``initial_pushes + rounds * batch_size`` candidates or the shares do not divide.
    """
    a = config.active
    if a is None:
        raise ValueError("split_pool: the config has no [active] table")
    n = len(actions)
    held = held_out(actions, config, seed)
    n_held = len(held)
    need = a.initial_pushes + a.rounds * a.batch_size
    if n - n_held < need:
        raise ValueError(
            f"active: the pool has {n} pushes, {n_held} held out "
            f"(evaluation.held_out_fraction={config.evaluation.held_out_fraction}), leaving "
            f"{n - n_held} candidates < active.initial_pushes + active.rounds * active.batch_size "
            f"= {need}; enlarge [actions] or shrink [active]"
        )
    cand = np.setdiff1d(np.arange(n), held)
    gen = rng(config.seed, seed, TAG_INIT)
    if speeds is None:
        return held, np.sort(gen.choice(cand, a.initial_pushes, replace=False))
    speeds = np.asarray(speeds, np.int64)
    groups = np.unique(speeds)
    for key in ("initial_pushes", "batch_size"):
        if getattr(a, key) % len(groups):
            raise ValueError(
                f"active.{key}={getattr(a, key)}: with active.balance_speeds = true it must be a "
                f"multiple of the pool's {len(groups)} speeds"
            )
    share = a.initial_pushes // len(groups)
    init = []
    for g in groups:
        of_g = cand[speeds[cand] == g]
        if len(of_g) < share + a.rounds * (a.batch_size // len(groups)):
            raise ValueError(
                f"active: speed {int(g)} has {len(of_g)} candidates, fewer than its share of "
                "active.initial_pushes + active.rounds * active.batch_size "
                "(active.balance_speeds = true)"
            )
        init.append(gen.choice(of_g, share, replace=False))
    return held, np.sort(np.concatenate(init))
