"""Benchmark of the run's units as Dask tasks: one config with 1 and with 2 local workers (wall
time, CPU time of the driver and the workers), the two runs' bytes compared, and from the measured
per-task durations the critical path against their sum: the speed-up a cluster of more workers
would give on this run's tasks.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_tasks.py configs/paper.toml
    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_tasks.py configs/full_grid.toml --workers 1 2

Each run is a process of its own with a fresh run directory and (unless ``--warm-cache``) an
empty JAX compilation cache, so a later run does not load what an earlier one compiled. The
critical path is the stages that run in the driver (simulate, events, the all-pushes
extraction, the aggregation and the report) plus the longest task; ``10 workers`` is the
makespan of the tasks scheduled longest first on 10 workers. Results are printed and written
as JSON to ``benchmarks/out/bench_tasks_<config>.json`` (stamped with the commit, machine and
load, for ``python -m experiments results --benchmarks``).
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

OUT = Path(__file__).resolve().parent / "out"
DRIVER_STAGES = ("simulate", "events", "extract", "report")
COMPARED = ("machine.json", "evaluation.json")


def _cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def makespan(durations: list[float], workers: int) -> float:
    """Finish time of ``durations`` scheduled longest first on ``workers`` (the LPT rule)."""
    loads = [0.0] * workers
    for d in sorted(durations, reverse=True):
        heapq.heapreplace(loads, loads[0] + d)
    return max(loads)


def one_run(config, run_dir: Path, workers: int, cache: Path | None) -> dict:
    """Run ``config`` in ``run_dir`` on a fresh local cluster of ``workers``; its figures."""
    from distributed import get_task_stream

    from experiments import run
    from experiments._jax_cache import enable_compilation_cache
    from experiments.cluster import cluster

    if cache is not None:
        enable_compilation_cache(cache)
    with cluster(workers=workers) as client:
        cpu0 = sum(client.run(_cpu_seconds).values())
        driver0, t0 = _cpu_seconds(), time.perf_counter()
        with get_task_stream(client) as stream:
            run(config, run_dir, executor=client)
        wall = time.perf_counter() - t0
        driver = _cpu_seconds() - driver0
        workers_cpu = sum(client.run(_cpu_seconds).values()) - cpu0
    tasks = {}
    for t in stream.data:
        compute = [s for s in t["startstops"] if s["action"] == "compute"]
        tasks[str(t["key"]).rsplit("-", 1)[0]] = sum(s["stop"] - s["start"] for s in compute)
    timings = json.loads((run_dir / "timings.json").read_text())
    durations = list(tasks.values())
    serial = sum(timings.get(s, 0.0) for s in DRIVER_STAGES)
    aggregate = max(timings.get("evaluate", 0.0) - makespan(durations, workers), 0.0)
    return {
        "workers": workers,
        "wall_s": wall,
        "cpu_driver_s": driver,
        "cpu_workers_s": workers_cpu,
        "stages_s": timings,
        "tasks_s": tasks,
        "task_sum_s": sum(durations),
        "critical_path_s": serial + aggregate + max(durations, default=0.0),
        "serial_plus_task_sum_s": serial + aggregate + sum(durations),
        "ten_workers_s": serial + aggregate + makespan(durations, 10) if durations else serial,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="benchmarks/bench_tasks.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "config", nargs="?", default="configs/paper.toml", help="config file (configs/paper.toml)"
    )
    p.add_argument(
        "--workers",
        type=int,
        nargs="+",
        default=[1, 2],
        metavar="N",
        help="local worker counts, one run each (1 2)",
    )
    p.add_argument("--out", type=Path, default=None, help="parent of the run directories")
    p.add_argument("--warm-cache", action="store_true", help="one compilation cache for all runs")
    p.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)  # a child's run
    args = p.parse_args(argv)
    base = Path(args.out or tempfile.mkdtemp(prefix="bench_tasks-"))
    shared = base / "jax-cache"
    if args.one is not None:
        from experiments import load_config

        n = args.one
        cache = shared if args.warm_cache else base / f"jax-cache-{n}"
        row = one_run(load_config(args.config), base / f"run-{n}w", n, cache)
        (base / f"row-{n}w.json").write_text(json.dumps(row, indent=1) + "\n")
        return 0
    from experiments.provenance import benchmark_stamp, provenance

    start = provenance(devices=False)  # before anything is measured (the load of other work)
    rows = []
    for n in args.workers:
        # A process per run: the driver's own compiled programs do not carry over either.
        cmd = [sys.executable, __file__, args.config, "--one", str(n), "--out", str(base)]
        subprocess.run(cmd + (["--warm-cache"] if args.warm_cache else []), check=True)
        row = json.loads((base / f"row-{n}w.json").read_text())
        rows.append(row)
        print(
            f"{n} worker(s): wall {row['wall_s']:.1f} s, CPU driver {row['cpu_driver_s']:.1f} s "
            f"+ workers {row['cpu_workers_s']:.1f} s; tasks {row['task_sum_s']:.1f} s in sum, "
            f"critical path {row['critical_path_s']:.1f} s of {row['serial_plus_task_sum_s']:.1f}"
            f" s (10 workers: {row['ten_workers_s']:.1f} s)",
            flush=True,
        )
        for key, s in row["tasks_s"].items():
            print(f"    {key}: {s:.1f} s")
    first = base / f"run-{args.workers[0]}w"
    same = all(
        (first / f).read_bytes() == (base / f"run-{n}w" / f).read_bytes()
        for n in args.workers
        for f in COMPARED
    )
    print(f"machine.json and evaluation.json the same in every run: {same}")
    load = os.getloadavg()
    print(
        f"load average at the end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, {os.cpu_count()} CPUs"
    )
    OUT.mkdir(exist_ok=True)
    summary = [
        {k: v for k, v in row.items() if not isinstance(v, dict)} for row in rows
    ]  # one line per worker count; the per-stage and per-task seconds follow it in "runs"
    result = {
        "stamp": benchmark_stamp(start),
        "meta": {"config": args.config, "cpus": os.cpu_count(), "same_bytes": same},
        "workers": summary,
        "runs": rows,
    }
    path = OUT / f"bench_tasks_{Path(args.config).stem}.json"
    path.write_text(json.dumps(result, indent=1) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
