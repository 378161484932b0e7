"""The experiments CLI (or any Python command) in a real subprocess; kill it at a chosen moment."""

from __future__ import annotations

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
