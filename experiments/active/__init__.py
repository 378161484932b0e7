"""Active learning with CrySSMEx: pick the next pushes by the machine's action uncertainty.

The seed paper's point (and issue 5): an extracted automaton measures how uncertain the
consequences of an action are, so it can choose which pushes to try next. ``run_active``
runs that loop and the same loop with random picks as the control, for every seed:

1. **Pool.** The candidate pool is the ``[actions]`` selection. It is simulated **once**,
   up front, in one batched ``mp.simulate`` call, and saved in ``out_dir/active/``;
   "simulating" a pick later is a lookup of its recorded push. This is exactly equivalent
   to simulating the picks in their own batched call because a push's recording depends
   only on its action and the config (every push starts from the same resting scene; the
   batch elements of ``jit(vmap(scan))`` do not interact) -- ``tests/experiments/test_active_loop.py``
   checks it bit for bit on a sub-batch. Pushes the simulator excludes (unreachable /
   non-finite) are not in the pool.
2. **Split, per seed.** ``round(evaluation.held_out_fraction * N)`` pool pushes are held
   out (seeded by ``(seed, seed_k)``), the same for both strategies; the others are
   candidates. ``active.initial_pushes`` candidates (seeded) start the training set,
   again shared by both strategies.
3. **Rounds** ``r = 0..active.rounds``: extract a machine from the training pushes
   (``cx.extract`` with ``[extract]``), evaluate it on the held-out pushes
   (``experiments.evaluate.evaluate_machine``: next-output accuracy, log-likelihood per
   step, no-mass fraction), and, if ``r < rounds``, pick ``active.batch_size`` new
   candidates:

   * ``uncertainty``: the highest ``cx.action_uncertainty_batch`` (summed predicted-output
     entropy, unobserved transitions at ``log|Y|``; ``cryssmex_jax``), from each
     candidate's start pose (its first recorded frame, taken before the finger moves: the
     resting pose, the same for every push) and its input symbols (the encoded motor
     command, known without simulating). Uncertainties equal to 1e-9 nats are ties,
     broken by a seeded random priority.
   * ``random``: a seeded uniform draw without replacement.

   So ``rounds`` acquisition rounds give ``rounds + 1`` points on each learning curve, at
   ``initial_pushes + r * batch_size`` pushes.
4. **Resume.** Every (strategy, seed, round) writes one JSON record atomically
   (``active/<strategy>/seed-<k>/round-<r>.json``: training pushes, metrics, picks) plus
   its machine; a rerun on the same ``out_dir`` skips finished rounds and recomputes the
   rest. All randomness is ``numpy.random.default_rng([config.seed, seed_k, tag, r])``
   and extraction is deterministic, so a run killed at any moment (SIGKILL) and rerun
   makes the same picks as an uninterrupted run.
5. **Report.** ``out_dir/learning_curves.png`` (mean ± sd over seeds, both strategies),
   ``out_dir/report.md`` (table + an automatically worded, paired comparison of the two
   strategies) and ``out_dir/summary.json``.

Run with ``python -m experiments run configs/active.toml [--out DIR] [--set k=v ...]``
(``experiments.run`` dispatches a config with an ``[active]`` table here). Modules: ``pool``
(the simulated pool and the per-seed split), ``loop`` (selection, fit/score cache, rounds),
``stats`` (curves, paired comparison, verdict prose), ``report`` (plot and Markdown).
"""

from experiments.active.acquire import action_uncertainty, select_batch
from experiments.active.loop import run_active
from experiments.active.pool import ActivePool, build_pool, split_pool

__all__ = [
    "ActivePool",
    "action_uncertainty",
    "build_pool",
    "run_active",
    "select_batch",
    "split_pool",
]
