"""experiments: run the paper's experiment end to end (simulate -> extract -> evaluate -> report).

    python -m experiments run CONFIG [--out DIR] [--set section.key=value ...] [--force]
    python -m experiments rank RUN_DIR        python -m experiments compare RUN_DIR

Library entry points: ``experiments.load(path, overrides=()) -> ExperimentConfig | Sweep`` and
``experiments.run(config, workdir) -> Summary`` (``ExperimentSummary``, ``SweepSummary`` or
``ActiveSummary``, by the kind of config). One experiment's stages, one module each:
``experiments.stages`` (simulate, events, extract, evaluate, report).
"""

import importlib

# name -> the module that defines it. Loaded when first asked for (PEP 562), so that
# ``python -m experiments`` reaches its Ctrl-C handler before JAX and MuJoCo load.
_EXPORTS = {
    "ActiveSummary": "experiments.summary",
    "Config": "experiments.runner",
    "ConfigError": "experiments.config",
    "ExperimentConfig": "experiments.config",
    "ExperimentSummary": "experiments.summary",
    "RunDir": "experiments.rundir",
    "RunDirError": "experiments.rundir",
    "RunDirLocked": "experiments.rundir",
    "Summary": "experiments.summary",
    "Sweep": "experiments.sweep",
    "SweepSummary": "experiments.summary",
    "load": "experiments.runner",
    "load_config": "experiments.config",
    "run": "experiments.runner",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'experiments' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
