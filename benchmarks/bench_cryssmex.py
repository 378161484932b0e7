"""Benchmark: compiled cryssmex_jax.extract vs the plain NumPy reference (tests/_cx_reference.py).

For every (events, D, |X|) it runs, each in its own subprocess (so peak RSS is per config):

* compiled: ``extract`` twice in one process; the second (warm) run is timed, the difference
  first - second is reported as compile time;
* reference: once, unless ``n_events > --ref-max`` (too slow); then its seconds per iteration
  are extrapolated linearly in the event count from the largest measured size with the same
  D and |X| (the reference is O(n_events) Python per analysis) and marked "extrapolated".

Data: a random 20-state, 4-output minimal Mealy machine with |X| inputs, states as noisy
clusters in R^D, sequences of 50 steps from random start states.

    .venv/bin/python benchmarks/bench_cryssmex.py                       # full grid
    .venv/bin/python benchmarks/bench_cryssmex.py --events 1000 100000 --dims 6 --inputs 10

Writes ``benchmarks/out/bench_cryssmex.json`` and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def _events(n_events: int, dim: int, n_inputs: int, seed: int = 0):
    import numpy as np

    sys.path.insert(0, os.path.join(ROOT, "tests"))
    from _cx_util import GroundTruth, random_centers, sample

    rng = np.random.default_rng(seed)
    n_q, n_y = 20, 4
    delta = rng.integers(0, n_q, size=(n_q, n_inputs))
    lam = rng.integers(0, n_y, size=(n_q, n_inputs))
    centers = random_centers(rng, n_q, dim, 0.08 if dim == 2 else 0.3)
    gt = GroundTruth(delta, lam, centers, 0.3 / (12 * np.sqrt(dim)))
    length = 50
    states, inputs, outputs, _ = sample(gt, rng, -(-n_events // length), length)
    s = np.concatenate([a[:-1] for a in states])[:n_events]
    sn = np.concatenate([a[1:] for a in states])[:n_events]
    x = np.concatenate(inputs)[:n_events]
    y = np.concatenate(outputs)[:n_events]
    return s, x, y, sn


def _worker(impl: str, n_events: int, dim: int, n_inputs: int) -> dict:
    s, x, y, sn = _events(n_events, dim, n_inputs)
    out = {"impl": impl, "n_events": n_events, "dim": dim, "n_inputs": n_inputs}
    if impl == "compiled":
        import cryssmex_jax as cx

        events = cx.Events(s, x, y, sn)
        t0 = time.perf_counter()
        cx.extract(events)
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        r = cx.extract(events)
        warm = time.perf_counter() - t0
        out.update(
            seconds=warm,
            compile_seconds=max(cold - warm, 0.0),
            iterations=r.iterations,
            n_states=r.machine.n_states,
            stop_reason=r.stop_reason,
        )
    else:
        import _cx_reference as ref

        t0 = time.perf_counter()
        _, a, reason, hist = ref.extract(s, x, y, sn)
        out.update(
            seconds=time.perf_counter() - t0,
            iterations=len(hist) - 1,
            n_states=a["n_states"],
            stop_reason=reason,
        )
    out["seconds_per_iteration"] = out["seconds"] / max(out["iterations"], 1)
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def _run(impl, n, d, nx, timeout):
    cmd = [sys.executable, __file__, "--worker", impl, str(n), str(d), str(nx)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return {
            "impl": impl,
            "n_events": n,
            "dim": d,
            "n_inputs": nx,
            "error": f"timeout {timeout}s",
        }
    if p.returncode != 0:
        return {"impl": impl, "n_events": n, "dim": d, "n_inputs": nx, "error": p.stderr[-500:]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--events", type=int, nargs="+", default=[1000, 10_000, 100_000, 1_000_000])
    ap.add_argument("--dims", type=int, nargs="+", default=[6, 100])
    ap.add_argument("--inputs", type=int, nargs="+", default=[10, 1000])
    ap.add_argument(
        "--ref-max", type=int, default=10_000, help="largest event count run by the reference"
    )
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per worker")
    ap.add_argument("--out", default=os.path.join(HERE, "out", "bench_cryssmex.json"))
    ap.add_argument("--worker", nargs=4, metavar=("IMPL", "N", "D", "X"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        impl, n, d, nx = args.worker
        print(json.dumps(_worker(impl, int(n), int(d), int(nx))))
        return

    rows = []
    for d in args.dims:
        for nx in args.inputs:
            ref_rate = None  # reference seconds per iteration per event (largest measured size)
            for n in sorted(args.events):
                comp = _run("compiled", n, d, nx, args.timeout)
                if n <= args.ref_max:
                    ref = _run("reference", n, d, nx, args.timeout)
                    if "error" not in ref:
                        ref_rate = ref["seconds_per_iteration"] / n
                        ref["extrapolated"] = False
                elif ref_rate is not None:
                    ref = {"seconds_per_iteration": ref_rate * n, "extrapolated": True}
                else:
                    ref = {"error": "not run"}
                row = {"compiled": comp, "reference": ref}
                if "error" not in comp and "seconds_per_iteration" in ref:
                    row["speedup_per_iteration"] = ref["seconds_per_iteration"] / max(
                        comp["seconds_per_iteration"], 1e-9
                    )
                    row["compiled_seconds_for_50_iterations"] = 50 * comp["seconds_per_iteration"]
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    meta = {"cpu_count": os.cpu_count(), "load_average": os.getloadavg(), "argv": sys.argv[1:]}
    with open(args.out, "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=1)

    print(
        "| events | D | |X| | iters | compiled s/iter | compile s | compiled peak RSS MB | "
        "reference s/iter | reference peak RSS MB | speedup | 50 iters (compiled) s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        c, r = row["compiled"], row["reference"]
        if "error" in c:
            print(f"| {c['n_events']} | {c['dim']} | {c['n_inputs']} | error: {c['error'][:60]} |")
            continue
        rs = r.get("seconds_per_iteration")
        rs_txt = (
            "-"
            if rs is None
            else (f"~{rs:.3g} (extrap.)" if r.get("extrapolated") else f"{rs:.3g}")
        )
        rm = r.get("peak_rss_mb")
        print(
            f"| {c['n_events']} | {c['dim']} | {c['n_inputs']} | {c['iterations']} | "
            f"{c['seconds_per_iteration']:.3g} | {c['compile_seconds']:.3g} | {c['peak_rss_mb']:.0f} | "
            f"{rs_txt} | {'-' if rm is None else f'{rm:.0f}'} | "
            f"{row.get('speedup_per_iteration', float('nan')):.3g}x | "
            f"{row.get('compiled_seconds_for_50_iterations', float('nan')):.3g} |"
        )


if __name__ == "__main__":
    main()
