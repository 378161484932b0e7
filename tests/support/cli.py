"""The experiments CLI (or any Python command) in a real subprocess; kill it at a chosen moment."""

from __future__ import annotations

import contextlib
import io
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
    args: list[str],
    env: dict[str, str],
    timeout: float = 300,
    *,
    python_args: list[str] | None = None,
    cwd: Path = ROOT,
) -> subprocess.CompletedProcess:
    """Run the CLI (or ``python *python_args``) in ``cwd`` to its end: exit status, stdout and
    stderr."""
    cmd = (
        [sys.executable, *python_args]
        if python_args
        else [sys.executable, "-m", "experiments", *args]
    )
    return subprocess.run(
        cmd,
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def run_main(args: list[str]) -> subprocess.CompletedProcess:
    """The CLI's ``main(args)`` in this process (its compiled functions stay warm across calls):
    its exit status (a usage error's too) and what it printed on stdout and stderr."""
    from experiments.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(args)
        except SystemExit as e:  # argparse's usage errors
            rc = e.code
    return subprocess.CompletedProcess(args, rc, out.getvalue(), err.getvalue())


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
    return _signal_when(cmd, env, when, signal.SIGKILL, timeout).stderr


def run_and_interrupt(
    args: list[str],
    env: dict[str, str],
    when: Callable[[str], bool],
    timeout: float = 300,
    sig: int = signal.SIGINT,
) -> subprocess.CompletedProcess:
    """Start the CLI with Ctrl-C's default action, send `sig` to its process group (SIGINT: as a
    terminal does; SIGTERM: as a batch system does) as soon as `when(stderr so far)` is true,
    and let it end: its exit status and whole stderr."""
    cmd = [sys.executable, "-m", "experiments", *args]
    return _signal_when(cmd, env, when, sig, timeout)


def _signal_when(
    cmd: list[str], env: dict[str, str], when: Callable[[str], bool], sig: int, timeout: float
) -> subprocess.CompletedProcess:
    """Run `cmd`, send `sig` to its process group once `when(stderr so far)`, wait (60 s) for its
    end: (returncode, stderr). AssertionError if it ends before the condition."""
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
        # SIGINT's default action even if this process was started with it ignored
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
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
                os.killpg(proc.pid, sig)
                rc = proc.wait(timeout=60)
                err += proc.stderr.read() or b""
                return subprocess.CompletedProcess(cmd, rc, "", err.decode(errors="replace"))
            if proc.poll() is not None:
                raise AssertionError(
                    f"process ended (rc {proc.returncode}) before the signal:\n{text[-3000:]}"
                )
            if time.monotonic() - t0 > timeout:
                raise AssertionError(f"signal point not reached in {timeout} s:\n{text[-3000:]}")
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
