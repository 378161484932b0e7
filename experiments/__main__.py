"""python -m experiments run CONFIG | rank RUN_DIR | compare RUN_DIR   (the one CLI)

    python -m experiments run CONFIG [--out DIR] [--set section.key=value ...] [--force]
    python -m experiments CONFIG ...            (short form of run)
    python -m experiments --list                (the shipped configs)
    python -m experiments rank RUN_DIR [--out PNG]
    python -m experiments compare RUN_DIR [--eps E]

Thin CLI (house style): parse arguments, pick the run directory, call one library function
(``experiments.run``, ``experiments.rank.rank_run``, ``experiments.pipeline.compare_predictions``), print
one screen. Exit status 2 for a bad config or an unusable (differing, locked) run directory.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from experiments._jax_cache import enable_compilation_cache
from experiments.config import CompareConfig, ConfigError, load_table
from experiments.evaluate import (
    METHOD_AALPY,
    MODE_FILTERED,
    MODE_OPEN_LOOP,
    aggregate,
    baseline_predictions,
    fold_scores,
)
from experiments.pipeline import compare_predictions, fold_data, load_run
from experiments.rank import rank_run
from experiments.rundir import RunDirError
from experiments.runner import default_run_dir, load, run

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
COMMANDS = ("run", "rank", "compare")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments",
        description="Simulate polyflap pushes, extract a CrySSMEx automaton, evaluate it on "
        "held-out pushes and write a report (run); rank the grid by a run's action uncertainty "
        "(rank); add the AALpy IOAlergia row to a run's table (compare). "
        "`python -m experiments CONFIG` is short for `run CONFIG`.",
        epilog="usage of the commands:\n"
        "  python -m experiments run CONFIG [--out DIR] [--set SECTION.KEY=VALUE ...] [--force]\n"
        "  python -m experiments --list\n"
        "  python -m experiments rank RUN_DIR [--out PNG]\n"
        "  python -m experiments compare RUN_DIR [--eps E]\n"
        "(python -m experiments COMMAND --help for each command's options)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run (or resume) a config: experiment, sweep, active, compare")
    r.add_argument("config", nargs="?", help="TOML config file, e.g. configs/paper.toml")
    r.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run directory (default: runs/<name>-<UTC timestamp>/); rerunning on it resumes",
    )
    r.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a config value; VALUE is parsed as TOML (repeatable)",
    )
    r.add_argument(
        "--force",
        action="store_true",
        help="start over in --out even if it holds a run (of any config)",
    )
    r.add_argument("--list", action="store_true", help="list the shipped configs and exit")
    k = sub.add_parser("rank", help="rank every grid action by a run's action uncertainty")
    k.add_argument("run_dir", type=Path, help="a finished run directory")
    k.add_argument("--out", type=Path, default=None, help="PNG of the grid (CSV/JSON beside it)")
    c = sub.add_parser("compare", help="AALpy IOAlergia row beside a run's held-out table")
    c.add_argument("run_dir", type=Path, help="a finished run directory")
    c.add_argument("--eps", type=float, default=0.05, help="IOAlergia's Hoeffding eps, in (0, 2]")
    return p


def list_configs(directory: Path = CONFIG_DIR) -> list[tuple[str, str]]:
    """(file name, description line) of every shipped config (``extends`` resolved)."""
    out = []
    for path in sorted(directory.glob("*.toml")):
        try:
            desc = str(load_table(path).get("description", ""))
        except ConfigError as e:
            desc = f"(unreadable: {e})"
        out.append((path.name, desc))
    return out


def _run(args: argparse.Namespace) -> int:
    if args.list:
        for name, desc in list_configs():
            print(f"configs/{name:<24} {desc}")
        return 0
    if not args.config:
        _parser().error("a config file is required (or --list)")
    config = load(args.config, args.overrides)
    summary = run(config, args.out or default_run_dir(config), force=args.force)
    print(summary.text())
    return 0


def _rank(args: argparse.Namespace) -> int:
    r = rank_run(args.run_dir, args.out)
    print(f"ranked {r.n_actions} actions in {r.seconds:.2f} s; most uncertain:")
    for row in r.top[:5]:
        print(
            f"  #{row['rank']}: position {row['position']} ({row['position_name']}), speed "
            f"{row['speed']}, angle {row['angle']}: {row['uncertainty']:.3f} nats"
        )
    print(f"wrote {r.csv}, {r.json}, {r.png}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    """IOAlergia on the run's folds (eps from --eps) beside the baselines, open loop and
    filtered; common-mass columns here are over these methods (the run's table has CrySSMEx)."""
    run = load_run(args.run_dir)
    if not run.events.folds:
        print("error: the run has no folds ([evaluation] folds = 0)", file=sys.stderr)
        return 2
    config = dataclasses.replace(run.config, compare=CompareConfig(aalpy=True, eps=args.eps))
    n = len(run.dataset.actions)
    per_fold = []
    for test in run.events.folds:
        held = np.asarray(test, np.int64)
        fd, _ = fold_data(run.dataset, config, np.setdiff1d(np.arange(n), held), held)
        preds = baseline_predictions(fd, horizons=config.evaluation.horizons)
        preds = [p for p in preds if p.mode in (MODE_OPEN_LOOP, MODE_FILTERED)]
        per_fold.append(fold_scores(preds + compare_predictions(config, fd)))
    print("| mode | method | accuracy | log-lik/step | no-mass | p accuracy |")
    print("|---|---|---|---|---|---|")
    for r in aggregate(per_fold):
        p = f"{r.versus_accuracy}: {r.p_accuracy:.3g}" if r.method == METHOD_AALPY else ""
        print(
            f"| {r.label} | {r.method} | {r.accuracy.mean:.3f} ± {r.accuracy.sd:.3f} | "
            f"{r.log_likelihood.mean:.3f} | {r.no_mass_fraction.mean:.3f} | {p} |"
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in (*COMMANDS, "-h", "--help"):
        argv = ["run", *argv]  # the short form: python -m experiments CONFIG ...
    args = _parser().parse_args(argv)
    enable_compilation_cache()
    command = {"run": _run, "rank": _rank, "compare": _compare}[args.command]
    try:
        return command(args)
    except (ConfigError, RunDirError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
