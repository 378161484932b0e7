"""Comparison with an established automata learner: AALpy's passive IOAlergia.

IOAlergia (Mao et al., "Learning probabilistic automata for model checking",
QEST 2011; AALpy: Muškardin et al., "AALpy: an active automata learning library",
ISSE 2022) learns a *stochastic Mealy machine* (SMM) ``p(y, q' | q, x)`` from
(input, output) traces by merging the states of a frequency prefix tree whose
outgoing distributions pass a Hoeffding test at level ``eps``. It sees only the
symbols: it has no access to the poses CrySSMEx quantizes.

Data format required by ``aalpy.learning_algs.run_Alergia(data, automaton_type="smm")``
(checked in aalpy 2.0's ``FPTA.create_fpta``; its docstring's ``[I, O, I, O, ...]``
is out of date, the code reads pairs):

* one trace per push, every trace starting from the machine's reset (initial)
  state -- a push always starts from the same resting polyflap;
* a trace is a list of ``(input, output)`` tuples, ``[(x_1, y_1), (x_2, y_2), ...]``;
* symbols of one type: the prefix tree sorts prefixes, so mixing ``int`` and ``str``
  (or NumPy scalars with Python ones) fails or orders wrongly; we pass Python ``int``
  input codes and output-symbol indices (``mp.LABELS`` order);
* AALpy's merge and fold recurse along a trace (depth = trace length), so traces of
  more than ~900 steps hit Python's recursion limit; pushes here have <= ~100 steps.

AALpy has no likelihood function, so ``smm_forward`` here is the forward pass over
its learned model, with exactly the rules of ``cryssmex_jax._predict`` (the same
kernel: a substochastic belief over states; an input a state never saw carries no
mass). The scores are those of the experiments' held-out evaluation: next-output
accuracy (argmax; a step with no mass is wrong), mean log-likelihood per step of the
true output with a probability floor of 1e-6 (``log max(p, 1e-6)``; a step with no
mass scores ``log 1e-6``), and the fraction of steps with no mass.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cryssmex_jax._predict import TransitionTable, forward

__all__ = [
    "PROB_FLOOR",
    "compare_aalpy",
    "learn_ioalergia",
    "score_sequences",
    "smm_forward",
    "smm_table",
    "to_aalpy_traces",
]

PROB_FLOOR = (
    1e-6  # probability floor of the held-out log-likelihood (same as the experiments' evaluation)
)

Trace = tuple[np.ndarray, np.ndarray]  # (inputs int[T], outputs int[T])


def to_aalpy_traces(traces: Sequence[Trace]) -> list[list[tuple[int, int]]]:
    """(inputs int[T], outputs int[T]) per push -> AALpy SMM data ``[[(x, y), ...], ...]`` of Python ints."""
    data = []
    for k, (xs, ys) in enumerate(traces):
        xs = np.asarray(xs).reshape(-1)
        ys = np.asarray(ys).reshape(-1)
        if xs.shape != ys.shape:
            raise ValueError(
                f"trace {k}: inputs {xs.shape} and outputs {ys.shape} differ in length"
            )
        if xs.size and (xs.min() < 0 or ys.min() < 0):
            raise ValueError(f"trace {k}: symbols must be >= 0 (strip the -1 padding first)")
        data.append([(int(x), int(y)) for x, y in zip(xs, ys, strict=True)])
    return data


def learn_ioalergia(traces: Sequence[Trace], eps: float) -> Any:
    """Learn an SMM with IOAlergia (``aalpy.run_Alergia(..., automaton_type="smm", eps=eps)``).

    ``eps`` in (0, 2] is the Hoeffding test's significance (smaller = more merging).
    Raises ``ValueError`` for a bad ``eps`` or no data, ``ImportError`` with the pip
    extra to install when aalpy is missing.
    """
    if not (isinstance(eps, int | float) and 0 < eps <= 2):
        raise ValueError(f"compare.eps = {eps!r}: must be a number in (0, 2]")
    data = [t for t in to_aalpy_traces(traces) if t]
    if not data:
        raise ValueError("learn_ioalergia: no non-empty training traces")
    try:
        from aalpy.learning_algs import run_Alergia
    except ImportError as e:  # optional extra
        raise ImportError(
            "the AALpy comparison needs the optional extra: pip install 'polyflap-automata[aalpy]'"
        ) from e
    return run_Alergia(data, automaton_type="smm", eps=float(eps), print_info=False)


def smm_table(model: Any, n_outputs: int) -> tuple[TransitionTable, int]:
    """An AALpy ``StochasticMealyMachine`` as a sparse table; returns (table, initial state index).

    States are numbered in ``model.states`` order; inputs must be non-negative ints and
    outputs ints in ``0..n_outputs-1`` (as produced by ``to_aalpy_traces``).
    """
    index = {id(s): k for k, s in enumerate(model.states)}
    q, x, y, nq, p = [], [], [], [], []
    for s in model.states:
        for inp, trans in s.transitions.items():
            for dest, out, prob in trans:
                q.append(index[id(s)])
                x.append(int(inp))
                y.append(int(out))
                nq.append(index[id(dest)])
                p.append(float(prob))
    table = TransitionTable.from_rows(
        q, x, y, nq, p, n_states=len(model.states), n_outputs=int(n_outputs)
    )
    return table, index[id(model.initial_state)]


def _pad(seqs: Sequence[np.ndarray], fill: int) -> np.ndarray:
    t_max = max((len(s) for s in seqs), default=0)
    out = np.full((len(seqs), t_max), fill, dtype=np.int64)
    for i, s in enumerate(seqs):
        out[i, : len(s)] = np.asarray(s, dtype=np.int64).reshape(-1)
    return out


def smm_forward(
    model: Any, inputs: Sequence[np.ndarray], n_outputs: int
) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop forward pass of an AALpy SMM from its initial state.

    For each trace (inputs int[T_i]): ``b_0`` = point mass on the initial state,
    ``J_t(y, q') = Σ_q b_{t-1}(q) p(y, q' | q, x_t)``, ``b_t = Σ_y J_t`` (not
    renormalised: mass lost at an input a state never saw is gone for good).

    Returns (output_probs float64[N, T_max, n_outputs] = p(y_t | x_1..t) given mass,
    all-zero rows at no mass or padding; mass float64[N, T_max]).
    """
    table, q0 = smm_table(model, n_outputs)
    xs = _pad(inputs, -1)
    b0 = np.zeros((xs.shape[0], table.n_states))
    b0[:, q0] = 1.0
    out_p, _, mass = forward(table, b0, xs)
    return out_p, mass


def score_sequences(
    output_probs: np.ndarray,
    mass: np.ndarray,
    outputs: Sequence[np.ndarray],
    prob_floor: float = PROB_FLOOR,
) -> dict[str, float]:
    """Held-out scores of predictions [N, T, Y] / [N, T] against true outputs (int[T_i] each).

    accuracy = mean over steps of ``argmax output_probs == y`` (no mass: wrong);
    log_likelihood_per_step = mean ``log max(output_probs[y], prob_floor)`` (no mass: the floor);
    no_mass_fraction = fraction of steps with ``mass == 0``.
    """
    ys = _pad(outputs, -1)
    valid = ys >= 0
    n_steps = int(valid.sum())
    if n_steps == 0:
        raise ValueError("score_sequences: no held-out steps")
    has = mass > 0
    pred = np.argmax(output_probs, axis=-1)
    p_true = np.take_along_axis(output_probs, np.maximum(ys, 0)[..., None], axis=-1)[..., 0]
    p_true = np.where(has, p_true, 0.0)
    ll = np.log(np.maximum(p_true, prob_floor))
    return {
        "accuracy": float(np.sum((pred == ys) & has & valid) / n_steps),
        "log_likelihood_per_step": float(np.sum(np.where(valid, ll, 0.0)) / n_steps),
        "no_mass_fraction": float(np.sum(~has & valid) / n_steps),
        "n_steps": n_steps,
    }


def compare_aalpy(
    train: Sequence[Trace],
    held_out: Sequence[Trace],
    cfg: Any,
    *,
    n_outputs: int | None = None,
    prob_floor: float = PROB_FLOOR,
) -> dict[str, Any]:
    """Learn IOAlergia on ``train`` and score it on ``held_out`` (the issue's AALpy comparison).

    Args:
        train, held_out: one (inputs int[T], outputs int[T]) pair per push, the same
            input symbols / output-symbol indices CrySSMEx gets (no poses).
        cfg: ``experiments.config.CompareConfig`` (any object with ``.eps``).
        n_outputs: size of the output alphabet (default: ``len(mjx_polyflap.LABELS)`` = 5,
            or max symbol + 1 if larger).
        prob_floor: the log-likelihood floor (pass ``EvaluationConfig.eps`` so the row is
            scored exactly like the CrySSMEx row of ``experiments.evaluate``).

    Returns:
        {"method": "AALpy IOAlergia", "accuracy", "log_likelihood_per_step",
        "no_mass_fraction", "n_states", "seconds" (learning time), "eps", "n_steps",
        "unseen_input_fraction" (held-out steps whose input symbol training never had)}.
    """
    eps = getattr(cfg, "eps", None)
    if eps is None:
        raise ValueError("compare_aalpy: cfg needs an 'eps' field (CompareConfig.eps)")
    all_y = [np.asarray(y).reshape(-1) for _, y in (*train, *held_out)]
    top = max((int(y.max()) for y in all_y if y.size), default=0) + 1
    n_y = max(int(n_outputs) if n_outputs is not None else 5, top)
    t0 = time.perf_counter()
    model = learn_ioalergia(train, eps)
    seconds = time.perf_counter() - t0
    out_p, mass = smm_forward(model, [np.asarray(x) for x, _ in held_out], n_y)
    scores = score_sequences(out_p, mass, [np.asarray(y) for _, y in held_out], prob_floor)
    seen = {int(v) for x, _ in train for v in np.asarray(x).reshape(-1)}
    held_x = [int(v) for x, _ in held_out for v in np.asarray(x).reshape(-1)]
    unseen = float(np.mean([v not in seen for v in held_x])) if held_x else math.nan
    result = {
        "method": "AALpy IOAlergia",
        "accuracy": scores["accuracy"],
        "log_likelihood_per_step": scores["log_likelihood_per_step"],
        "no_mass_fraction": scores["no_mass_fraction"],
        "n_states": len(model.states),
        "seconds": seconds,
        "eps": float(eps),
        "n_steps": scores["n_steps"],
        "unseen_input_fraction": unseen,
    }
    assert math.isfinite(result["log_likelihood_per_step"])
    return result


def compare_run(run_dir: str | Path, eps: float = 0.05) -> dict[str, Any]:
    """The AALpy row for an existing run directory: its dataset, its stored split, its floor.

    Reads ``config.json``, ``dataset.npz`` and ``events.json`` (train / held_out push indices);
    returns the ``compare_aalpy`` dict.
    """
    import json

    import mjx_polyflap as mp
    from experiments.config import CompareConfig, config_from_dict
    from experiments.evaluate import sequences_from_dataset

    run = Path(run_dir)
    for name in ("config.json", "dataset.npz", "events.json"):
        if not (run / name).is_file():
            raise ValueError(f"RUN_DIR {run}: no {name} (run `python -m experiments CONFIG` first)")
    config = config_from_dict(
        json.loads((run / "config.json").read_text()), str(run / "config.json")
    )
    dataset = mp.load_dataset(run / "dataset.npz")
    split = json.loads((run / "events.json").read_text())
    train = sequences_from_dataset(dataset, config.events, split["train"])
    held = sequences_from_dataset(dataset, config.events, split["held_out"])
    cfg = CompareConfig(aalpy=True, eps=eps)
    return compare_aalpy(
        train.pairs(), held.pairs(), cfg, n_outputs=len(mp.LABELS), prob_floor=config.evaluation.eps
    )


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m experiments.compare RUN_DIR [--eps E]``: the AALpy row beside the run's table."""
    import argparse
    import json

    ap = argparse.ArgumentParser(
        prog="python -m experiments.compare",
        description="Learn AALpy IOAlergia on a run's training pushes and score it on its held-out pushes.",
    )
    ap.add_argument("run_dir", help="a run directory of python -m experiments")
    ap.add_argument("--eps", type=float, default=0.05, help="IOAlergia's Hoeffding eps, in (0, 2]")
    args = ap.parse_args(argv)
    try:
        row = compare_run(args.run_dir, args.eps)
    except ValueError as e:
        ap.exit(2, f"error: {e}\n")
    rows = [row]
    ev = Path(args.run_dir) / "evaluation.json"
    if ev.is_file():
        rows = [r for r in json.loads(ev.read_text())["rows"] if r.get("method") != row["method"]]
        rows.append(row)
    print("| method | accuracy | log-lik/step | no-mass | states | seconds |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['method']} | {r['accuracy']:.3f} | {r['log_likelihood_per_step']:.3f} | "
            f"{r['no_mass_fraction']:.3f} | {r.get('n_states', '')} | {r.get('seconds', 0.0):.2f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
