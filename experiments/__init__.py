"""experiments: run the paper's experiment end to end (simulate -> extract -> evaluate -> report).

    python -m experiments run CONFIG [--out DIR] [--set section.key=value ...] [--force]
    python -m experiments rank RUN_DIR        python -m experiments compare RUN_DIR

Library entry points: ``experiments.load(path, overrides=()) -> ExperimentConfig | Sweep`` and
``experiments.run(config, workdir) -> Summary`` (``ExperimentSummary``, ``SweepSummary`` or
``ActiveSummary``, by the kind of config). One experiment's stages, one module each:
``experiments.stages`` (simulate, events, extract, evaluate, report).
"""

from experiments.config import ConfigError, ExperimentConfig, load_config
from experiments.rundir import RunDir, RunDirError, RunDirLocked
from experiments.runner import Config, load, run
from experiments.summary import ActiveSummary, ExperimentSummary, Summary, SweepSummary
from experiments.sweep import Sweep

__all__ = [
    "ActiveSummary",
    "Config",
    "ConfigError",
    "ExperimentConfig",
    "ExperimentSummary",
    "RunDir",
    "RunDirError",
    "RunDirLocked",
    "Summary",
    "Sweep",
    "SweepSummary",
    "load",
    "load_config",
    "run",
]
