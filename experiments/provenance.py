"""Where a result came from: the commit of the code, the machine, how busy it was.

Runs store :func:`provenance` in ``provenance.json``; benchmarks store :func:`benchmark_stamp` in
their JSON output. ``experiments.report.results`` prints both as the stamp of every table.
"""

from __future__ import annotations

import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

__all__ = ["benchmark_stamp", "commit", "machine", "provenance"]

ROOT = Path(__file__).resolve().parents[1]  # the checkout that holds the experiments package


def commit(root: Path = ROOT) -> dict[str, Any] | None:
    """``{"sha", "dirty"}`` of the checkout at ``root`` (dirty: tracked files differ from the
    commit), or None outside a git checkout."""
    try:
        sha = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return {"sha": sha, "dirty": bool(status.strip())}


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def machine(devices: bool = True) -> dict[str, Any]:
    """The CPU model, logical cores (and those this process may use), the OS, Python; with
    ``devices`` and JAX already imported, JAX's backend and device kinds as well."""
    out: dict[str, Any] = {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else os.cpu_count(),
        "system": platform.platform(),
        "python": platform.python_version(),
    }
    jax = sys.modules.get("jax")
    if devices and jax is not None:
        out["jax_backend"] = jax.default_backend()
        out["devices"] = sorted({d.device_kind for d in jax.devices()})
    return out


def provenance(devices: bool = True) -> dict[str, Any]:
    """What a run records about where it ran: commit, machine, 1/5/15-min load average."""
    return {
        "commit": commit(),
        "machine": machine(devices),
        "load_average": list(os.getloadavg()),
    }


def _command() -> str:
    script = Path(sys.argv[0]).resolve()
    try:
        script = script.relative_to(ROOT)
    except ValueError:
        script = Path(script.name)
    return shlex.join(["python", str(script), *sys.argv[1:]])


def benchmark_stamp(start: dict[str, Any]) -> dict[str, Any]:
    """A benchmark's stamp: ``start`` (``provenance(devices=False)`` taken before it measured),
    the load average at its end and the command line that ran it."""
    return {**start, "load_average_end": list(os.getloadavg()), "command": _command()}
