"""The units of a run, as tasks (``experiments.cluster.map_units``): a fold, a sweep member, an
active-learning seed.

Each is a module-level function of (config, run directory, unit id) that rebuilds what it needs
from the run directory and writes only its own sub-directory, so any worker that sees the
directory can run it and a second run of it (rerun, rescheduled task) resumes from there.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from experiments.rundir import RunDirError

__all__ = ["active_seed", "fold_unit", "sweep_member"]


def fold_unit(
    config: Any, run_dir: Path, i: int, *, dataset: Any = None, hook: Any = None
) -> list[Any]:
    """Evaluation unit ``i`` of the run in ``run_dir`` (``evaluate.evaluation_units``: one
    (split kind, fold), its inner split included): writes its sub-directory, returns its
    FoldScores. The inner split is part of the unit because the unit's scores need its
    predictions (each row's smoothing weight).

    dataset, hook: the in-process loop's dataset in memory and iteration hook; a task reads the
    dataset from ``dataset.npz``."""
    from experiments import evaluate
    from experiments.cluster import task_dir
    from experiments.stages.simulate import load_dataset_for

    rd = task_dir(config, run_dir)
    if dataset is None:
        dataset = load_dataset_for(config, rd / "dataset.npz")
        if dataset is None:
            raise RunDirError(f"{rd / 'dataset.npz'}: missing or not this run's dataset")
    units = evaluate.evaluation_units(config, dataset.actions)
    return evaluate.run_fold(config, rd, dataset, units[i], hook)


def sweep_member(sweep: Any, root: Path, i: int, *, datasets: dict | None = None) -> Any:
    """Member ``i`` of ``sweep`` in ``root/<i>`` (a run directory of its own, locked by the unit
    while it runs): (its ExperimentSummary, its sweep.json row).

    datasets: the in-process loop's datasets by physics; a task reuses the dataset of a finished
    member with the same physics (its ``dataset.npz``), else simulates."""
    from experiments import sweep as sw
    from experiments.cluster import task_dir

    task_dir(sweep.spec(), root)
    return sw.run_member(sweep, Path(root), i, {} if datasets is None else datasets)


def active_seed(
    config: Any, run_dir: Path, seed: int, *, pool: Any = None, bar: Any = None
) -> dict[str, list[dict]]:
    """Every strategy of active-learning seed ``seed`` (``experiments.active.run_seed``): writes
    its round records under ``active/<strategy>/seed-<seed>/`` and the training sets it scores
    under ``active/cache/``, returns {strategy: [round dicts]}.

    pool, bar: the in-process loop's pool and progress bar; a task reads the pool the driver
    stored (``active/pool.npz``)."""
    from experiments.active.loop import run_seed
    from experiments.active.pool import build_pool
    from experiments.cluster import task_dir

    rd = task_dir(config, run_dir)
    if pool is None:
        if not rd.exists("active/pool.npz"):
            raise RunDirError(f"{rd / 'active' / 'pool.npz'}: missing (the driver stores it first)")
        pool = build_pool(config, rd, progress=False)
    return run_seed(config, rd, pool, seed, bar)
