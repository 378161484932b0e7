"""10^6 events × 50 iterations (target: <= 60 s): an 80-state, 10-input, 4-output
ground-truth Mealy machine in R^6 (``tests/cryssmex_jax/_cx_util.ground_truth``, seed 7), 20,000
sequences of 50 steps, extracted with ``split="weakest"`` (one pair a split) and
``max_iterations = 50`` so that the run is exactly 50 iterations (the truth has more states than
50 weakest-pair splits reach); ``extract`` cold, then warm, in one process, the JAX caches off.
The warm run is profiled: seconds inside each compiled unit (blocked until ready) and on the
host (the rest of the loop: summaries, candidate lists, hashing), per call and per iteration.

    PYTHONPATH=$PWD POLYFLAP_JAX_CACHE=off .venv/bin/python benchmarks/bench_cryssmex_long.py
"""

import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests", "cryssmex_jax"))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

from _cx_util import ground_truth, sample  # noqa: E402

import cryssmex_jax as cx  # noqa: E402

N_STATES = int(os.environ.get("BENCH_LONG_STATES", "80"))
ITERATIONS = int(os.environ.get("BENCH_LONG_ITERATIONS", "50"))


def main() -> None:
    from bench_cryssmex import _print_profile, _profiled

    gt = ground_truth(7, N_STATES, 10, 4, 6)
    states, inputs, outputs, _ = sample(gt, np.random.default_rng(0), 20_000, 50)
    events = cx.Events.from_sequences(states, inputs, outputs)
    cfg = cx.ExtractConfig(split="weakest", max_iterations=ITERATIONS, patience=ITERATIONS)
    out = {"n_events": events.n_events}
    for run in ("cold", "warm"):
        prof = _profiled() if run == "warm" else None
        t0 = time.perf_counter()
        r = cx.extract(events, cfg)
        seconds = time.perf_counter() - t0
        out[run] = {"seconds": round(seconds, 2), "iterations": r.iterations}
        print(
            f"{run}: {seconds:.1f} s, {r.iterations} iterations, {r.machine.n_states} states "
            f"({r.stop_reason}), {seconds / max(r.iterations, 1):.2f} s/iteration",
            flush=True,
        )
    sec, calls = prof
    out["profile"] = {k: [calls[k], round(sec[k], 3)] for k in sec}
    _print_profile(out["profile"], seconds, r.iterations)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
