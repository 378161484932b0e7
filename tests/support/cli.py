"""The experiments CLI (or any Python command) in a real subprocess; kill it at a chosen moment."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.toml"


def cli_env(cache_dir: Path | None = None, **extra: str) -> dict[str, str]:
    """Environment for a CLI subprocess: the test session's XLA flags (2 host devices) and a
    persistent compilation cache shared by the subprocesses of one test, so each one does not
    pay the full XLA compile again (results do not depend on it: same executables)."""
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    env["JAX_PLATFORMS"] = "cpu"
    if cache_dir is not None:
        env["JAX_COMPILATION_CACHE_DIR"] = str(cache_dir)
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
        env["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    env.update(extra)
    return env


def run_cli(
    args: list[str], env: dict[str, str], timeout: float = 300
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "experiments", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def run_and_kill(
    args: list[str],
    env: dict[str, str],
    when: Callable[[str], bool],
    timeout: float = 300,
    *,
    python_args: list[str] | None = None,
) -> str:
    """Start the CLI (or ``python *python_args``), SIGKILL it as soon as `when(stderr so far)`
    is true; return that stderr.

    Raises AssertionError if the process ends (or the timeout passes) before the condition.
    """
    cmd = (
        [sys.executable, *python_args]
        if python_args
        else [sys.executable, "-m", "experiments", *args]
    )
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    os.set_blocking(proc.stderr.fileno(), False)
    err = b""
    t0 = time.monotonic()
    try:
        while True:
            chunk = proc.stderr.read()
            if chunk:
                err += chunk
            text = err.decode(errors="replace")
            if when(text):
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=60)
                return text
            if proc.poll() is not None:
                raise AssertionError(
                    f"process ended (rc {proc.returncode}) before the kill point:\n{text[-3000:]}"
                )
            if time.monotonic() - t0 > timeout:
                raise AssertionError(f"kill point not reached in {timeout} s:\n{text[-3000:]}")
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
        proc.stderr.close()


# Preamble of every cache child: ``experiments._jax_cache`` alone, loaded by path as ``jax_cache``
# (importing the experiments package would import MuJoCo and the rest: seconds per child), on
# the CPU platform; the script's own arguments are sys.argv[2:].
_CACHE_CHILD_PREAMBLE = r"""
import importlib.util, json, sys
import jax
jax.config.update("jax_platforms", "cpu")
_spec = importlib.util.spec_from_file_location("_jax_cache", sys.argv[1])
jax_cache = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(jax_cache)
"""


def run_cache_child(script: str, *args: str, timeout: float = 600, **env: str) -> dict:
    """Run ``script`` in a fresh Python process after the preamble above, with ``args`` as
    ``sys.argv[2:]``; the child turns the project's caches on itself (``POLYFLAP_JAX_CACHE``
    unset), imports this checkout (``PYTHONPATH``), and gets ``env`` on top. Returns the JSON
    object the child prints on its last line of stdout."""
    child_env = {**os.environ, "PYTHONPATH": str(ROOT), **env}
    child_env.pop("POLYFLAP_JAX_CACHE", None)
    module = str(ROOT / "experiments" / "_jax_cache.py")
    out = subprocess.run(
        [sys.executable, "-c", _CACHE_CHILD_PREAMBLE + script, module, *args],
        capture_output=True,
        text=True,
        env=child_env,
        timeout=timeout,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])
