"""python -m experiments configs/<name>.toml [--out DIR] [--set section.key=value ...] [--force] [--list]

Thin CLI (house style): parse arguments, pick the run directory, call experiments.run (or
experiments.sweep.run_sweep for a file with a [sweep] table), print a one-screen summary.
"""

from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments",
        description="Simulate polyflap pushes, extract a CrySSMEx automaton, evaluate it on "
        "held-out pushes and write a report. Rerunning on the same --out resumes.",
    )
    p.add_argument("config", nargs="?", help="TOML config file, e.g. configs/paper.toml")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run directory (default: runs/<name>-<UTC timestamp>/)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a config value; VALUE is parsed as TOML (repeatable)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="start over in --out even if it holds a run (of any config)",
    )
    p.add_argument("--list", action="store_true", help="list the shipped configs and exit")
    return p


def list_configs(directory: Path = CONFIG_DIR) -> list[tuple[str, str]]:
    """(file name, description line) of every shipped config."""
    import tomllib

    out = []
    for path in sorted(directory.glob("*.toml")):
        try:
            desc = str(tomllib.loads(path.read_text(encoding="utf-8")).get("description", ""))
        except (OSError, tomllib.TOMLDecodeError) as e:
            desc = f"(unreadable: {e})"
        out.append((path.name, desc))
    return out


def _print_summary(summary) -> None:
    rows = {r.get("method"): r for r in summary.evaluation}
    m = rows.get("CrySSMEx", {})
    print(f"\n== {summary.name}: {summary.out_dir}")
    print(
        f"actions {summary.n_actions}, events {summary.n_events}, inputs {summary.n_inputs}, "
        f"outputs {summary.n_outputs}"
    )
    print(
        f"extraction: {summary.iterations} iterations, {summary.n_states} states, "
        f"converged={summary.converged} ({summary.stop_reason})"
    )
    if m:
        print(
            f"held-out: accuracy {m.get('accuracy', float('nan')):.3f}, "
            f"log-lik/step {m.get('log_likelihood_per_step', float('nan')):.3f}, "
            f"no-mass {m.get('no_mass_fraction', float('nan')):.3f}"
        )
    print("timings: " + ", ".join(f"{k} {v:.1f}s" for k, v in summary.timings.items()))
    if summary.resumed:
        print("reused: " + ", ".join(summary.resumed))
    print("files: " + " ".join(summary.files))
    print(f"report: {summary.out_dir / 'report.md'}")


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.list:
        for name, desc in list_configs():
            print(f"configs/{name:<24} {desc}")
        return 0
    if not args.config:
        _parser().error("a config file is required (or --list)")
    from experiments._jax_cache import enable_compilation_cache
    from experiments.config import ConfigError, load_config, load_table
    from experiments.pipeline import RunDirError, run

    enable_compilation_cache()

    try:
        table = load_table(args.config)
        if "sweep" in table:
            from experiments.sweep import load_sweep, run_sweep

            sweep = load_sweep(args.config, args.overrides)
            out = args.out or Path("runs") / f"{sweep.base.name}-{_stamp()}"
            result = run_sweep(sweep, out, force=args.force)
            print(result.table_markdown())
            print(f"\nsweep: {len(result.runs)} runs in {out}; table in {out / 'sweep.md'}")
            return 0
        config = load_config(args.config, args.overrides)
        out = args.out or Path("runs") / f"{config.name}-{_stamp()}"
        summary = run(config, out, force=args.force)
    except (ConfigError, RunDirError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if hasattr(summary, "evaluation"):
        _print_summary(summary)
    else:
        print(summary)
    return 0


def _stamp() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")


if __name__ == "__main__":
    sys.exit(main())
