"""Benchmark: compiled cryssmex_jax.extract on the robot's events and on synthetic ones, against
the vectorised NumPy reference (tests/reference/cryssmex_np.py).

Cases, each in its own subprocess (so peak RSS is per case):

* ``paper``: the training pushes of fold 0 of configs/paper.toml (5-fold split of the 88 kept
  pushes: 3,450 events, D = 11, z-scored on them), simulated with the native MuJoCo backend and
  cached in ``benchmarks/out/events_paper.npz``;
* ``full_grid``: the same for configs/full_grid.toml (fold 0 of all 3,294 grid pushes:
  ~165k events a fold), cached in ``benchmarks/out/events_full_grid.npz``;
* synthetic: a random 20-state, 4-output Mealy machine with |X| inputs, states as noisy clusters
  in R^D, sequences of 50 steps (``--events``, ``--grid DxX``).

Per case: ``extract`` cold, then ``--repeats`` warm runs in one process (steady: their median;
compile s = cold - steady), then one more run profiled per compiled unit (time inside each
jitted call, blocked until ready); the reference its first call and ``--repeats`` more in its
own process (up to ``--ref-max`` events; beyond, its s/iteration is extrapolated linearly in the
event count). ``--race`` adds both in one process, taking turns of two back-to-back runs each:
the median of the per-pair ratios of the steady (second) runs, the figure to trust on a machine
whose speed drifts, and of the first runs, which follow the other implementation's turn.
The compile caches (``experiments._jax_cache``: JAX's persistent cache and cryssmex_jax's module
cache of serialized executables) are measured on the paper case: two fresh processes on one
empty cache directory; each one's first extraction minus the warm one is its compile time, split
by JAX's own stage timings (trace, lower, XLA compile or cache retrieval) and the module cache's
load time. ``--second-process`` runs only that (on ``--cases`` if given). ``--library`` measures
the same two fresh processes as a library user runs them: no cache call, the caches on by
default (``POLYFLAP_JAX_CACHE`` pointing at the empty directory), on every case.

    .venv/bin/python benchmarks/bench_cryssmex.py                # everything (tens of minutes)
    .venv/bin/python benchmarks/bench_cryssmex.py --quick        # paper + 10^4 synthetic
    .venv/bin/python benchmarks/bench_cryssmex.py --cases paper  # the robot's events only
    .venv/bin/python benchmarks/bench_cryssmex.py --second-process  # the compile caches only
    # 10^6 synthetic events against the reference run in full, raced in one process, and a
    # library user's first call (add --other-core-busy for the ratio beside other work):
    .venv/bin/python benchmarks/bench_cryssmex.py --cases synthetic --events 1000000 \
        --grid 6x10 --ref-max 1000000 --library --race --repeats 7
    # every row of the benchmark table (docs/benchmarks.md), one run:
    .venv/bin/python benchmarks/bench_cryssmex.py --table --dataset runs/full_grid_final/dataset.npz
    # the full grid's fold 0 from an already simulated dataset, first 8 iterations only:
    .venv/bin/python benchmarks/bench_cryssmex.py --cases full_grid \
        --dataset runs/full_grid/dataset.npz --max-iterations 8

The robot cases extract with their config's ``[extract]``, the reference with the same
settings.

Writes ``benchmarks/out/bench_cryssmex.json`` (stamped with commit, machine and load, for
``python -m experiments results --benchmarks``) and prints markdown tables.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import hashlib
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
OUT = os.path.join(HERE, "out")
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))  # the reference package
sys.path.insert(0, os.path.join(ROOT, "tests", "cryssmex_jax"))  # _cx_util (ground truth)


def _robot_events(name: str, fold: int = 0):
    """(s, x, y, sn) of fold ``fold``'s training pushes of configs/NAME.toml (the events one fold
    extraction of ``python -m experiments`` sees, z-scored on them), simulated natively, cached."""
    import numpy as np

    import mjx_polyflap as mp
    from experiments.config import config_hash, load_config

    cfg = load_config(os.path.join(ROOT, "configs", f"{name}.toml"))
    # The cache is keyed by what the events are made of (a config edit, e.g. a new state, must
    # not reuse the old events).
    parts = [config_hash(c) for c in (cfg.sim_config(), cfg.events, cfg.evaluation)]
    key = hashlib.sha256(f"{parts} fold {fold}".encode()).hexdigest()[:12]
    path = os.path.join(OUT, f"events_{name}_{key}.npz")
    if not os.path.exists(path):
        from experiments.evaluate import fold_data, kfold_split

        dataset = os.environ.get("BENCH_CX_DATASET", "") if name == "full_grid" else ""
        if dataset:  # the full grid's already simulated dataset.npz (--dataset)
            ds = mp.load_dataset(dataset)
            if ds.config != cfg.sim_config():
                raise SystemExit(f"--dataset {dataset}: simulated with another config")
        else:
            sim = cfg.sim_config()
            native = dataclasses.replace(sim.simulation, backend="mujoco")
            ds = mp.simulate(dataclasses.replace(sim, simulation=native))
        n = len(ds.actions)
        held = kfold_split(n, cfg.evaluation.folds, cfg.evaluation.seed)[fold]
        fd, _ = fold_data(ds, cfg, np.setdiff1d(np.arange(n), held), held)
        seq = fd.train
        os.makedirs(OUT, exist_ok=True)
        np.savez(
            path,
            state=np.concatenate([a[:-1] for a in seq.states]),
            next_state=np.concatenate([a[1:] for a in seq.states]),
            input=np.concatenate(seq.inputs),
            output=np.concatenate(seq.outputs),
        )
    d = np.load(path)
    return d["state"], d["input"], d["output"], d["next_state"]


def _synthetic_events(n_events: int, dim: int, n_inputs: int, seed: int = 0):
    import numpy as np
    from _cx_util import GroundTruth, random_centers, sample

    rng = np.random.default_rng(seed)
    n_q, n_y = 20, 4
    delta = rng.integers(0, n_q, size=(n_q, n_inputs))
    lam = rng.integers(0, n_y, size=(n_q, n_inputs))
    centers = random_centers(rng, n_q, dim, 0.08 if dim == 2 else 0.3)
    gt = GroundTruth(delta, lam, centers, 0.3 / (12 * np.sqrt(dim)))
    length = 50
    states, inputs, outputs, _ = sample(gt, rng, -(-n_events // length), length)
    s = np.concatenate([a[:-1] for a in states])[:n_events]
    sn = np.concatenate([a[1:] for a in states])[:n_events]
    x = np.concatenate(inputs)[:n_events]
    y = np.concatenate(outputs)[:n_events]
    return s, x, y, sn


def _events(case: str):
    if case in ("paper", "full_grid"):
        return _robot_events(case)
    n, d, nx = (int(v) for v in case.split("x"))
    return _synthetic_events(n, d, nx)


def _profiled():
    """Wrap the compiled units of cryssmex_jax._extract to time each call (blocked until ready)."""
    import jax

    from cryssmex_jax import _extract as E

    seconds, calls = collections.defaultdict(float), collections.Counter()

    def wrap(name, f):
        def g(*a, **k):
            t = time.perf_counter()
            r = jax.block_until_ready(f(*a, **k))
            seconds[name] += time.perf_counter() - t
            calls[name] += 1
            return r

        return g

    for name in UNITS:
        setattr(E, name, wrap(name, getattr(E, name)))
    return seconds, calls


UNITS = ("_split", "_count", "_equivalence", "_merge", "_host_analysis")


def _print_profile(profile: dict, total: float, iterations: int) -> None:
    """Markdown table of one profiled run: calls, seconds, ms per call, s per iteration and
    share of the run for each compiled unit (``_host_analysis`` is the host copy of an analysis), the
    rest of the loop (host: candidate lists, hashing, dispatch) as ``host``."""
    print("| unit | calls | s | ms/call | s/iteration | share |")
    print("|---|---|---|---|---|---|")
    rest = total - sum(s for _, s in profile.values())
    rows = [(u.strip("_"), *profile[u]) for u in UNITS if u in profile] + [("host", 0, rest)]
    for name, n, s in rows:
        per = f"{1000 * s / n:.1f}" if n else "-"
        print(
            f"| {name} | {n or '-'} | {s:.2f} | {per} | {s / max(iterations, 1):.3f} | "
            f"{100 * s / max(total, 1e-9):.0f} % |"
        )
    print(f"| total | | {total:.2f} | | {total / max(iterations, 1):.3f} | 100 % |")


def _extract_config(case: str):
    """ExtractConfig of a case: the defaults; the robot cases take their config's [extract],
    and ``--max-iterations`` caps any case (long runs)."""
    import cryssmex_jax as cx

    cfg = cx.ExtractConfig()
    if case in ("paper", "full_grid"):
        from experiments.config import load_config

        cfg = load_config(os.path.join(ROOT, "configs", f"{case}.toml")).extract
    cap = int(os.environ.get("BENCH_CX_MAX_ITERATIONS", "0"))
    return dataclasses.replace(cfg, max_iterations=cap) if cap else cfg


def _repeats() -> int:
    """Steady runs per implementation and case (``--repeats``, passed to the workers)."""
    return max(1, int(os.environ.get("BENCH_CX_REPEATS", "3")))


def _timed(fn, n: int) -> tuple[list[float], object]:
    """(the seconds of ``n`` calls of ``fn``, the last call's result)."""
    runs, result = [], None
    for _ in range(n):
        t0 = time.perf_counter()
        result = fn()
        runs.append(time.perf_counter() - t0)
    return runs, result


def _worker(impl: str, case: str, cache_dir: str) -> dict:
    import numpy as np

    s, x, y, sn = _events(case)
    out = {"impl": impl, "case": case, "n_events": len(x), "dim": int(s.shape[1])}
    out["n_inputs"] = len(set(x.tolist()))
    if impl == "library":  # the default caches, directed at the empty directory by the switch
        from cryssmex_jax.cache import ENV as CACHE_ENV

        os.environ[CACHE_ENV] = cache_dir
    if impl == "race":
        return _race(out, case, s, x, y, sn)
    if impl in ("compiled", "cache", "library"):
        events_seen = collections.Counter()
        stage_seconds = collections.defaultdict(float)
        if impl in ("cache", "library"):
            from jax import monitoring

            def listen(name, **kw):
                if name.startswith("/jax/compilation_cache/cache_"):
                    events_seen[name.rsplit("/", 1)[1]] += 1

            def listen_duration(name, seconds, **kw):
                # JAX's own timings of each program's tracing, lowering and XLA compile (or
                # persistent-cache retrieval): the compile wall split by stage.
                stage = _STAGES.get(name)
                if stage is not None:
                    stage_seconds[stage] += seconds

            monitoring.register_event_listener(listen)
            monitoring.register_event_duration_secs_listener(listen_duration)
        if impl == "cache":
            from experiments._jax_cache import enable_compilation_cache

            enable_compilation_cache(cache_dir)
        import cryssmex_jax as cx
        from cryssmex_jax import _compiled
        from cryssmex_jax._extract import compiled_functions

        if impl == "compiled":  # no cache at all: every unit traced, lowered and compiled
            _compiled.set_cache_dir(None)
        events = cx.Events(s, x, y, sn)
        cfg = _extract_config(case)
        t0 = time.perf_counter()
        r_cold = cx.extract(events, cfg)
        cold = time.perf_counter() - t0
        out["cache_events"] = dict(events_seen)  # persistent-cache hits / misses of the cold run
        out["stage_seconds"] = {k: round(v, 3) for k, v in stage_seconds.items()}
        # cryssmex_jax's module cache (serialized executables) in the cold run.
        out["module_cache"] = {
            k: round(v, 3) if isinstance(v, float) else v
            for k, v in _compiled.cache_stats().items()
        }
        out["programs"] = sum(f._cache_size() for f in compiled_functions().values())
        # Steady: the median of REPEATS unprofiled warm runs (the profile's blocking after every
        # unit would slow the run it times), then one profiled run for the breakdown.
        runs, _ = _timed(lambda: cx.extract(events, cfg), _repeats())
        warm = statistics.median(runs)
        seconds, calls = _profiled()  # the profiled warm run (cache runs too: --table)
        _compiled.profile_programs(True)  # run s per program, in the profiled run
        t0 = time.perf_counter()
        r = cx.extract(events, cfg)
        out["profiled_seconds"] = time.perf_counter() - t0
        _compiled.profile_programs(False)
        # Every program of the module-cache path: made (loaded / compiled) in the cold run, run
        # s / calls in the warm run (empty for "compiled": the module cache is off there).
        out["program_log"] = [
            {k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}
            for row in _compiled.program_log()
        ]
        if os.environ.get("BENCH_CX_MACHINE_OUT"):  # the machine, to compare trees bit for bit
            with open(os.environ["BENCH_CX_MACHINE_OUT"] + f".{impl}.json", "w") as f:
                f.write(r.machine.to_json())
            with open(os.environ["BENCH_CX_MACHINE_OUT"] + f".{impl}.history.json", "w") as f:
                json.dump([dataclasses.astuple(h)[:-1] for h in r.history], f)
        out.update(
            seconds=warm,
            warm_runs=[round(t, 4) for t in runs],
            cold_seconds=cold,
            compile_seconds=max(cold - warm, 0.0),
            iterations=r.iterations,
            n_states=r.machine.n_states,
            stop_reason=r.stop_reason,
            n_noise=r.history[-1].n_noise,
            profile={k: [calls[k], round(seconds[k], 4)] for k in seconds},
            # Per iteration: (iteration, |Q|, candidate tries, seconds) of both runs; the cold
            # run's seconds include that iteration's compiles.
            history_cold=[
                (h.iteration, h.n_states, h.tries, round(h.seconds, 3)) for h in r_cold.history
            ],
            history_warm=[
                (h.iteration, h.n_states, h.tries, round(h.seconds, 3)) for h in r.history
            ],
        )
    else:
        from reference import cryssmex_np as ref

        # float32 vectors, as cx.Events stores them (the reference rounds float64 input too).
        s, sn = s.astype(np.float32), sn.astype(np.float32)
        cfg = _extract_config(case)
        # The first call, then REPEATS more: steady is their median, as the compiled run's.
        runs, (_, a, reason, hist) = _timed(
            lambda: ref.extract_with(cfg, s, x, y, sn), 1 + _repeats()
        )
        out.update(
            seconds=statistics.median(runs[1:]),
            first_seconds=runs[0],
            warm_runs=[round(t, 4) for t in runs[1:]],
            iterations=len(hist) - 1,
            n_states=a["n_states"],
            stop_reason=reason,
        )
    out["seconds_per_iteration"] = out["seconds"] / max(out["iterations"], 1)
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


_STAGES = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "xla",
}


def _run(impl, case, timeout, cache_dir=""):
    cmd = [sys.executable, __file__, "--worker", impl, case, cache_dir or "-"]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return {"impl": impl, "case": case, "error": f"timeout {timeout}s"}
    if p.returncode != 0:
        return {"impl": impl, "case": case, "error": p.stderr[-800:]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def _race(out: dict, case: str, s, x, y, sn) -> dict:
    """Both implementations in one process, in pairs of turns after one run of each: in a turn
    an implementation runs twice back to back. The second run of a turn is its steady time (the
    process's memory already laid out for it, as in a run of its own); the first follows the
    other implementation's turn. On a machine whose speed drifts (shared cores) each pair runs
    under the same conditions, so the median of the per-pair ratios is the robust figure:
    ``ratio`` of the steady runs, ``ratio_after_other`` of the first runs."""
    import numpy as np
    from reference import cryssmex_np as ref

    import cryssmex_jax as cx
    from cryssmex_jax import _compiled

    _compiled.set_cache_dir(None)
    cfg = _extract_config(case)
    events = cx.Events(s, x, y, sn)
    s32, sn32 = s.astype(np.float32), sn.astype(np.float32)
    runs = {
        "compiled": lambda: cx.extract(events, cfg),
        "reference": lambda: ref.extract_with(cfg, s32, x, y, sn32),
    }
    last = {name: f() for name, f in runs.items()}
    first = {name: [] for name in runs}
    steady = {name: [] for name in runs}
    for _ in range(_repeats()):
        for name, f in runs.items():
            (a, b), last[name] = _timed(f, 2)
            first[name].append(a)
            steady[name].append(b)

    def ratios(t):
        return [b / c for c, b in zip(t["compiled"], t["reference"], strict=True)]

    r, (_, a, _, _) = last["compiled"], last["reference"]
    steady_ratios = ratios(steady)
    out.update(
        compiled_seconds=statistics.median(steady["compiled"]),
        reference_seconds=statistics.median(steady["reference"]),
        ratio=statistics.median(steady_ratios),
        ratio_min=min(steady_ratios),
        ratio_max=max(steady_ratios),
        compiled_runs=[round(t, 4) for t in steady["compiled"]],
        reference_runs=[round(t, 4) for t in steady["reference"]],
        compiled_after_other_seconds=statistics.median(first["compiled"]),
        reference_after_other_seconds=statistics.median(first["reference"]),
        ratio_after_other=statistics.median(ratios(first)),
        compiled_after_other_runs=[round(t, 4) for t in first["compiled"]],
        reference_after_other_runs=[round(t, 4) for t in first["reference"]],
        iterations=r.iterations,
        n_states=r.machine.n_states,
        reference_n_states=int(a["n_states"]),
    )
    return out


def _second_process(case: str, timeout: float, impl: str = "cache") -> list[dict]:
    """Two fresh processes extracting ``case`` on one empty cache directory (JAX's persistent
    cache + cryssmex_jax's module cache: turned on by ``experiments._jax_cache`` for ``cache``,
    by default for ``library``)."""
    out = []
    with tempfile.TemporaryDirectory() as cache_dir:
        for process in ("first", "second"):
            r = _run(impl, case, timeout, cache_dir)
            r["process"] = process
            out.append(r)
            print(json.dumps(r), file=sys.stderr, flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--cases", nargs="+", default=["paper", "full_grid", "synthetic"])
    ap.add_argument("--events", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    ap.add_argument("--grid", nargs="+", default=["6x10", "100x1000"], help="DxX pairs")
    ap.add_argument("--ref-max", type=int, default=200_000, help="largest event count for the ref")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per worker")
    ap.add_argument("--out", default=os.path.join(OUT, "bench_cryssmex.json"))
    ap.add_argument(
        "--quick",
        action="store_true",
        help="paper events + 10^4 synthetic events at both grid points (a few minutes)",
    )
    ap.add_argument(
        "--max-iterations", type=int, default=0, help="cap every extraction (0: the case's own)"
    )
    ap.add_argument(
        "--dataset", default="", help="full_grid: read this simulated dataset.npz, do not simulate"
    )
    ap.add_argument(
        "--second-process",
        action="store_true",
        help="only the cache case: two fresh processes on one empty cache directory per case "
        "(default case: paper); compile s of each process's first extraction, by stage",
    )
    ap.add_argument(
        "--table",
        action="store_true",
        help="every row of the benchmark table (docs/benchmarks.md) in one run: the paper events and the full grid's "
        "fold 0 (--dataset) each in two fresh processes on one empty cache directory (cold, "
        "warm, second process), 10^4 / 10^5 / 10^6 synthetic events at both grid points, the "
        "10^6 x 50 long case (bench_cryssmex_long.py); profiles of every warm run",
    )
    ap.add_argument(
        "--library",
        action="store_true",
        help="also, per case: two fresh processes using the library alone (caches on by default)",
    )
    ap.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="steady runs per implementation (the median is reported; the reference's first "
        "call is reported on its own)",
    )
    ap.add_argument(
        "--race",
        action="store_true",
        help="also, per case: both implementations in one process taking turns (two runs "
        "each), the median of the per-pair ratios (robust to a machine whose speed drifts)",
    )
    ap.add_argument(
        "--other-core-busy",
        action="store_true",
        help="keep one core busy (a spinning subprocess) while measuring: the ratio beside "
        "other work",
    )
    ap.add_argument("--worker", nargs=3, metavar=("IMPL", "CASE", "CACHE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if not args.worker:
        os.environ["BENCH_CX_REPEATS"] = str(args.repeats)  # to the workers
    if args.quick:
        args.cases, args.events = ["paper", "synthetic"], [10_000]
    if args.max_iterations:
        os.environ["BENCH_CX_MAX_ITERATIONS"] = str(args.max_iterations)  # to the workers
    if args.dataset:
        os.environ["BENCH_CX_DATASET"] = os.path.abspath(args.dataset)
    if args.worker:
        impl, case, cache = args.worker
        print(json.dumps(_worker(impl, case, cache)))
        return

    from experiments.provenance import provenance

    start = provenance(devices=False)  # before anything is measured (the load of other work)
    if args.other_core_busy:
        spin = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            _main(args, start)
        finally:
            spin.kill()
        return
    _main(args, start)


def _meta(args) -> dict:
    """The invocation's facts beside the stamp: cores, load at the end, arguments, and whether
    another core was kept busy."""
    return {
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "argv": sys.argv[1:],
        "other_core_busy": bool(args.other_core_busy),
    }


def _main(args, start: dict) -> None:
    """Every measurement of one invocation (``main`` after argument parsing)."""
    from experiments.provenance import benchmark_stamp

    if args.table:
        _table(args, start)
        return

    cases = [c for c in args.cases if c != "synthetic"]
    if "synthetic" in args.cases:
        for g in args.grid:
            d, nx = g.split("x")
            cases += [f"{n}x{d}x{nx}" for n in sorted(args.events)]
    rows, cache_rows, race_rows = [], [], []
    ref_rate: dict[str, float] = {}
    if args.second_process:
        cache_cases = cases if "--cases" in sys.argv else ["paper"]
        cache_rows = [r for case in cache_cases for r in _second_process(case, args.timeout)]
        cases = []
    for case in cases:
        comp = _run("compiled", case, args.timeout)
        family = case.split("x", 1)[1] if "x" in case else case
        if "error" in comp:  # no event count to race or to extrapolate from: an error row
            ref = {"error": "not run (the compiled run failed)"}
        else:
            ref = _reference(case, family, comp["n_events"], args, ref_rate)
        row = _row(comp, ref)
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
        if case == "paper":
            cache_rows += _second_process(case, args.timeout)
        if args.library and "error" not in comp:
            cache_rows += _second_process(case, args.timeout, impl="library")
        if args.race and "error" not in comp:
            race_rows.append(_run("race", case, args.timeout))
            print(json.dumps(race_rows[-1]), file=sys.stderr, flush=True)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    meta = _meta(args)
    stamp = benchmark_stamp(start)
    with open(args.out, "w") as f:
        out = {"stamp": stamp, "meta": meta, "rows": rows, "cache": cache_rows}
        json.dump({**out, "race": race_rows} if race_rows else out, f, indent=1)
    _print_tables(rows, cache_rows)
    for r in race_rows:
        if "error" in r:
            print(f"\nrace {r['case']}: error {r['error'][-200:]!r}")
            continue
        print(
            f"\nrace {r['case']} (one process, {len(r['compiled_runs'])} pairs of turns): "
            f"steady: compiled {r['compiled_seconds']:.3f} s, reference "
            f"{r['reference_seconds']:.3f} s, ratio {r['ratio']:.2f}x (pairs "
            f"{r['ratio_min']:.2f}-{r['ratio_max']:.2f}x); after the other's turn: compiled "
            f"{r['compiled_after_other_seconds']:.3f} s, reference "
            f"{r['reference_after_other_seconds']:.3f} s, ratio {r['ratio_after_other']:.2f}x"
        )


def _table(args, start: dict) -> None:
    """``--table``: the benchmark table's rows in one run (see ``--help``); ``start``: the provenance
    taken before it measured."""
    from experiments.provenance import benchmark_stamp

    t_start = time.perf_counter()
    rows, cache_rows = [], []
    for case in ("paper", "full_grid"):
        if case == "full_grid" and not args.dataset:
            print("full_grid: skipped (no --dataset)", file=sys.stderr)
            continue
        pair = _second_process(case, args.timeout)
        cache_rows += pair
        first = pair[0]
        ref = {"error": "not run"}
        # The paper only: the full grid's reference would take minutes of the 25-minute budget
        # (~15 s an iteration at 88 states); the race against it runs on the synthetic rows.
        if case == "paper" and "error" not in first:
            ref = _run("reference", case, args.timeout)
        rows.append(_row(first, ref))
    ref_rate: dict[str, float] = {}
    for g in args.grid:
        d, nx = g.split("x")
        for n in sorted(args.events):
            case = f"{n}x{d}x{nx}"
            comp = _run("compiled", case, args.timeout)
            rows.append(_row(comp, _reference(case, g, n, args, ref_rate)))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    long_case = _long_case(args.timeout)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    meta = _meta(args)
    meta["seconds"] = round(time.perf_counter() - t_start, 1)
    out = {"stamp": benchmark_stamp(start), "meta": meta, "rows": rows, "cache": cache_rows}
    with open(args.out, "w") as f:
        json.dump({**out, "long": long_case}, f, indent=1)
    _print_tables(rows, cache_rows)
    if "error" in long_case:
        print(f"\n10^6 x 50 long case: error {long_case['error'][-200:]!r}")
    else:
        w, c = long_case["warm"], long_case["cold"]
        print(
            f"\n10^6 x 50 long case (bench_cryssmex_long.py): warm {w['seconds']:.1f} s for "
            f"{w['iterations']} iterations ({w['seconds'] / max(w['iterations'], 1):.2f} "
            f"s/iteration), cold {c['seconds']:.1f} s; profile of the warm run:\n"
        )
        _print_profile(long_case["profile"], w["seconds"], w["iterations"])
    print(f"\n(one run, {meta['seconds']:.0f} s, load average at the end {meta['load_average']})")


def _reference(case: str, family: str, n: int, args, ref_rate: dict[str, float]) -> dict:
    """The reference's run of ``case`` (``n`` events) up to ``--ref-max`` events, recording its
    seconds per iteration and event in ``ref_rate[family]``; beyond, that rate extrapolated
    linearly in the event count from the largest measured case of the family."""
    if n <= args.ref_max:
        ref = _run("reference", case, args.timeout)
        if "error" not in ref:
            ref_rate[family] = ref["seconds_per_iteration"] / n
            ref["extrapolated"] = False
        return ref
    if family in ref_rate:
        return {"seconds_per_iteration": ref_rate[family] * n, "extrapolated": True}
    return {"error": "not run"}


def _row(comp: dict, ref: dict) -> dict:
    row = {"compiled": comp, "reference": ref}
    if "error" not in comp and "seconds_per_iteration" in ref:
        row["speedup_per_iteration"] = ref["seconds_per_iteration"] / max(
            comp["seconds_per_iteration"], 1e-9
        )
    return row


def _long_case(timeout: float) -> dict:
    """bench_cryssmex_long.py in a subprocess (its last line is JSON)."""
    env = dict(os.environ, POLYFLAP_JAX_CACHE="off")
    cmd = [sys.executable, os.path.join(HERE, "bench_cryssmex_long.py")]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"error": f"timeout {timeout}s"}
    if p.returncode != 0:
        return {"error": p.stderr[-800:]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def _print_programs(cache_rows) -> None:
    """The program table: per fresh process of the
    cache runs, every program of the module-cache path with its unit, static arguments (the key
    capacities), argument shapes, how it was made and the seconds to lower, compile, load and
    run (the warm run's calls), then the totals per unit."""
    for r in cache_rows:
        log = r.get("program_log")
        if "error" in r or not log:
            continue
        print(f"\nPrograms, {r['case']}, {r['process']} process ({len(log)} programs):\n")
        print(
            "| # | unit | static (capacities) | shapes | made | lower s | XLA s | load s | "
            "run s (calls) |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        for i, p in enumerate(log):
            static = ", ".join(f"{k}={v}" for k, v in p["static"].items()) or "-"
            shapes = " ".join("x".join(map(str, t)) for t in p["shapes"])
            print(
                f"| {i} | {p['unit']} | {static} | {shapes} | {p['made']} | "
                f"{p['lower_s']:.2f} | {p['compile_s']:.2f} | {p['load_s']:.3f} | "
                f"{p['run_s']:.3f} ({p['calls']}) |"
            )
        print("\n| unit | programs | lower s | XLA s | load s | run s (calls) |")
        print("|---|---|---|---|---|---|")
        units = sorted({p["unit"] for p in log})
        for u in [*units, None]:
            ps = [p for p in log if u is None or p["unit"] == u]
            tot = {k: sum(p[k] for p in ps) for k in ("lower_s", "compile_s", "load_s", "run_s")}
            print(
                f"| {u or 'all'} | {len(ps)} | {tot['lower_s']:.2f} | {tot['compile_s']:.2f} | "
                f"{tot['load_s']:.2f} | {tot['run_s']:.2f} ({sum(p['calls'] for p in ps)}) |"
            )


def _print_tables(rows, cache_rows) -> None:
    print(
        "| case | events | D | |X| | iters | states | stop | warm s | s/iter | compile s | "
        "peak RSS MB | reference s/iter | speedup |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        c, r = row["compiled"], row["reference"]
        if "error" in c:
            print(f"| {c['case']} | error: {c['error'][-80:]!r} |")
            continue
        rs = r.get("seconds_per_iteration")
        rs_txt = (
            "-"
            if rs is None
            else (f"~{rs:.3g} (extrap.)" if r.get("extrapolated") else f"{rs:.3g}")
        )
        sp = row.get("speedup_per_iteration")
        print(
            f"| {c['case']} | {c['n_events']} | {c['dim']} | {c['n_inputs']} | {c['iterations']} | "
            f"{c['n_states']} | {c['stop_reason']} | {c['seconds']:.3g} | "
            f"{c['seconds_per_iteration']:.3g} | {c['compile_seconds']:.3g} | "
            f"{c['peak_rss_mb']:.0f} | {rs_txt} | {'-' if sp is None else f'{sp:.3g}x'} |"
        )
    print("\nProfile of the warm runs (calls, seconds inside each compiled unit):\n")
    print("| case | warm s | " + " | ".join(u.strip("_") for u in UNITS) + " |")
    print("|---|---|" + "---|" * len(UNITS))
    for row in rows:
        c = row["compiled"]
        if "error" in c:
            continue
        prof = c.get("profile", {})
        cells = [f"{prof[u][0]} / {prof[u][1]:.3g} s" if u in prof else "-" for u in UNITS]
        print(f"| {c['case']} | {c['seconds']:.3g} | " + " | ".join(cells) + " |")
    for row in rows:
        c = row["compiled"]
        if "error" in c or not c.get("profile"):
            continue
        print(f"\nWhere the warm time goes, {c['case']} ({c['iterations']} iterations):\n")
        _print_profile(c["profile"], c["seconds"], c["iterations"])
    if cache_rows:
        print("\nCompile caches (two fresh processes per case, one empty cache directory):\n")
        print(
            "| case | process | first extraction s | warm s | compile s | trace s | lower s | "
            "XLA s | JAX cache hits / misses | module entries loaded / compiled (load s) |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        for r in cache_rows:
            if "error" in r:
                print(f"| {r['case']} | {r['impl']} {r['process']} | error |")
                continue
            ev, st, mc = r.get("cache_events", {}), r["stage_seconds"], r["module_cache"]
            print(
                f"| {r['case']} | {r['impl']} {r['process']} | {r['cold_seconds']:.3g} | "
                f"{r['seconds']:.3g} | "
                f"{r['compile_seconds']:.3g} | {st.get('trace', 0):.3g} | "
                f"{st.get('lower', 0):.3g} | {st.get('xla', 0):.3g} | "
                f"{ev.get('cache_hits', 0)} / {ev.get('cache_misses', 0)} | "
                f"{mc['hits']} / {mc['misses']} ({mc['load_s']:.3g}) |"
            )
        _print_programs(cache_rows)


if __name__ == "__main__":
    main()
