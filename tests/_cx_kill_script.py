"""Subprocess for the SIGKILL test: extract with checkpoints, slowly, until killed.

Usage: python tests/_cx_kill_script.py CHECKPOINT_DIR
"""

import os
import sys
import time

os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
import jax

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_platforms", "cpu")

_TESTS = os.path.dirname(os.path.abspath(__file__))
# The repository root before tests/: tests/ holds folders named like the packages
# (tests/cryssmex_jax/), which Python would otherwise import as empty namespace packages.
sys.path[:0] = [os.path.dirname(_TESTS), _TESTS]
from _cx_util import kill_case  # noqa: E402

import cryssmex_jax as cx  # noqa: E402

events, cfg = kill_case()
# Slow iterations so the parent can kill the process between and during saves.
cx.extract(events, cfg, checkpoint_dir=sys.argv[1], progress=lambda r: time.sleep(0.3))
print("finished", flush=True)
