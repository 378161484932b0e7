"""Active learning with CrySSMEx: pick the next pushes by the machine's uncertainty (issues 5, 12).

The seed paper's point: an extracted automaton measures how uncertain the consequences of an
action are, so it can choose which pushes to try next. ``run_active`` runs that loop and, with the
same pool, held-out pushes and initial pushes, two controls, for every seed:

1. **Pool.** The candidate pool is the ``[actions]`` selection. It is simulated **once**,
   up front, in one batched ``mp.simulate`` call, and saved in ``out_dir/active/``;
   "simulating" a pick later is a lookup of its recorded push. This is exactly equivalent
   to simulating the picks in their own batched call because a push's recording depends
   only on its action and the config (every push starts from the same resting scene; the
   batch elements of ``jit(vmap(scan))`` do not interact) -- ``tests/experiments/test_active_loop.py``
   checks it bit for bit on a sub-batch. Pushes the simulator excludes (unreachable /
   non-finite) are not in the pool.
2. **Split, per seed.** ``round(evaluation.held_out_fraction * N)`` pool pushes are held
   out (seeded by ``(seed, seed_k)``), the same for every strategy; the others are
   candidates. ``active.initial_pushes`` candidates (seeded) start the training set,
   again shared by every strategy.
3. **Rounds** ``r = 0..active.rounds``: build the events with ``pipeline.fold_data`` (the
   ``[events]`` normaliser fitted on the training pushes), extract a machine (``cx.extract``
   with ``[extract]``), score it on the held-out pushes with the k-fold evaluation's modes and
   scorer (``experiments.evaluate.machine_predictions`` / ``baseline_predictions`` /
   ``fold_scores``: one step, forecast ``active.horizon`` steps ahead, outcome; accuracy and
   log-likelihood per step; Markov, persistence and nearest neighbour beside it), and, if
   ``r < rounds``, pick ``active.batch_size`` new candidates (``acquire``):

   * ``uncertainty``: the highest ``acquire.action_uncertainty`` (expected entropy of one
     predicted output step + of the predicted outcome class, unobserved transitions counted as
     maximal) from each candidate's start vector (its first recorded frame: the finger position
     and the motor command, so it depends on the whole action) and its input symbols;
   * ``random``: a seeded uniform draw without replacement;
   * ``stratified``: seeded uniform among the least represented (start position, speed) cells.

   So ``rounds`` acquisition rounds give ``rounds + 1`` points on each learning curve, at
   ``initial_pushes + r * batch_size`` pushes.
4. **Resume.** Every (strategy, seed, round) writes one JSON record atomically
   (``active/<strategy>/seed-<k>/round-<r>.json``: training pushes, metrics, picks) plus
   its machine (``active/cache/``, keyed by the training set, so the shared round 0 is extracted
   once); a rerun on the same ``out_dir`` skips finished rounds and recomputes the rest. All
   randomness is ``numpy.random.default_rng([config.seed, seed_k, tag, r])`` and extraction is
   deterministic, so a run killed at any moment (SIGKILL) and rerun makes the same picks.
5. **Report** (``stats``, ``report``): ``out_dir/learning_curves.png`` (every metric, mean ± sd
   over seeds, every strategy), ``out_dir/report.md`` (the curve table, a paired t-test over seeds
   per budget -- "beats" only at p < 0.05 --, the pushes each strategy needs to reach random's
   final score, and the issue's target worded plainly) and ``out_dir/summary.json``.

Run with ``python -m experiments run configs/active.toml [--out DIR] [--set k=v ...]``
(``experiments.run`` dispatches a config with an ``[active]`` table here). Modules: ``pool``
(the simulated pool and the per-seed split), ``acquire`` (uncertainty and the selection rules),
``loop`` (fit/score cache, rounds), ``stats`` (curves, paired tests, reach, target), ``report``
(plot and Markdown).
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
