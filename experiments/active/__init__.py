"""Active learning with CrySSMEx: pick the next pushes by what the machine would learn from them.

``run_active`` runs, for every seed, every strategy of ``[active] strategies`` on the same pool,
held-out pushes and initial pushes:

1. **Pool.** The ``[actions]`` selection, simulated **once** (one batched ``mp.simulate``; a
   ``dataset.npz`` of the same simulation in the run directory is reused) and kept in
   ``out_dir/active/``; "simulating" a pick is a lookup of its recorded push, exactly equivalent
   because a push's recording depends only on its action (checked bit for bit in
   ``tests/experiments/test_active_loop.py``).
2. **Split, per seed** (``pool``): the held-out pushes are fold 0 of ``[active] split``'s kind --
   ``"pushes"`` (a seeded share) or ``"start_positions"`` (every push of a seeded share of the
   start positions: unseen starts) -- at ``[evaluation] held_out_fraction``; they are never
   candidates. ``[active] score_pushes`` of them (seeded; 0 = all) score every round.
   ``initial_pushes`` candidates start the training set. Both are shared by every strategy.
3. **Rounds** ``r = 0..rounds``: extract a machine (``cx.extract`` with ``[extract]``) from the
   training pushes' events (``evaluate.fold_data``), score it with the evaluation's one scorer
   (``evaluate.score_fold``: ``[evaluation]`` back-off and smoothing, every mode and baseline;
   the curves keep accuracy and smoothed log-likelihood of one step, forecast h = ``horizon``
   and outcome, plus the outcome log-likelihood of the rare classes ``RARE_OUTCOMES``; the raw
   log-likelihood and the share of zero-probability steps are diagnostics), and pick
   ``batch_size`` candidates (``acquire``): information gain of the committee's Dirichlet
   posteriors (greedy over the batch), the machine's action uncertainty, random, stratified
   random (the control), or the farthest point in action space.
4. **Resume.** Every (strategy, seed, round) writes one JSON record atomically
   (``active/<strategy>/seed-<k>/round-<r>.json``) and its machine (``active/cache/``, keyed by
   the training and scored pushes, so the shared round 0 is extracted once); a rerun skips
   finished rounds. All randomness is ``numpy.random.default_rng([config.seed, seed_k, tag, r])``
   and extraction is deterministic, so a run killed at any moment and rerun makes the same picks.
5. **Report** (``stats``, ``report``): one figure per score (``curves/<metric>.png``: mean over
   seeds, the 95 % band of the mean, a star where a strategy beats stratified random) and all
   in ``learning_curves.png``; ``report.md`` puts each score's table beside its figure, with
   paired t-tests against stratified random at every budget, Holm-corrected per metric, and the
   pushes each strategy needs to reach stratified random's final score; ``summary.json``.

Run with ``python -m experiments run configs/active.toml [--out DIR] [--set k=v ...]``.
"""

from experiments.active.acquire import (
    action_uncertainty,
    committee_of,
    information_gain_batch,
    select_batch,
)
from experiments.active.loop import run_active
from experiments.active.pool import ActivePool, build_pool, held_out, split_pool

__all__ = [
    "ActivePool",
    "action_uncertainty",
    "build_pool",
    "committee_of",
    "held_out",
    "information_gain_batch",
    "run_active",
    "select_batch",
    "split_pool",
]
