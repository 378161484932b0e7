"""python -m experiments run CONFIG | rank RUN_DIR | compare RUN_DIR   (the one CLI)

    python -m experiments run CONFIG [--out DIR] [--set section.key=value ...] [--force]
    python -m experiments CONFIG ...            (short form of run)
    python -m experiments --list                (the shipped configs)
    python -m experiments rank RUN_DIR [--out PNG]
    python -m experiments compare RUN_DIR [--eps E ...] [--recurrent]
    --debug (anywhere): show the traceback of an error instead of its one line

Thin CLI (house style): parse arguments, pick the run directory, call one library function
(``experiments.run``, ``experiments.rank.rank_run``, ``experiments.evaluate.rescore_peers``), print
one screen. Every error is one line on stderr; exit status 2 for a bad config or flag, or an
unusable (differing, locked, damaged, unwritable) run directory; 1 for a failed write (a full
disk, a file-size limit: rerun to resume) or an unexpected error; 130 when interrupted (Ctrl-C;
rerun to resume).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path

from experiments._jax_cache import enable_compilation_cache
from experiments.cluster import cluster
from experiments.config import CompareConfig, ConfigError, load_table
from experiments.evaluate import aggregate, rescore_peers
from experiments.pipeline import load_run
from experiments.rank import rank_run
from experiments.report import results as results_cmd
from experiments.report.compare import compare_markdown, has_peers
from experiments.rundir import RunDir, RunDirError
from experiments.runner import default_run_dir, load, run

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
COMMANDS = ("run", "rank", "compare", "results")
DEBUG = "--debug"
EXIT_USAGE, EXIT_FAILED, EXIT_INTERRUPTED = 2, 1, 130


def _eps(text: str) -> float:
    """An IOAlergia eps flag value: a number in (0, 2] (CompareConfig's range)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 < value <= 2.0:
        raise argparse.ArgumentTypeError(f"{text} is not in (0, 2]")
    return value


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments",
        description="Simulate polyflap pushes, extract a CrySSMEx automaton, evaluate it on "
        "held-out pushes and write a report (run); rank the grid by a run's action uncertainty "
        "(rank); the table of CrySSMEx against its peers on a run's folds (compare). "
        "`python -m experiments CONFIG` is short for `run CONFIG`.",
        epilog="usage of the commands:\n"
        "  python -m experiments run CONFIG [--out DIR] [--set SECTION.KEY=VALUE ...] [--force]\n"
        "  python -m experiments --list\n"
        "  python -m experiments rank RUN_DIR [--out PNG]\n"
        "  python -m experiments compare RUN_DIR [--eps E ...] [--recurrent]\n"
        "(python -m experiments COMMAND --help for each command's options)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        DEBUG, action="store_true", help="show an error's traceback instead of its one line"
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
    r.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="run the folds / sweep members as tasks on a local Dask cluster of N "
        "single-threaded worker processes (needs the cluster extra)",
    )
    r.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run them on the workers of the running Dask scheduler at ADDRESS, e.g. "
        "tcp://host:8786 (the workers must see the run directory at the same path)",
    )
    k = sub.add_parser("rank", help="rank every grid action by a run's action uncertainty")
    k.add_argument("run_dir", type=Path, help="a finished run directory")
    k.add_argument("--out", type=Path, default=None, help="PNG of the grid (CSV/JSON beside it)")
    c = sub.add_parser("compare", help="the peers' table (IOAlergia, LSTM) of a run's folds")
    c.add_argument("run_dir", type=Path, help="a finished run directory")
    c.add_argument(
        "--eps",
        type=_eps,
        nargs="+",
        default=None,
        help="IOAlergia's Hoeffding eps values to sweep, each in (0, 2] (recomputes the peers)",
    )
    c.add_argument(
        "--recurrent",
        action="store_true",
        help="also train the recurrent peer per fold (recomputes the peers)",
    )
    results_cmd.add_parser(sub)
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
    with cluster(args.workers, args.scheduler) as executor:
        out = args.out or default_run_dir(config)
        summary = run(config, out, force=args.force, executor=executor)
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
    """The peers' table of a run (experiments.report.compare): from its evaluation.json when the
    run had [compare] (and no --eps / --recurrent asks for other peers), else the peers computed
    now on the run's folds beside the fold scores the run stored (``evaluate.rescore_peers``).
    Common-mass columns of peers computed here are over the peers and the baselines."""
    run = load_run(args.run_dir)
    timings = _read_timings(args.run_dir)
    if has_peers(run.rows) and args.eps is None and not args.recurrent:
        print(compare_markdown(run.rows, timings=timings))
        return 0
    if not run.events.folds:
        print("error: the run has no folds ([evaluation] folds = 0)", file=sys.stderr)
        return 2
    base = run.config.compare or CompareConfig()
    cfg = dataclasses.replace(
        base,
        aalpy=True,
        eps=base.eps if args.eps is None else tuple(args.eps),
        recurrent=base.recurrent or args.recurrent,
    )
    config = dataclasses.replace(run.config, compare=cfg)
    per_fold = rescore_peers(config, RunDir(args.run_dir), run.dataset, run.events.folds)
    print(compare_markdown(aggregate(per_fold), timings=timings))
    return 0


def _read_timings(run_dir: Path) -> dict[str, float]:
    path = Path(run_dir) / "timings.json"
    return dict(json.loads(path.read_text())) if path.is_file() else {}


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> str:
    """A Python warning as one line, without its source line (the CLI's warnings format)."""
    return f"warning: {message}\n"


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = DEBUG in argv
    argv = [a for a in argv if a != DEBUG]
    if not argv or argv[0] not in (*COMMANDS, "-h", "--help"):
        argv = ["run", *argv]  # the short form: python -m experiments CONFIG ...
    args = _parser().parse_args(argv)
    enable_compilation_cache()
    command = {
        "run": _run,
        "rank": _rank,
        "compare": _compare,
        "results": results_cmd.run_results,
    }[args.command]
    previous = warnings.formatwarning
    if not debug:
        warnings.formatwarning = _one_line_warning
    try:
        return _guarded(command, args, debug)
    finally:
        warnings.formatwarning = previous


def _guarded(command, args: argparse.Namespace, debug: bool) -> int:
    """Run the command; every error one line on stderr (with ``--debug`` its traceback too)."""
    try:
        return command(args)
    except KeyboardInterrupt:
        if debug:
            traceback.print_exc()
        print("interrupted; rerun to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (ConfigError, RunDirError) as e:
        if debug:
            traceback.print_exc()
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:
        if debug:
            traceback.print_exc()
        where = f"{e.filename}: " if e.filename else ""
        print(
            f"error: {where}{e.strerror or e} (free space or fix permissions, then rerun to "
            "resume)",
            file=sys.stderr,
        )
        return EXIT_FAILED
    except Exception as e:
        if debug:
            raise
        first = str(e).splitlines()[0] if str(e) else ""
        print(
            f"error: {type(e).__name__}: {first} (unexpected; rerun with {DEBUG} for the "
            "traceback)",
            file=sys.stderr,
        )
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
