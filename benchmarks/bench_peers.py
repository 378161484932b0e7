"""Each peer's fit + predict on one fold: learning time, prediction time, size, compiled programs.

    python benchmarks/bench_peers.py CONFIG DATASET.npz [--set compare.key=value ...]
        [--peers ioalergia lstm gru] [--test-fraction 0.2] [--seed 0]

The fold is a seeded random split of the dataset's pushes (``--test-fraction`` held out), built
by the pipeline's own ``fold_data``; the peers are built from the config's ``[compare]`` by the
registry and run through the protocol exactly as ``experiments.peers.peer_predictions`` does
(the same inner split). Printed per peer: fit and predict wall seconds (and the process's CPU
seconds: on a shared machine the wall time is the CPU time stretched by the load), its size, the accuracy of a
few modes, and the number of compiled recurrent programs after it (a second fold of the same
shape compiles none: ``--folds 2``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import mjx_polyflap as mp
from experiments.config import load_config
from experiments.evaluate import (
    MODE_FORECAST,
    MODE_ONE_STEP,
    MODE_OUTCOME,
    fold_scores,
    inner_fold,
    selection_split,
)
from experiments.peers import ENCODINGS, PEERS
from experiments.pipeline import fold_data


def _compiled() -> int:
    try:
        from experiments.peers import network
    except ImportError:
        return 0
    return sum(
        f._cache_size() for f in (network._epoch_jit, network._mean_nll_jit, network._probs_jit)
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("dataset")
    ap.add_argument("--set", action="append", default=[], dest="overrides")
    ap.add_argument("--peers", nargs="+", default=None, help="registry keys (default: [compare]'s)")
    ap.add_argument("--test-fraction", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--folds", type=int, default=1, help="folds of the same split sizes to run")
    args = ap.parse_args()
    config = load_config(args.config, args.overrides)
    cfg, ev = config.compare, config.evaluation
    if cfg is None:
        raise SystemExit(f"{args.config}: no [compare] table")
    ds = mp.load_dataset(args.dataset)
    n = len(ds.actions)
    for fold in range(args.folds):
        perm = np.random.default_rng([args.seed, fold]).permutation(n)
        n_test = round(args.test_fraction * n)
        t0 = time.perf_counter()
        fd, _ = fold_data(ds, config, np.sort(perm[n_test:]), np.sort(perm[:n_test]))
        steps = sum(len(x) for x in fd.train.inputs)
        print(
            f"fold {fold}: {len(fd.train)} training pushes ({steps} steps), {len(fd.test)} test; "
            f"fold_data {time.perf_counter() - t0:.1f} s",
            flush=True,
        )
        inner = inner_fold(fd, *selection_split(len(fd.train), cfg.selection_fraction, ev.seed))
        for key in args.peers or cfg.peer_keys:
            peer = PEERS[key].build(cfg)
            t0, c0 = time.perf_counter(), time.process_time()
            fitted = peer.fit(fd, inner=inner, seed=ev.seed)
            t_fit = time.perf_counter() - t0
            preds = fitted.predict(
                fd, horizons=ev.horizons, filter_outputs=ev.filter_outputs, backoff=ev.backoff
            )
            t_all, cpu = time.perf_counter() - t0, time.process_time() - c0
            by = {(s.mode, s.horizon): s for s in fold_scores(preds)}
            acc = ", ".join(
                f"{m}{'' if h is None else f' h={h}'} {by[(m, h)].accuracy:.3f}"
                for m, h in ((MODE_ONE_STEP, None), (MODE_FORECAST, 10), (MODE_OUTCOME, None))
                if (m, h) in by
            )
            d = dict(preds[0].details)
            extra = f", epochs {d['epochs']:g}" if "epochs" in d else ""
            chosen = sorted(
                {(dict(p.details)["encoding"], dict(p.details)["eps"]) for p in preds}
                if "eps" in d
                else ()
            )
            if chosen:  # IOAlergia: the (encoding, eps) settings the inner split chose
                extra += ", chosen " + " ".join(f"{ENCODINGS[int(e)]}/{x:g}" for e, x in chosen)
            print(
                f"  {PEERS.label(key)}: fit {t_fit:.1f} s, fit + predict {t_all:.1f} s "
                f"(CPU {cpu:.1f} s), "
                f"learn_seconds {fitted.learn_seconds:.1f}, size {fitted.size}{extra}; {acc}; "
                f"compiled programs {_compiled()}",
                flush=True,
            )


if __name__ == "__main__":
    main()
