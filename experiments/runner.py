"""``run(config, workdir)``: the one entry point, dispatching on the kind of config.

* an :class:`~experiments.sweep.Sweep` (a file with a ``[sweep]`` table) -> every combination
  (``experiments.sweep.run_sweep``) -> :class:`~experiments.summary.SweepSummary`;
* an ``ExperimentConfig`` with an ``[active]`` table -> the active-learning loop
  (``experiments.active``) -> :class:`~experiments.summary.ActiveSummary`;
* any other ``ExperimentConfig`` (with a ``[compare]`` table the held-out table gains the AALpy
  row) -> the stages of ``experiments.stages`` -> :class:`~experiments.summary.ExperimentSummary`.

Every kind runs in a :class:`~experiments.rundir.RunDir`, locked for the whole run.
"""

from __future__ import annotations

import datetime
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mjx_polyflap as mp
from experiments.active import run_active
from experiments.config import ExperimentConfig, load_config, load_table
from experiments.report import REPORT_FILES
from experiments.rundir import RunDir
from experiments.stages import IterationHook, run_experiment
from experiments.summary import Summary
from experiments.sweep import Sweep, load_sweep, run_sweep

__all__ = ["Config", "default_run_dir", "load", "run", "utc_stamp"]

Config = ExperimentConfig | Sweep


def load(path: str | Path, overrides: Sequence[str] = ()) -> Config:
    """Load a config file of any kind: a Sweep if it has a ``[sweep]`` table, else an
    ExperimentConfig (``--set`` overrides applied; errors are ConfigErrors naming file and key)."""
    if "sweep" in load_table(path):
        return load_sweep(path, overrides)
    return load_config(path, overrides)


def utc_stamp() -> str:
    """The one timestamp format of run names: UTC, ``20261216T021530Z``."""
    return datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")


def default_run_dir(config: Config) -> Path:
    """``runs/<name>-<UTC stamp>``."""
    name = config.base.name if isinstance(config, Sweep) else config.name
    return Path("runs") / f"{name}-{utc_stamp()}"


def run(
    config: Config,
    workdir: str | Path,
    *,
    force: bool = False,
    dataset: mp.Dataset | None = None,
    on_iteration: IterationHook | None = None,
    progress: bool = True,
    executor: Any = None,
) -> Summary:
    """Run (or resume) `config` in `workdir`; returns its typed summary (module docstring).

    force:        start over (removes the previous run's files in `workdir` first).
    dataset:      an experiment's already simulated dataset for exactly config.sim_config().
    on_iteration: called once per extraction iteration of an experiment (cx.extract's progress).
    progress:     progress bars of the active-learning loop.
    executor:     None (in this process) or a ``distributed.Client`` (``experiments.cluster``):
                  the folds of an experiment, the members of a sweep and the seeds of an
                  active-learning run as its tasks.
    Raises RunDirError when `workdir` holds a run of a different config (naming the keys), and
    RunDirLocked when another process is running in it (naming its pid).
    """
    if isinstance(config, Sweep):
        return run_sweep(config, workdir, force=force, executor=executor)
    if not isinstance(config, ExperimentConfig):
        raise TypeError(
            f"run: config must be an ExperimentConfig or a Sweep, got {type(config).__name__}"
        )
    rd = RunDir(workdir, report_files=REPORT_FILES)
    with rd.locked():
        rd.prepare(config, force=force)
        if config.active is not None:
            return run_active(config, rd, progress=progress, executor=executor)
        return run_experiment(
            config, rd, dataset=dataset, on_iteration=on_iteration, executor=executor
        )
