"""Fixtures of the experiments tests: one uninterrupted smoke run shared by the session."""

from __future__ import annotations

import pytest
from support.cli import SMOKE

from experiments import load_config, run


@pytest.fixture(scope="session")
def smoke(tmp_path_factory):
    """One uninterrupted smoke run (in process): (config, run directory, summary); the reference
    for the end-to-end, run-directory and CLI tests."""
    out = tmp_path_factory.mktemp("smoke") / "run"
    config = load_config(SMOKE)
    summary = run(config, out)
    return config, out, summary
