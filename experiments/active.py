"""Active learning with CrySSMEx: pick the next pushes by the machine's action uncertainty.

The seed paper's point (and issue 5): an extracted automaton measures how uncertain the
consequences of an action are, so it can choose which pushes to try next. ``run_active``
runs that loop and the same loop with random picks as the control, for every seed:

1. **Pool.** The candidate pool is the ``[actions]`` selection. It is simulated **once**,
   up front, in one batched ``mp.simulate`` call, and saved in ``out_dir/active/``;
   "simulating" a pick later is a lookup of its recorded push. This is exactly equivalent
   to simulating the picks in their own batched call because a push's recording depends
   only on its action and the config (every push starts from the same resting scene; the
   batch elements of ``jit(vmap(scan))`` do not interact) -- ``tests/test_active_loop.py``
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
     entropy, unobserved transitions at ``log|Y|``; ``cryssmex_jax._predict``), from each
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

CLI: ``python -m experiments.active configs/active.toml [--out DIR] [--set k=v ...]``
(``python -m experiments configs/active.toml`` delegates here too).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ActivePool",
    "ActiveSummary",
    "build_pool",
    "main",
    "run_active",
    "select_batch",
    "split_pool",
]

_TAG_HELD, _TAG_INIT, _TAG_TIES, _TAG_RANDOM = 1, 2, 3, 4
TIE_DECIMALS = 9  # uncertainties equal to 1e-9 nats count as ties (broken by the seed)


def _rng(config_seed: int, seed: int, tag: int, r: int = 0) -> np.random.Generator:
    return np.random.default_rng([int(config_seed), int(seed), int(tag), int(r)])


@dataclasses.dataclass(frozen=True)
class ActivePool:
    """The simulated candidate pool (``N`` pushes) as event sequences.

    Fields:
        dataset: the pool's ``mp.Dataset``
        seqs: ``experiments.evaluate.Sequences`` of all N pushes (states [T_i+1, D] etc.)
        inputs: int64[N, T_max] input symbols, -1 padding
        starts: float64[N, D] start state vectors (first recorded frame)
    """

    dataset: Any
    seqs: Any
    inputs: np.ndarray
    starts: np.ndarray

    def __len__(self) -> int:
        return len(self.seqs)

    def subset(self, index: Sequence[int]) -> Any:
        """``Sequences`` of the pool pushes ``index`` (in that order)."""
        from experiments.evaluate import Sequences

        idx = np.asarray(index, dtype=np.int64)
        s = self.seqs
        return Sequences(
            tuple(s.states[i] for i in idx),
            tuple(s.inputs[i] for i in idx),
            tuple(s.outputs[i] for i in idx),
            idx,
        )


def _pool_from_dataset(dataset: Any, events_cfg: Any) -> ActivePool:
    from experiments.evaluate import sequences_from_dataset

    n = len(np.asarray(dataset.length))
    seqs = sequences_from_dataset(dataset, events_cfg, range(n))
    t_max = max((len(x) for x in seqs.inputs), default=0)
    inputs = np.full((n, t_max), -1, dtype=np.int64)
    for i, x in enumerate(seqs.inputs):
        inputs[i, : len(x)] = x
    starts = np.stack([s[0] for s in seqs.states]) if n else np.zeros((0, 0))
    return ActivePool(dataset=dataset, seqs=seqs, inputs=inputs, starts=starts)


def _sim_hash(config: Any) -> str:
    from experiments.config import canonical_json

    return hashlib.sha256(canonical_json(config.sim_config()).encode()).hexdigest()[:16]


def build_pool(config: Any, out_dir: str | Path, *, progress: bool = True) -> ActivePool:
    """Simulate the ``[actions]`` pool once (one batched ``mp.simulate``), or reload it.

    The dataset is kept in ``out_dir/active/pool.npz`` with the hash of the simulation config;
    a stored pool of another config is refused (``ValueError`` naming both hashes).
    """
    import mjx_polyflap as mp
    from experiments._io import read_json, write_json, write_with

    root = Path(out_dir) / "active"
    root.mkdir(parents=True, exist_ok=True)
    meta_path, data_path = root / "pool.json", root / "pool.npz"
    want = _sim_hash(config)
    if meta_path.is_file() and data_path.exists():
        meta = read_json(meta_path)
        if meta.get("sim_hash") != want:
            raise ValueError(
                f"{meta_path}: pool simulated with config hash {meta.get('sim_hash')}, "
                f"requested {want}; use a fresh --out directory"
            )
        dataset = mp.load_dataset(data_path)
    else:
        dataset = mp.simulate(config.sim_config(), None, progress=progress)
        write_with(data_path, dataset.save)
        write_json(meta_path, {"sim_hash": want, "n_pushes": len(dataset.actions)})
    return _pool_from_dataset(dataset, config.events)


def split_pool(n: int, config: Any, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-seed (held_out int[n_held], initial int[initial_pushes]) pool indices, seeded.

    Raises ``ValueError`` naming the keys when the pool is too small for
    ``initial_pushes + rounds * batch_size`` candidates.
    """
    a = config.active
    n_held = round(config.evaluation.held_out_fraction * n)
    n_held = max(n_held, 1) if n >= 2 else 0
    need = a.initial_pushes + a.rounds * a.batch_size
    if n - n_held < need:
        raise ValueError(
            f"active: the pool has {n} pushes, {n_held} held out "
            f"(evaluation.held_out_fraction={config.evaluation.held_out_fraction}), leaving "
            f"{n - n_held} candidates < active.initial_pushes + active.rounds * active.batch_size "
            f"= {need}; enlarge [actions] or shrink [active]"
        )
    held = np.sort(_rng(config.seed, seed, _TAG_HELD).permutation(n)[:n_held])
    cand = np.setdiff1d(np.arange(n), held)
    init = np.sort(_rng(config.seed, seed, _TAG_INIT).choice(cand, a.initial_pushes, replace=False))
    return held, init


def select_batch(
    strategy: str,
    uncertainty: np.ndarray | None,
    candidates: np.ndarray,
    batch_size: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Pick ``batch_size`` of ``candidates`` (int[C] pool indices).

    ``"uncertainty"``: highest ``uncertainty`` (float[C]) first, ties (to ``TIE_DECIMALS``)
    by a random priority drawn from ``rng``; ``"random"``: uniform without replacement.
    Returns int64[batch_size] in pick order.
    """
    candidates = np.asarray(candidates, dtype=np.int64)
    if batch_size > len(candidates):
        raise ValueError(f"active.batch_size={batch_size}: only {len(candidates)} candidates left")
    if strategy == "random":
        return rng.choice(candidates, batch_size, replace=False).astype(np.int64)
    if strategy != "uncertainty":
        raise ValueError(
            f"active.strategies: unknown {strategy!r}; allowed: ('uncertainty', 'random')"
        )
    u = np.round(np.asarray(uncertainty, dtype=np.float64), TIE_DECIMALS)
    if u.shape != candidates.shape:
        raise ValueError(f"uncertainty: expected shape {candidates.shape}, got {u.shape}")
    priority = rng.permutation(len(candidates))
    order = np.lexsort((priority, -u))  # by -u, then the seeded priority
    return candidates[order[:batch_size]]


def _train_key(train: Sequence[int]) -> str:
    return hashlib.sha256(np.asarray(sorted(train), dtype=np.int64).tobytes()).hexdigest()[:20]


def _fit_and_score(config: Any, pool: ActivePool, train: np.ndarray, held: np.ndarray, cache: Path):
    """Extract a machine from the pool pushes ``train`` and score it on ``held`` (cached by train set)."""
    import cryssmex_jax as cx
    from experiments._io import read_json, write_json
    from experiments.evaluate import evaluate_machine, evaluate_per_input

    path = cache / f"{_train_key(train)}.json"
    if path.is_file():
        rec = read_json(path)
        return cx.Machine.from_json(rec["machine"]), rec["metrics"]
    tr, ho = pool.subset(np.sort(train)), pool.subset(held)
    events = cx.Events.from_sequences(list(tr.states), list(tr.inputs), list(tr.outputs))
    t0 = time.perf_counter()
    result = cx.extract(events, config.extract)
    seconds = time.perf_counter() - t0
    m = result.machine
    eps = config.evaluation.eps
    ev = evaluate_machine(m, tr, ho, eps)
    base = evaluate_per_input(tr, ho, int(m.n_outputs), eps)
    metrics = {
        "accuracy": ev["accuracy"],
        "log_likelihood_per_step": ev["log_likelihood_per_step"],
        "no_mass_fraction": ev["no_mass_fraction"],
        "per_input_accuracy": base["accuracy"],
        "per_input_log_likelihood_per_step": base["log_likelihood_per_step"],
        "n_states": int(m.n_states),
        "iterations": len(result.history),
        "converged": bool(result.converged),
        "stop_reason": str(result.stop_reason),
        "extract_seconds": seconds,
    }
    write_json(
        path, {"train": sorted(int(i) for i in train), "metrics": metrics, "machine": m.to_json()}
    )
    return m, metrics


def _run_one(
    config: Any, pool: ActivePool, strategy: str, seed: int, root: Path, bar: Any
) -> list[dict]:
    """All rounds of one (strategy, seed), resuming from the round records on disk."""
    import cryssmex_jax as cx
    from experiments._io import read_json, write_json

    a = config.active
    held, init = split_pool(len(pool), config, seed)
    d = root / strategy / f"seed-{seed}"
    d.mkdir(parents=True, exist_ok=True)
    records: list[dict] = []
    train = [int(i) for i in init]
    for r in range(a.rounds + 1):
        path = d / f"round-{r}.json"
        if path.is_file():
            rec = read_json(path)
            if rec["train"] != train:
                raise ValueError(f"{path}: stored training set differs from the replayed one")
        else:
            machine, metrics = _fit_and_score(config, pool, np.asarray(train), held, root / "cache")
            picks: list[int] = []
            pick_u: list[float] = []
            if r < a.rounds:
                cand = np.setdiff1d(np.setdiff1d(np.arange(len(pool)), held), train)
                u = None
                if strategy == "uncertainty":
                    u = cx.action_uncertainty_batch(machine, pool.starts[cand], pool.inputs[cand])
                tag = _TAG_TIES if strategy == "uncertainty" else _TAG_RANDOM
                sel = select_batch(strategy, u, cand, a.batch_size, _rng(config.seed, seed, tag, r))
                picks = [int(i) for i in sel]
                if u is not None:
                    pos = {int(c): k for k, c in enumerate(cand)}
                    pick_u = [float(u[pos[i]]) for i in picks]
            rec = {
                "strategy": strategy,
                "seed": int(seed),
                "round": r,
                "n_pushes": len(train),
                "train": train,
                "held_out": [int(i) for i in held],
                "metrics": metrics,
                "picks": picks,
                "pick_actions": [[int(v) for v in pool.dataset.actions[i]] for i in picks],
                "pick_uncertainty": pick_u,
            }
            write_json(path, rec)
        records.append(rec)
        train = train + [int(i) for i in rec["picks"]]
        if bar is not None:
            bar.update(1)
    return records


def _extract_seconds(root: Path) -> float:
    """Extraction seconds summed over the distinct training sets (the cache), all processes."""
    from experiments._io import read_json

    return float(
        sum(
            read_json(p)["metrics"]["extract_seconds"]
            for p in sorted((root / "cache").glob("*.json"))
        )
    )


def _curves(records: dict[str, list[list[dict]]], key: str) -> dict[str, dict[str, list[float]]]:
    out = {}
    for strategy, per_seed in records.items():
        vals = np.array([[rec["metrics"][key] for rec in recs] for recs in per_seed], dtype=float)
        out[strategy] = {
            "n_pushes": [int(rec["n_pushes"]) for rec in per_seed[0]],
            "mean": np.nanmean(vals, axis=0).tolist(),
            "sd": np.nanstd(vals, axis=0).tolist(),
            "per_seed": vals.tolist(),
        }
    return out


def _paired(curves: dict, higher_is_better: bool = True) -> dict[str, Any] | None:
    """Uncertainty minus random, paired by seed: at the last round and averaged over rounds >= 1."""
    if "uncertainty" not in curves or "random" not in curves:
        return None
    u = np.asarray(curves["uncertainty"]["per_seed"])
    r = np.asarray(curves["random"]["per_seed"])
    diff = (u - r)[:, 1:] if u.shape[1] > 1 else u - r  # round 0 is shared: difference 0
    final, mean_over = diff[:, -1], diff.mean(axis=1)
    n = diff.shape[0]

    def stats(v):
        sd = float(np.std(v, ddof=1)) if n > 1 else math.nan
        return {
            "mean": float(np.mean(v)),
            "sd": sd,
            "sem": sd / math.sqrt(n) if n > 1 else math.nan,
            "seeds_better": int(np.sum(v > 0 if higher_is_better else v < 0)),
            "seeds_worse": int(np.sum(v < 0 if higher_is_better else v > 0)),
            "n_seeds": n,
        }

    return {"final": stats(final), "mean_over_rounds": stats(mean_over)}


def _verdict(name: str, p: dict | None, unit: str) -> str:
    if p is None:
        return f"- {name}: only one strategy was run, no comparison."
    f, m = p["final"], p["mean_over_rounds"]
    sem = f["sem"]
    if not math.isfinite(sem):
        strength = "one seed: no spread, no claim"
        clear = False
    elif sem == 0:
        strength = "the same difference on every seed"
        clear = f["mean"] != 0
    else:
        strength = f"{f['mean'] / sem:+.1f} standard errors"
        clear = abs(f["mean"]) > 2 * sem  # a difference of more than two standard errors
    if clear and f["mean"] > 0:
        head = "uncertainty beats random"
    elif clear and f["mean"] < 0:
        head = "random beats uncertainty"
    else:
        head = "no clear difference between uncertainty and random"
    return (
        f"- {name}: **{head}** at the last round: {f['mean']:+.4f}{unit} "
        f"(uncertainty − random, paired by seed; sd {f['sd']:.4f}; {strength}; uncertainty better "
        f"on {f['seeds_better']} / {f['n_seeds']} seeds, worse on {f['seeds_worse']}). "
        f"Averaged over the acquisition rounds: {m['mean']:+.4f}{unit} "
        f"(better on {m['seeds_better']} / {m['n_seeds']} seeds)."
    )


def _plot(curves_acc: dict, curves_ll: dict, path: Path, dpi: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from experiments._io import write_with

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, curves, label in (
        (axes[0], curves_acc, "held-out next-output accuracy"),
        (axes[1], curves_ll, "held-out log-likelihood per step (nats)"),
    ):
        for strategy, c in curves.items():
            x, mu, sd = np.array(c["n_pushes"]), np.array(c["mean"]), np.array(c["sd"])
            ax.plot(x, mu, marker="o", label=strategy)
            ax.fill_between(x, mu - sd, mu + sd, alpha=0.2)
        ax.set_xlabel("training pushes")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend()
    n_seeds = len(next(iter(curves_acc.values()))["per_seed"])
    fig.suptitle(f"Active learning: mean ± sd over {n_seeds} seeds")
    fig.tight_layout()
    write_with(path, lambda p: fig.savefig(p, dpi=dpi, format="png"))
    plt.close(fig)


def _report(config: Any, pool: ActivePool, summary: dict, out: Path) -> str:
    a = config.active
    acc, ll = summary["curves"]["accuracy"], summary["curves"]["log_likelihood_per_step"]
    lines = [
        f"# Active learning: {config.name}",
        "",
        config.description or "",
        "",
        f"Pool: {len(pool)} simulated pushes (the `[actions]` selection, simulated once; a pick is a "
        f"lookup of its recorded push). Per seed {summary['n_held_out']} pushes are held out, "
        f"{a.initial_pushes} start the training set, then {a.rounds} rounds add {a.batch_size} "
        f"pushes each. Strategies: {', '.join(a.strategies)}; seeds: {list(a.seeds)}. "
        "Uncertainty = summed entropy of the machine's predicted outputs along the push, "
        "unobserved transitions counted as log|Y| per step (`cryssmex_jax.action_uncertainty`).",
        "",
        "![learning curves](learning_curves.png)",
        "",
        "## Verdict",
        "",
        summary["verdict"]["accuracy"],
        summary["verdict"]["log_likelihood_per_step"],
        "",
        "## Learning curves (mean ± sd over seeds)",
        "",
    ]
    strategies = list(acc)
    states = summary["curves"]["n_states"]
    nomass = summary["curves"]["no_mass_fraction"]
    base = summary["curves"]["per_input_accuracy"]
    head = (
        "| pushes | "
        + " | ".join(
            f"{s} accuracy | {s} log-lik/step | {s} no-mass | {s} states" for s in strategies
        )
        + " | "
        + " | ".join(f"per-input baseline accuracy ({s}'s pushes)" for s in strategies)
        + " |"
    )
    lines += [head, "|" + "---|" * (1 + 5 * len(strategies))]
    for k, n in enumerate(acc[strategies[0]]["n_pushes"]):
        row = [str(n)]
        for s in strategies:
            row.append(f"{acc[s]['mean'][k]:.3f} ± {acc[s]['sd'][k]:.3f}")
            row.append(f"{ll[s]['mean'][k]:.3f} ± {ll[s]['sd'][k]:.3f}")
            row.append(f"{nomass[s]['mean'][k]:.3f}")
            row.append(f"{states[s]['mean'][k]:.1f}")
        row += [f"{base[s]['mean'][k]:.3f}" for s in strategies]
        lines.append("| " + " | ".join(row) + " |")
    # Against the per-input baseline (experiments issue): said in numbers, whichever way it goes.
    lines += [
        "",
        "CrySSMEx against the per-input baseline on the same training pushes, last round:",
    ]
    for s in strategies:
        a_m, b_m = acc[s]["mean"][-1], base[s]["mean"][-1]
        word = "above" if a_m > b_m else ("equal to" if a_m == b_m else "below")
        lines.append(
            f"- {s}: accuracy {a_m:.3f} vs {b_m:.3f} ({word} the baseline, {a_m - b_m:+.3f}); the "
            f"log-likelihood scores the {nomass[s]['mean'][-1]:.1%} held-out steps without mass, "
            f"and every true output the machine gave probability 0, at the floor "
            f"ln {config.evaluation.eps:g}."
        )
    enc = config.encoding
    blind = ([] if enc.position else ["start position"]) + (
        ["angle"] if enc.angle == "none" else []
    )
    lines += [
        "",
        "## How the strategy sees the actions",
        "",
        "The machine predicts from the start pose and the input symbols only. "
        + (
            f"This encoding leaves the {' and '.join(blind)} out of the symbol, so actions that "
            "differ only there get the same uncertainty, and the seeded tie-break chooses among "
            "them. "
            if blind
            else ""
        )
        + "An input symbol never seen in training loses all mass at once and costs log|Y| per "
        "remaining step, so the first rounds favour long pushes (the slow speed) with unseen "
        "symbols. A batch is ranked with the machine of its round, so it can hold several "
        "near-identical actions (greedy batch selection, as the issue specifies).",
    ]
    lines += [
        "",
        f"Wall time of this process: {summary['seconds']:.1f} s (a resumed run counts only its own "
        f"part); extraction time summed over all rounds: {summary['extract_seconds_total']:.1f} s. "
        "Round records: `active/<strategy>/seed-<k>/round-<r>.json`.",
        "",
    ]
    return "\n".join(lines)


class ActiveSummary(dict):
    """The summary dict of ``run_active`` (as in ``summary.json``); ``str()`` is one screen."""

    def __str__(self) -> str:
        lines = [f"== {self['name']}: {self['out_dir']}"]
        lines.append(
            f"pool {self['n_pool']} pushes, {self['n_held_out']} held out per seed; "
            f"{self['initial_pushes']} + {self['rounds']} x {self['batch_size']} pushes; "
            f"seeds {self['seeds']}"
        )
        for key, name in (("accuracy", "accuracy"), ("log_likelihood_per_step", "log-lik/step")):
            for strategy, c in self["curves"][key].items():
                lines.append(
                    f"{strategy:>12} {name}: "
                    + "  ".join(
                        f"{n}: {m:.3f}±{sd:.3f}"
                        for n, m, sd in zip(c["n_pushes"], c["mean"], c["sd"], strict=True)
                    )
                )
        lines.append(self["verdict"]["accuracy"])
        lines.append(self["verdict"]["log_likelihood_per_step"])
        lines.append(f"time {self['seconds']:.1f} s; files: " + " ".join(self["files"]))
        return "\n".join(lines)


def _check_stored_config(config: Any, out: Path) -> None:
    """Refuse to resume into a directory whose rounds came from another config.

    The resolved config is stored as ``out_dir/config.json`` (canonical JSON, as every run
    directory of ``experiments``); ``description`` and ``report.*`` may change.
    """
    from experiments._io import read_json, write_text
    from experiments.config import canonical_json, config_diff, config_to_dict

    path = out / "config.json"
    new = config_to_dict(config)
    if path.is_file():
        diff = config_diff(read_json(path), json.loads(json.dumps(new)))
        hard = [k for k in diff if not (k == "description" or k.startswith("report."))]
        if hard:
            raise ValueError(
                f"{out}: the stored config differs from the requested one in {', '.join(hard)} "
                "(use another --out, or --force with python -m experiments)"
            )
    elif out.is_dir() and any(
        p.name != "active" and not p.name.startswith(".tmp-") for p in out.iterdir()
    ):
        raise ValueError(
            f"{out}: not empty and has no config.json, so it is not a run directory; "
            "refusing to write into it (choose another --out)"
        )
    write_text(path, canonical_json(config))


def run_active(config: Any, out_dir: str | Path, *, progress: bool = True) -> dict[str, Any]:
    """Run the active-learning experiment of ``config.active`` into ``out_dir`` (module docstring).

    Returns the summary dict also written to ``out_dir/summary.json``.
    """
    from experiments._io import write_json, write_text

    if config.active is None:
        raise ValueError("run_active: the config has no [active] table")
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _check_stored_config(config, out)
    pool = build_pool(config, out, progress=progress)
    a = config.active
    split_pool(len(pool), config, a.seeds[0])  # validate sizes before any extraction
    root = out / "active"
    (root / "cache").mkdir(parents=True, exist_ok=True)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(a.seeds) * len(a.strategies) * (a.rounds + 1), desc="active rounds")
    records: dict[str, list[list[dict]]] = {s: [] for s in a.strategies}
    try:
        for seed in a.seeds:
            for strategy in a.strategies:
                records[strategy].append(_run_one(config, pool, strategy, seed, root, bar))
    finally:
        if bar is not None:
            bar.close()
    keys = (
        "accuracy",
        "log_likelihood_per_step",
        "no_mass_fraction",
        "n_states",
        "per_input_accuracy",
    )
    curves = {k: _curves(records, k) for k in keys}
    summary = {
        "name": config.name,
        "out_dir": str(out),
        "kind": "active",
        "n_pool": len(pool),
        "n_held_out": len(records[a.strategies[0]][0][0]["held_out"]),
        "initial_pushes": a.initial_pushes,
        "batch_size": a.batch_size,
        "rounds": a.rounds,
        "strategies": list(a.strategies),
        "seeds": list(a.seeds),
        "curves": curves,
        "comparison": {
            "accuracy": _paired(curves["accuracy"]),
            "log_likelihood_per_step": _paired(curves["log_likelihood_per_step"]),
        },
        "picks": {
            s: {
                str(seed): [rec["picks"] for rec in recs]
                for seed, recs in zip(a.seeds, per, strict=True)
            }
            for s, per in records.items()
        },
        "seconds": time.perf_counter() - t0,
        "extract_seconds_total": _extract_seconds(root),
        "files": ["summary.json", "report.md", "learning_curves.png", "active/"],
    }
    summary["verdict"] = {
        "accuracy": _verdict("accuracy", summary["comparison"]["accuracy"], ""),
        "log_likelihood_per_step": _verdict(
            "log-likelihood per step", summary["comparison"]["log_likelihood_per_step"], " nats"
        ),
    }
    summary = ActiveSummary(summary)
    dpi = getattr(getattr(config, "report", None), "dpi", 110)
    _plot(curves["accuracy"], curves["log_likelihood_per_step"], out / "learning_curves.png", dpi)
    write_text(out / "report.md", _report(config, pool, summary, out))
    write_json(out / "summary.json", summary)
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m experiments.active CONFIG [--out DIR] [--set section.key=value ...]``."""
    from experiments.config import load_config

    ap = argparse.ArgumentParser(
        prog="python -m experiments.active", description=__doc__.split("\n")[0]
    )
    ap.add_argument("config", help="TOML config with an [active] table (e.g. configs/active.toml)")
    ap.add_argument("--out", help="run directory (default runs/<name>-<timestamp>); reruns resume")
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a key"
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    config = load_config(args.config, args.set)
    out = args.out or f"runs/{config.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    summary = run_active(config, out, progress=not args.no_progress)
    print(summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
