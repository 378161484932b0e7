"""Benchmark: the quantizer's distance unrolled over the features against the loop over them.

``cryssmex_jax._quantizer.model_distance`` compares vectors of up to ``UNROLL_FEATURES``
features in one unrolled expression and longer ones in a loop over the features (the same sum in
the same order, the same machine). This runs both paths on each D, each in a fresh process with
the compile caches off, and prints a markdown table: the first and the warm extraction of
synthetic events (bench_cryssmex's generator: 20 states, |X| = 10) and ``Machine.quantize``'s
first call on the extracted machine (its own program)::

    .venv/bin/python benchmarks/bench_features.py                      # D = 6 16 32 64, 10^6 events
    .venv/bin/python benchmarks/bench_features.py --dims 128 256 1000 --events 2000
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def _worker(dim: int, unrolled: bool, n_events: int, repeats: int) -> dict:
    sys.path.insert(1, HERE)
    from cryssmex_jax import _quantizer

    # The path is fixed when the programs are traced: set the bound before any extraction.
    _quantizer.UNROLL_FEATURES = dim if unrolled else 0
    import bench_cryssmex

    import cryssmex_jax as cx

    s, x, y, sn = bench_cryssmex._synthetic_events(n_events, dim, 10)
    events, cfg = cx.Events(s, x, y, sn), cx.ExtractConfig()
    t0 = time.perf_counter()
    result = cx.extract(events, cfg)
    first = time.perf_counter() - t0
    warm = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        cx.extract(events, cfg)
        warm.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    result.machine.quantize(events.state[:4096])
    quantize_first = time.perf_counter() - t0
    return {
        "dim": dim,
        "path": "unrolled" if unrolled else "loop",
        "first_s": first,
        "warm_s": statistics.median(warm),
        "quantize_first_s": quantize_first,
        "n_states": result.machine.n_states,
        "machine_sha": hashlib.sha256(result.machine.to_json().encode()).hexdigest(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dims", type=int, nargs="+", default=[6, 16, 32, 64])
    ap.add_argument("--events", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--worker", nargs=2, metavar=("DIM", "PATH"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        dim, path = int(args.worker[0]), args.worker[1]
        print(json.dumps(_worker(dim, path == "unrolled", args.events, args.repeats)))
        return
    env = {**os.environ, "POLYFLAP_JAX_CACHE": "off", "PYTHONPATH": ROOT}
    print(f"{args.events} events, warm = median of {args.repeats} runs, compile caches off")
    print("| D | path | first extraction s | warm extraction s | first quantize s | same machine |")
    print("|---|---|---|---|---|---|")
    for dim in args.dims:
        rows = []
        for path in ("unrolled", "loop"):
            cmd = [sys.executable, __file__, "--worker", str(dim), path]
            cmd += ["--events", str(args.events), "--repeats", str(args.repeats)]
            out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        same = "yes" if rows[0]["machine_sha"] == rows[1]["machine_sha"] else "NO"
        for r in rows:
            print(
                f"| {dim} | {r['path']} | {r['first_s']:.2f} | {r['warm_s']:.3f} | "
                f"{r['quantize_first_s']:.2f} | {same} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
