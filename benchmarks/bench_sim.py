"""Benchmark of the batched push simulation: MJX (1 and 2 CPU devices) vs native mujoco.rollout
(1 and 2 threads) in one run, with outcome-class AND per-step label agreement against the native
float64 oracle beside each figure, compile time separately (first process, and a second process
reading JAX's persistent compilation cache), and the full 3,294-push grid end to end (IK
included) with the default backend. Each run is a subprocess with its own ``XLA_FLAGS`` (the
device count is fixed when JAX starts).

    .venv/bin/python benchmarks/bench_sim.py                 # sub-grid 18 x 3 x 7 angles = 378 pushes
    .venv/bin/python benchmarks/bench_sim.py --full-grid     # ... and the 3,294-push grid (default backend)
    .venv/bin/python benchmarks/bench_sim.py --agreement     # MJX solver settings vs native
    .venv/bin/python benchmarks/bench_sim.py --noise         # resting noise floor of both engines

Results are printed and written as JSON to ``benchmarks/out/`` (``{"stamp", "results"}``: the
commit, machine and load for ``python -m experiments results --benchmarks``). Steps count the physics steps
actually simulated: every push runs its own speed's duration + settle (chunks are grouped by
speed).

Tables: ``python -m experiments results --benchmarks benchmarks/out/bench_sim.json
--benchmarks-out docs/benchmarks.md`` writes them into docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

OUT = Path(__file__).resolve().parent / "out"
ROOT = Path(__file__).resolve().parent.parent


def _config(args, iterations=None, ls=None, backend="mjx", n_threads=None, full=False):
    import mjx_polyflap as mp

    if full:
        actions = mp.ActionConfig()
    elif args.sample:
        actions = mp.ActionConfig(mode="sample", n=args.sample, seed=args.seed)
    else:
        actions = mp.ActionConfig(angles=tuple(range(60, 121, args.angles_step)))
    scene = mp.SceneConfig(
        solver_iterations=iterations or mp.SceneConfig().solver_iterations,
        ls_iterations=ls or mp.SceneConfig().ls_iterations,
    )
    return mp.ScenarioConfig(
        scene=scene,
        actions=actions,
        simulation=mp.SimConfig(backend=backend, chunk_size=args.chunk, n_threads=n_threads),
    )


def _steps(cfg, ds) -> int:
    """Physics steps simulated: each push runs its own recorded length."""
    return int(ds.length.sum()) * round(cfg.push.sample_period / cfg.scene.timestep)


def worker(args) -> dict:
    """One timed run in this process (MJX device count already fixed by XLA_FLAGS)."""
    import jax
    import numpy as np

    import mjx_polyflap as mp

    if args.cache_dir:
        sys.path.insert(0, str(ROOT))
        from experiments._jax_cache import enable_compilation_cache

        enable_compilation_cache(args.cache_dir)
    compile_s = [0.0]
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, secs, **_kw: (
            compile_s.__setitem__(0, compile_s[0] + secs)
            if name == "/jax/core/compile/backend_compile_duration"
            else None
        )
    )
    backend = "auto" if args.full_grid else args.backend
    cfg = _config(args, args.iterations, args.ls, backend, args.threads, full=args.full_grid)
    actions = mp.select_actions(cfg.actions)
    rec = {"backend": backend, "n_pushes": len(actions)}
    if backend == "mjx":
        rec["devices"] = len(jax.devices())
        rec["iterations"] = cfg.scene.solver_iterations
        rec["ls_iterations"] = cfg.scene.ls_iterations
        # Warm-up: the (single) batch program of this run's batch size, compiled once and
        # loaded onto every device (or, with the persistent cache, per device from it).
        from mjx_polyflap import _simulate

        size = _simulate.batch_size(np.bincount(actions.speed), cfg.simulation.chunk_size)
        fps = mp.frames_per_speed(cfg.push)
        n_frames = max(fps[s] for s in set(actions.speed.tolist()))
        substeps = round(cfg.push.sample_period / cfg.scene.timestep)
        dtype = cfg.simulation.mjx_dtype
        with _simulate._mjx_numerics(dtype):
            for d in jax.devices():
                _simulate._executable(
                    cfg.scene, dtype, cfg.push.distance, n_frames, substeps, size, d
                )
        rec["compile_s"] = compile_s[0]
        rec["batch"] = size
    else:
        rec["threads"] = args.threads
    if not args.full_grid:
        # Warm-up of IK on this run's targets (its compile depends on the number of unique
        # targets), for both backends alike, so the timed run compares simulation, not compiles;
        # the full grid is timed end to end, compiles included.
        from mjx_polyflap import _simulate
        from mjx_polyflap._actions import finger_position

        t0 = time.perf_counter()
        lines = mp.push_lines(cfg.scene, cfg.push, actions)
        n_frames = max(mp.frames_per_speed(cfg.push)[s] for s in set(actions.speed.tolist()))
        t = np.arange(n_frames + 1) * cfg.push.sample_period
        _simulate._solve_ik(
            finger_position(
                lines["start"][:, None],
                lines["direction"][:, None],
                lines["duration"][:, None, None],
                cfg.push.distance,
                t[None, :, None],
            )
        )
        rec["ik_warmup_s"] = time.perf_counter() - t0
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    ds = mp.simulate(cfg, actions, progress=False)
    wall = time.perf_counter() - t0
    steps = _steps(cfg, ds)
    rec.update(
        seconds=wall,
        # CPU seconds of the process (all threads): on a machine shared with other jobs the
        # wall time is stretched by their load, the CPU time much less.
        cpu_s=time.process_time() - c0,
        load=[load0, os.getloadavg()[0]],
        pushes_per_s=len(ds) / wall,
        steps_per_s=steps / wall,
        steps=steps,
        resolved_backend=ds.metadata["backend"],
        outcome_counts=np.bincount(ds.outcome, minlength=4).tolist(),
        outcome=ds.outcome.tolist(),
        labels=ds.output_symbols.tolist(),
        actions=ds.actions.to_list(),
    )
    if args.full_grid:
        rec["excluded"] = len(ds.excluded)
    return rec


def _spawn(args, extra: list[str], devices: int | None = None, cache_dir: str = "") -> dict:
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
    if cache_dir:
        base += ["--cache-dir", cache_dir]
    out = subprocess.run(base + extra, env=env, capture_output=True, text=True, check=False)
    if out.returncode:
        raise RuntimeError(f"worker {extra} failed:\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _agree(rec, oracle) -> tuple[float, float, float]:
    """(outcome agreement, per-step label agreement, identical label sequences) of ``rec``
    against the oracle's pushes (a push ``rec`` lacks counts as disagreeing)."""
    import numpy as np

    mine = {
        tuple(a): (o, y)
        for a, o, y in zip(rec["actions"], rec["outcome"], rec["labels"], strict=True)
    }
    n_out = n_seq = n_step = n_steps = 0
    for a, o, y in zip(oracle["actions"], oracle["outcome"], oracle["labels"], strict=True):
        y = np.asarray(y)
        valid = y >= 0
        n_steps += int(valid.sum())
        if tuple(a) not in mine:
            continue
        o2, y2 = mine[tuple(a)]
        y2 = np.asarray(y2)
        n_out += o2 == o
        same = y2[valid] == y[valid]
        n_step += int(same.sum())
        n_seq += bool(same.all())
    n = len(oracle["actions"])
    return n_out / n, n_step / n_steps, n_seq / n


def _strip(rec):
    for k in ("outcome", "labels", "actions"):
        rec.pop(k, None)
    return rec


def _noise(args) -> dict:
    """Resting noise floor: |Δp·axis| / Δt and |Δθ| / Δt over the first 0.4 s of every push
    (the ball has not reached the flap yet: it starts >= 34 mm away at <= 67 mm/s), for native
    and MJX on the same sample, plus the speeds of real motion (native steps > 1 mm/s)."""
    import numpy as np

    import mjx_polyflap as mp

    cfg_n = _config(args, backend="mujoco", n_threads=2)
    cfg_m = _config(args, backend="mjx")
    out = {}
    for name, cfg in (("native", cfg_n), ("mjx", cfg_m)):
        ds = mp.simulate(cfg, progress=False)
        lines = mp.push_lines(cfg.scene, cfg.push, ds.actions)
        sp = cfg.push.sample_period
        v = np.abs(np.einsum("nfk,nk->nf", np.diff(ds.poses[..., :3], axis=1), lines["direction"]))
        w = np.abs(np.diff(ds.tilt, axis=1))
        rest = slice(0, 4)
        out[name] = {
            "rest_speed_p50_m_s": float(np.median(v[:, rest]) / sp),
            "rest_speed_p99_m_s": float(np.quantile(v[:, rest], 0.99) / sp),
            "rest_speed_max_m_s": float(v[:, rest].max() / sp),
            "rest_tilt_rate_max_rad_s": float(w[:, rest].max() / sp),
        }
        if name == "native":
            valid = np.arange(v.shape[1])[None] < ds.length[:, None]
            moving = v[valid] / sp
            moving = moving[moving > 1e-3]
            out[name]["motion_speed_p1_p50_m_s"] = np.quantile(moving, [0.01, 0.5]).tolist()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--backend", default="mjx", help=argparse.SUPPRESS)
    p.add_argument("--threads", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--iterations", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--ls", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--cache-dir", default="", help=argparse.SUPPRESS)
    p.add_argument(
        "--angles-step", type=int, default=10, help="angle grid step, deg (1 = full grid)"
    )
    p.add_argument("--sample", type=int, default=0, help="seeded sample of N grid actions instead")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--chunk", type=int, default=64, help="chunk size (pushes per device)")
    p.add_argument("--full-grid", action="store_true", help="also time the 3,294-push grid")
    p.add_argument("--agreement", action="store_true", help="compare MJX solver settings")
    p.add_argument("--noise", action="store_true", help="resting noise floor of both engines")
    p.add_argument(
        "--settings", default="16/4,16/16,8/16", help="iterations/ls list for --agreement"
    )
    args = p.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return 0
    from experiments.provenance import benchmark_stamp, provenance

    start = provenance(devices=False)  # before anything is measured (the load of other work)
    OUT.mkdir(parents=True, exist_ok=True)
    if args.noise:
        res = _noise(args)
        (OUT / "noise.json").write_text(
            json.dumps({"stamp": benchmark_stamp(start), **res}, indent=2)
        )
        print(json.dumps(res, indent=2))
        return 0
    results = []
    if args.agreement:
        oracle = _spawn(args, ["--backend", "mujoco", "--threads", "2"])
        for s in args.settings.split(","):
            it, ls = (int(v) for v in s.split("/"))
            rec = _spawn(args, ["--iterations", str(it), "--ls", str(ls)], devices=2)
            rec["outcome_agreement"], rec["label_agreement"], rec["identical_sequences"] = _agree(
                rec, oracle
            )
            results.append(rec)
            print(
                f"MJX iterations={it:3d} ls={ls:3d}: outcome agreement "
                f"{rec['outcome_agreement']:.3f}, per-step labels {rec['label_agreement']:.4f}, "
                f"identical sequences {rec['identical_sequences']:.3f} on {rec['n_pushes']} "
                f"pushes, {rec['steps_per_s']:.0f} steps/s (2 devices)",
                flush=True,
            )
        name = "agreement.json"
    else:
        oracle = None

        def report(rec):  # printed as each run ends, so a later failure keeps the figures
            rec["outcome_agreement"], rec["label_agreement"], rec["identical_sequences"] = _agree(
                rec, oracle
            )
            who = (
                f"MJX {rec['devices']} device(s)" + (" 2nd proc" if "second_process" in rec else "")
                if rec["backend"] == "mjx"
                else f"native {rec['threads']} thread(s)"
            )
            comp = f", compile {rec['compile_s']:.1f} s" if "compile_s" in rec else ""
            print(
                f"{who:26s}: {rec['n_pushes']} pushes in {rec['seconds']:.1f} s = "
                f"{rec['pushes_per_s']:.2f} pushes/s, {rec['steps_per_s']:.0f} steps/s, CPU "
                f"{rec['cpu_s']:.1f} s{comp}; "
                f"agreement with native: outcomes {rec['outcome_agreement']:.3f}, labels "
                f"{rec['label_agreement']:.4f}/step, {rec['identical_sequences']:.3f} identical",
                flush=True,
            )
            results.append(rec)

        for threads in (1, 2):
            rec = _spawn(args, ["--backend", "mujoco", "--threads", str(threads)])
            oracle = oracle or rec
            report(rec)
        with tempfile.TemporaryDirectory() as cache:
            for devices in (1, 2):
                report(_spawn(args, [], devices=devices, cache_dir=cache))
            # A second process on 2 devices: the compile comes from the persistent cache.
            second = _spawn(args, [], devices=2, cache_dir=cache)
            second["second_process"] = True
            report(second)
        for run in range(2 if args.full_grid else 0):  # twice: the machine's load varies
            rec = _spawn(args, ["--full-grid", "--threads", "2"], devices=2)
            rec["full_grid"] = run + 1
            results.append(rec)
            print(
                f"full grid #{run + 1}, default backend ({rec['resolved_backend']}): "
                f"{rec['n_pushes']} "
                f"pushes, simulation + IK end to end {rec['seconds']:.1f} s "
                f"({rec['steps_per_s']:.0f} steps/s; process CPU {rec['cpu_s']:.1f} s; load "
                f"{rec['load'][0]:.1f} -> {rec['load'][1]:.1f})",
                flush=True,
            )
        name = "bench_sim.json"
    for rec in results:
        _strip(rec)
    stamped = {"stamp": benchmark_stamp(start), "results": results}
    (OUT / name).write_text(json.dumps(stamped, indent=2))
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
