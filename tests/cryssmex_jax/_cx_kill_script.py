"""Subprocess for the SIGKILL test: extract with checkpoints, slowly, until killed.

Usage: python tests/cryssmex_jax/_cx_kill_script.py CHECKPOINT_DIR
"""

import os
import sys
import time

os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
import jax

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_platforms", "cpu")

_HERE = os.path.dirname(os.path.abspath(__file__))  # tests/cryssmex_jax
# The repository root first: this folder is named like the package (tests/cryssmex_jax/), and
# the root must win so that ``import cryssmex_jax`` is the package, not this test folder.
sys.path[:0] = [os.path.dirname(os.path.dirname(_HERE)), _HERE]
from _cx_util import kill_case  # noqa: E402

import cryssmex_jax as cx  # noqa: E402

events, cfg = kill_case()
# Slow iterations so the parent can kill the process between and during saves.
cx.extract(events, cfg, checkpoint_dir=sys.argv[1], progress=lambda r: time.sleep(0.3))
print("finished", flush=True)
