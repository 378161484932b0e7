"""experiments: run the paper's experiment end to end (simulate -> extract -> evaluate -> report).

    python -m experiments configs/paper.toml [--out DIR] [--set section.key=value ...] [--force]

Library entry points: ``experiments.run(config, out_dir) -> Summary`` and
``experiments.load_config(path, overrides=())``. They are imported lazily, so
``import experiments.compare`` (or any submodule) does not pull in the simulator.
"""

from __future__ import annotations

from typing import Any

__all__ = ["ConfigError", "ExperimentConfig", "RunDirError", "Summary", "load_config", "run"]

_LAZY = {
    "ConfigError": "experiments.config",
    "ExperimentConfig": "experiments.config",
    "load_config": "experiments.config",
    "RunDirError": "experiments.pipeline",
    "Summary": "experiments.pipeline",
    "run": "experiments.pipeline",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        # The driver lives in experiments.pipeline (a submodule named "run" would shadow the function).
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'experiments' has no attribute {name!r}")
