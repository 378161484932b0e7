"""10^6 events × ~50 iterations (issue 10's target: <= 60 s): a 64-state, 10-input, 4-output
ground-truth Mealy machine in R^6 (``tests/cryssmex_jax/_cx_util.ground_truth``, seed 7), 20,000
sequences of 50 steps, extracted with ``split="weakest"`` (one pair a split) so that the run takes
tens of iterations; ``extract`` cold, then warm, in one process, the JAX caches off.

    PYTHONPATH=$PWD POLYFLAP_JAX_CACHE=off .venv/bin/python benchmarks/bench_cryssmex_long.py
"""

import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests", "cryssmex_jax"))

from _cx_util import ground_truth, sample  # noqa: E402

import cryssmex_jax as cx  # noqa: E402


def main() -> None:
    gt = ground_truth(7, 64, 10, 4, 6)
    states, inputs, outputs, _ = sample(gt, np.random.default_rng(0), 20_000, 50)
    events = cx.Events.from_sequences(states, inputs, outputs)
    cfg = cx.ExtractConfig(split="weakest", max_iterations=50, patience=50)
    for run in ("cold", "warm"):
        t0 = time.perf_counter()
        r = cx.extract(events, cfg)
        seconds = time.perf_counter() - t0
        print(
            f"{run}: {seconds:.1f} s, {r.iterations} iterations, {r.machine.n_states} states "
            f"({r.stop_reason}), {seconds / max(r.iterations, 1):.2f} s/iteration",
            flush=True,
        )


if __name__ == "__main__":
    main()
