"""How often extraction recovers a random ground-truth machine, over many seeds.

The cases are the tests' (``tests/cryssmex_jax/_cx_util.make_case``: a random minimal Mealy
machine whose states are noisy, well separated clusters, 80 sequences of 25 steps); a case
recovers when the extracted machine has the truth's number of states and gives its outputs on
fresh input sequences (``assert_recovers``). Seeds whose centres cannot be placed are skipped.
Prints every failure (seed, states found / true, stop reason) and the count; the known limit it
measures is in docs/cryssmex.md §4.

    .venv/bin/python benchmarks/study_ground_truth.py --seeds 12 240 --dim 2
    .venv/bin/python benchmarks/study_ground_truth.py --seeds 12 240 --min-split-events 3
"""

from __future__ import annotations

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(1, os.path.join(ROOT, "tests", "cryssmex_jax"))  # _cx_util (ground truth)

from _cx_util import assert_recovers, make_case  # noqa: E402

import cryssmex_jax as cx  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs=2, default=(12, 240), metavar=("FIRST", "END"))
    ap.add_argument("--dim", type=int, default=2)
    ap.add_argument("--min-split-events", type=int, default=cx.ExtractConfig().min_split_events)
    a = ap.parse_args(argv)
    # max_states = 100, as the tests: a failing case stops at "exploded" sooner.
    cfg = cx.ExtractConfig(max_states=100, min_split_events=a.min_split_events)
    cases, failed = 0, []
    for seed in range(*a.seeds):
        try:
            gt, events, rng = make_case(seed, a.dim)
        except RuntimeError:  # the centres could not be placed
            continue
        cases += 1
        result = cx.extract(events, cfg)
        try:
            assert_recovers(gt, result, rng, n_fresh=5)
        except AssertionError:
            failed.append((seed, result.machine.n_states, gt.n_states, result.stop_reason))
            print(
                f"seed {seed}: {result.machine.n_states} states of {gt.n_states}, "
                f"{result.stop_reason}",
                flush=True,
            )
    print(
        f"{cases - len(failed)} of {cases} cases recovered (seeds {a.seeds[0]}..{a.seeds[1] - 1}, "
        f"d = {a.dim}, min_split_events = {a.min_split_events})"
    )
    return {"cases": cases, "failed": failed}


if __name__ == "__main__":
    main()
