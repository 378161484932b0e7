"""Warm calls of single compiled units of cryssmex_jax, for A/B runs of two checkouts side by side.

The whole benchmark (bench_cryssmex.py) needs an idle machine: a first call compiles for minutes
and a run measures mostly the load when other jobs share the cores. This one times only warm
calls (best of a few) on fixed inputs, so two checkouts run at the same time under the same load
give a fair ratio:

    base=$(mktemp -d) && git archive BASE | tar -x -C "$base"
    PYTHONPATH="$base" .venv/bin/python benchmarks/bench_cryssmex_units.py split_count &
    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_cryssmex_units.py split_count

(the script imports cryssmex_jax from ``PYTHONPATH``, the synthetic events and nothing else
from this checkout). Cases:

* ``split_count``: 10^6 synthetic events (D = 6, |X| = 10, bench_cryssmex's generator): the
  first candidate split of iteration 0, then ``count`` of its result (4 states), then the host
  summary;
* ``equivalence``: the equivalence kernel at full-grid size: |Q| = 317 (qcap 512), ~24k rows
  (mcap 32,768), |X| = 150, each state observing 15 inputs, 1-9 rows per observed (state,
  input); prints a hash of the blocks and survivors so two checkouts can be compared.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(1, HERE)  # bench_cryssmex (the synthetic events); PYTHONPATH stays first


def _best(f, reps: int = 3) -> float:
    import jax

    jax.block_until_ready(f())
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f())
        best = min(best, time.perf_counter() - t0)
    return best


def split_count() -> None:
    # cryssmex_jax first: importing bench_cryssmex puts this checkout first on sys.path, and the
    # package must stay the one of PYTHONPATH.
    import cryssmex_jax as cx
    from cryssmex_jax import _extract as E

    bench = importlib.import_module("bench_cryssmex")

    s, x, y, sn = bench._synthetic_events(1_000_000, 6, 10)
    events = cx.Events(s, x, y, sn)
    cfg = cx.ExtractConfig()
    ctx, st = E.init(events, cfg)
    phase, cand = E._candidates(st.host, cfg)[0]
    t_split = _best(lambda: E._try_split(ctx, st, phase, cand))
    q1, node1, _ = E._try_split(ctx, st, phase, cand)
    # ExtractContext.count: the count as the extractor calls it (state and transition-list
    # capacities) plus the host summary, which is timed on its own too.
    t_count = _best(lambda: ctx.count(q1, node1, st.host.n_trans)[0])
    an, _ = ctx.count(q1, node1, st.host.n_trans)
    t_summary = _best(lambda: E._host_analysis(an, ctx.n))
    print(
        f"split {t_split:.3f} s  count + summary {t_count:.3f} s  summary {t_summary:.3f} s  "
        f"states {int(an.n_states)}"
    )


def equivalence() -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from cryssmex_jax._equivalence import equivalence_blocks

    rng = np.random.default_rng(0)
    nq, nx, ny, qcap, mcap = 317, 150, 4, 512, 32768
    rows = set()
    for q in range(nq):
        for x in rng.choice(nx, 15, replace=False):
            y0, n0 = rng.integers(0, ny), rng.integers(0, nq)
            rows.add((q, x, y0, n0))
            for _ in range(rng.integers(0, 9)):  # mostly the same output, other successors
                y1 = y0 if rng.random() < 0.8 else rng.integers(0, ny)
                rows.add((q, x, y1, rng.integers(0, nq)))
    t = np.array(sorted(rows), np.int32)
    pad = mcap - len(t)
    cols = [jnp.asarray(np.concatenate([t[:, i], np.zeros(pad, np.int32)])) for i in range(4)]
    valid = jnp.asarray(np.arange(mcap) < len(t))
    n_q = jnp.asarray(rng.integers(1, 1000, qcap).astype(np.int32))
    observers: dict[int, set] = {}
    for q, x, _, _ in t:
        observers.setdefault(int(x), set()).add(int(q))
    n_cells = sum(len(observers[int(x)]) for _, x, _, _ in t)
    kw = {"x_cap": 256, "xy_cap": 256 * 8}
    static = ["qcap", "mode", "x_cap", "xy_cap"]
    if "cell_cap" in inspect.signature(equivalence_blocks).parameters:
        kw["cell_cap"] = max(16384, 1 << (n_cells - 1).bit_length())
        static.append("cell_cap")
    f = jax.jit(equivalence_blocks, static_argnames=static)
    args = (*cols, valid, n_q, jnp.asarray(nq, jnp.int32), qcap, "output")
    t_call = _best(lambda: f(*args, **kw), reps=2)
    block, survivor, n_blocks = f(*args, **kw)
    digest = hashlib.sha256(np.asarray(block).tobytes() + np.asarray(survivor).tobytes())
    print(
        f"rows {len(t)}  cells {n_cells} of {len(t) * nq}  warm {t_call:.3f} s  "
        f"blocks {int(n_blocks)}  sha256 {digest.hexdigest()[:16]}"
    )


if __name__ == "__main__":
    cases = {"split_count": split_count, "equivalence": equivalence}
    if len(sys.argv) != 2 or sys.argv[1] not in cases:
        raise SystemExit(f"usage: bench_cryssmex_units.py {{{'|'.join(cases)}}}")
    cases[sys.argv[1]]()
