"""The simulate stage: the pushes of the config as an ``mp.Dataset`` in ``dataset.npz``.

A stored dataset is reused when it loads and was simulated with this config; one of the same
physics under another ``[encoding]`` is re-encoded without simulating (:func:`with_encoding`) and
written back.
"""

from __future__ import annotations

import dataclasses
import zipfile
from pathlib import Path

import mjx_polyflap as mp
from experiments.config import ExperimentConfig, canonical_json
from experiments.rundir import RunDir, damage_reason, log, show_bars

__all__ = ["load_dataset_for", "physics_key", "run", "with_encoding"]


def load_dataset_for(config: ExperimentConfig, path: Path) -> mp.Dataset | None:
    """The dataset at `path` if it exists, loads, and was simulated with this config; else None."""
    return _stored(config, path, reencode=False)[0]


def _stored(
    config: ExperimentConfig, path: Path, *, reencode: bool
) -> tuple[mp.Dataset | None, bool]:
    """(the dataset at `path` for this config or None, whether it was re-encoded): with
    ``reencode``, one of the same physics under another ``[encoding]`` comes back re-encoded
    (:func:`with_encoding`; the file is left as it is)."""
    if not path.is_file():
        return None, False
    try:
        ds = mp.load_dataset(path)
    except (ValueError, OSError, KeyError, EOFError, zipfile.BadZipFile) as e:
        log(f"warning: {path}: damaged ({damage_reason(e)}); simulating again")
        return None, False
    if ds.config == config.sim_config():
        return ds, False
    if reencode and _same_physics(ds.config, config.sim_config()):
        log(f"simulate: {path.name} holds the same pushes under another [encoding]; re-encoded")
        return with_encoding(ds, config), True
    log(f"simulate: {path.name} was simulated with another config; simulating again")
    return None, False


def physics_key(config: ExperimentConfig) -> str:
    """Canonical JSON of the sim config without its encoding: equal keys = the same physics."""
    return canonical_json(dataclasses.replace(config.sim_config(), encoding=mp.EncodingConfig()))


def _same_physics(stored: mp.ScenarioConfig, target: mp.ScenarioConfig) -> bool:
    """The two simulation configs differ in their ``[encoding]`` at most."""
    return dataclasses.replace(stored, encoding=target.encoding) == target


def with_encoding(dataset: mp.Dataset, config: ExperimentConfig) -> mp.Dataset:
    """`dataset` re-encoded for `config` when it holds the same physics (only [encoding] differs).

    The input symbols are a pure function of the actions, lengths, encoding and push protocol
    (mp.encode_inputs), so a dataset of the same simulated pushes needs no new simulation.
    Raises ValueError if the physics differ.
    """
    target = config.sim_config()
    if dataset.config == target:
        return dataset
    if not _same_physics(dataset.config, target):
        raise ValueError("with_encoding: the dataset was simulated with other physics")
    inputs, n_symbols = mp.encode_inputs(
        dataset.actions, dataset.length, target.encoding, target.push, target.scene
    )
    # encode_inputs pads to the config's longest push; the dataset stores its own longest only.
    inputs = inputs[:, : dataset.inputs.shape[1]]
    return dataclasses.replace(dataset, inputs=inputs, n_input_symbols=n_symbols, config=target)


def run(
    config: ExperimentConfig, rd: RunDir, dataset: mp.Dataset | None = None
) -> tuple[mp.Dataset, bool]:
    """(the run's dataset, reused): rd/dataset.npz if it fits the config, else `dataset` (an
    already simulated one for exactly ``config.sim_config()``) or a new simulation, written."""
    ds, reencoded = _stored(config, rd / "dataset.npz", reencode=True)
    if ds is not None and not reencoded:
        return ds, True
    if ds is not None:  # written back, so the file says what the run uses
        rd.write_with("dataset.npz", ds.save)
        return ds, False
    if dataset is None:
        log(f"simulate: {config.actions.mode} actions, backend {config.simulation.backend}")
        dataset = mp.simulate(config.sim_config(), progress=show_bars())
    rd.write_with("dataset.npz", dataset.save)
    return dataset, False
