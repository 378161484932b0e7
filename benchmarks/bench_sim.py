"""Benchmark of the batched push simulation: MJX (1 and 2 CPU devices) vs native mujoco.rollout
(1 and 2 threads), with outcome-class agreement against the native float64 oracle beside each
figure. Each MJX run is a subprocess with its own ``XLA_FLAGS`` (the device count is fixed when
JAX starts). Compile time is reported separately (first chunk minus one steady chunk).

    .venv/bin/python benchmarks/bench_sim.py                 # sub-grid 18 x 3 x 7 angles = 378 pushes
    .venv/bin/python benchmarks/bench_sim.py --angles-step 1 # full 3,294-push grid (long on 2 cores)
    .venv/bin/python benchmarks/bench_sim.py --agreement     # MJX solver settings vs native

Results are printed and written as JSON to ``benchmarks/out/``. Steps count every push simulated
to the longest recorded length of the batch (6 s = 3,000 steps of 2 ms), as ``simulate`` runs it.

Measured 2026-12-15 on the idle 2-core machine, solver 8/16, sub-grid 18 x 3 x 7 angles
(60..120 step 10) = 378 full pushes (3m52s for the whole script):

    backend              pushes/s  steps/s  compile  outcome agreement with native
    native, 1 thread       33.9    101.8k      -          1.000
    native, 2 threads      57.6    172.9k      -          1.000
    MJX, 1 CPU device       3.92    11.8k     4 s         1.000
    MJX, 2 CPU devices      6.86    20.6k    25 s         1.000

(Under load, with ~5 other jobs on the 2 cores, the same run gave 38.7k / 52.1k / 7.1k / 8.1k.)

MJX on CPU is ~8x slower than native here, not within the 2x target: under vmap the Newton
solver's while loop runs until every push in the chunk converges and the line search evaluates
both branches, so cost ~ iterations x ls_iterations, and 8/16 is the cheapest setting measured
at >= 98 % agreement (4/8: 97.5 %, 6/12: 99.2 %, 8/16: 100 % of 120 sampled pushes,
``--agreement --sample 120``). The second CPU device gives MJX 1.75x idle (little under load, when
the cores are shared); scenario.md measured ~1.9x.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

OUT = Path(__file__).resolve().parent / "out"


def _config(args, iterations=None, ls=None, backend="mjx", n_threads=None):
    import mjx_polyflap as mp

    if args.sample:
        actions = mp.ActionConfig(mode="sample", n=args.sample, seed=args.seed)
    else:
        actions = mp.ActionConfig(angles=tuple(range(60, 121, args.angles_step)))
    scene = mp.SceneConfig(
        solver_iterations=iterations or mp.SceneConfig().solver_iterations,
        ls_iterations=ls or mp.SceneConfig().ls_iterations,
    )
    return mp.Config(
        scene=scene,
        actions=actions,
        simulation=mp.SimConfig(backend=backend, chunk_size=args.chunk, n_threads=n_threads),
    )


def _steps(cfg, ds) -> int:
    """Physics steps simulated: every push runs to the longest recorded length of the batch."""
    n_frames = ds.poses.shape[1] - 1
    return len(ds) * n_frames * round(cfg.push.sample_period / cfg.scene.timestep)


def worker(args) -> dict:
    """One timed run in this process (MJX device count already fixed by XLA_FLAGS)."""
    import jax
    import numpy as np

    import mjx_polyflap as mp

    cfg = _config(args, args.iterations, args.ls, args.backend, args.threads)
    actions = mp.select_actions(cfg.actions)
    rec = {"backend": args.backend, "n_pushes": len(actions)}
    if args.backend == "mjx":
        rec["devices"] = len(jax.devices())
        rec["iterations"], rec["ls_iterations"] = (
            cfg.scene.solver_iterations,
            cfg.scene.ls_iterations,
        )
        size = max(cfg.simulation.chunk_size, len(jax.devices()))
        t0 = time.perf_counter()
        mp.simulate(cfg, actions[:1], progress=False)  # compiles + runs one chunk
        first = time.perf_counter() - t0
    else:
        rec["threads"] = args.threads
    t0 = time.perf_counter()
    ds = mp.simulate(cfg, actions, progress=False)
    wall = time.perf_counter() - t0
    steps = _steps(cfg, ds)
    rec.update(
        seconds=wall,
        pushes_per_s=len(ds) / wall,
        steps_per_s=steps / wall,
        steps=steps,
        outcome_counts=np.bincount(ds.outcome, minlength=4).tolist(),
        outcome=ds.outcome.tolist(),
        actions=ds.actions.to_list(),
    )
    if args.backend == "mjx":
        n_chunks = -(-len(ds) // size)
        rec["compile_s"] = max(0.0, first - wall / n_chunks)
    return rec


def _spawn(args, extra: list[str], devices: int | None = None) -> dict:
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "")
    flags = " ".join(f for f in flags.split() if "force_host_platform_device_count" not in f)
    if devices:
        flags += f" --xla_force_host_platform_device_count={devices}"
    env["XLA_FLAGS"] = flags.strip()
    env["JAX_PLATFORMS"] = "cpu"
    base = [sys.executable, __file__, "--worker", "--chunk", str(args.chunk)]
    base += ["--angles-step", str(args.angles_step), "--sample", str(args.sample or 0)]
    base += ["--seed", str(args.seed)]
    out = subprocess.run(base + extra, env=env, capture_output=True, text=True, check=False)
    if out.returncode:
        raise RuntimeError(f"worker {extra} failed:\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _agree(rec, oracle) -> float:
    """Fraction of the oracle's pushes whose outcome class MJX reproduces (a push MJX flagged as
    failed counts as a disagreement)."""
    mine = {tuple(a): o for a, o in zip(rec["actions"], rec["outcome"], strict=True)}
    pairs = list(zip(oracle["actions"], oracle["outcome"], strict=True))
    return sum(mine.get(tuple(a)) == o for a, o in pairs) / len(pairs)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--backend", default="mjx", help=argparse.SUPPRESS)
    p.add_argument("--threads", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--iterations", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--ls", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument(
        "--angles-step", type=int, default=10, help="angle grid step, deg (1 = full grid)"
    )
    p.add_argument("--sample", type=int, default=0, help="seeded sample of N grid actions instead")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--chunk", type=int, default=64, help="MJX chunk size (pushes per compiled batch)"
    )
    p.add_argument("--agreement", action="store_true", help="compare MJX solver settings")
    p.add_argument("--settings", default="4/8,6/12,8/16", help="iterations/ls list for --agreement")
    args = p.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return 0
    OUT.mkdir(parents=True, exist_ok=True)
    results = []
    if args.agreement:
        oracle = _spawn(args, ["--backend", "mujoco", "--threads", "2"])
        for s in args.settings.split(","):
            it, ls = (int(v) for v in s.split("/"))
            rec = _spawn(args, ["--iterations", str(it), "--ls", str(ls)], devices=2)
            rec["agreement"] = _agree(rec, oracle)
            results.append(rec)
            print(
                f"MJX iterations={it:3d} ls={ls:3d}: agreement {rec['agreement']:.3f} on "
                f"{rec['n_pushes']} pushes, {rec['steps_per_s']:.0f} steps/s (2 devices)",
                flush=True,
            )
        name = "agreement.json"
    else:
        oracle = None
        for threads in (1, 2):
            rec = _spawn(args, ["--backend", "mujoco", "--threads", str(threads)])
            oracle = oracle or rec
            results.append(rec)
        for devices in (1, 2):
            results.append(_spawn(args, [], devices=devices))
        for rec in results:
            rec["agreement"] = _agree(rec, oracle)
            who = (
                f"MJX {rec['devices']} device(s)"
                if rec["backend"] == "mjx"
                else f"native {rec['threads']} thread(s)"
            )
            comp = f", compile {rec['compile_s']:.1f} s" if "compile_s" in rec else ""
            print(
                f"{who:22s}: {rec['n_pushes']} pushes in {rec['seconds']:.1f} s = "
                f"{rec['pushes_per_s']:.2f} pushes/s, {rec['steps_per_s']:.0f} steps/s{comp}; "
                f"outcome agreement with native {rec['agreement']:.3f}",
                flush=True,
            )
        name = "bench_sim.json"
    for rec in results:
        rec.pop("outcome", None)
        rec.pop("actions", None)
    (OUT / name).write_text(json.dumps(results, indent=2))
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
