"""The command line, ``python -m experiments`` (``experiments.__main__`` calls :func:`main`):

    python -m experiments run CONFIG [--out DIR] [--set section.key=value ...] [--force]
        [--workers N | --scheduler ADDRESS]
    python -m experiments CONFIG ...            (short form of run)
    python -m experiments --list                (the shipped configs)
    python -m experiments rank RUN_DIR [--out PNG]
    python -m experiments compare RUN_DIR [--eps E ...] [--recurrent]
    python -m experiments results RUN_DIR ... [--out MD] [--benchmarks JSON ...] [--benchmarks-out MD]
    --debug (anywhere): show the traceback of an error instead of its one line

Thin CLI (house style): parse arguments, pick the run directory, call one library function
(``experiments.run``, ``experiments.rank.rank_run``, ``experiments.report.compare_run``,
``experiments.report.results.write_results``), print one screen. Every error is one line on stderr; exit status 2 for a bad config or flag, or an
unusable (differing, locked, damaged, unwritable) run directory; 1 for a failed write (a full
disk, a file-size limit: rerun to resume) or an unexpected error; 130 when interrupted (Ctrl-C),
143 when terminated (SIGTERM, as a batch system sends at its time limit): rerun to resume.
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import gc
import logging
import os
import signal
import sys
import threading
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path

from experiments._jax_cache import enable_compilation_cache
from experiments.cluster import cluster
from experiments.config import SHIPPED_CONFIGS, ConfigError, load_table
from experiments.rank import rank_run
from experiments.report.compare import compare_run
from experiments.report.results import ResultsError, write_results
from experiments.report.summary import summary_text
from experiments.rundir import RunDirError, log
from experiments.runner import default_run_dir, load, run

COMMANDS = ("run", "rank", "compare", "results")
DEBUG = "--debug"
EXIT_USAGE, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_TERMINATED = 2, 1, 130, 143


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
        "(rank); the table of CrySSMEx against its peers on a run's folds (compare); the "
        "results and benchmarks Markdown (docs/results.md, docs/benchmarks.md) of run "
        "directories and benchmark outputs (results). "
        "`python -m experiments CONFIG` is short for `run CONFIG`.",
        epilog="usage of the commands:\n"
        "  python -m experiments run CONFIG [--out DIR] [--set SECTION.KEY=VALUE ...] [--force]\n"
        "                                   [--workers N | --scheduler ADDRESS]\n"
        "  python -m experiments --list\n"
        "  python -m experiments rank RUN_DIR [--out PNG]\n"
        "  python -m experiments compare RUN_DIR [--eps E ...] [--recurrent]\n"
        "  python -m experiments results RUN_DIR ... [--out MD] [--benchmarks JSON ...]\n"
        "                                   [--benchmarks-out MD]\n"
        "(python -m experiments COMMAND --help for each command's options)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        DEBUG, action="store_true", help="show an error's traceback instead of its one line"
    )
    p.add_argument(  # shown here; main() reads a leading --list as `run --list`
        "--list",
        action="store_true",
        dest="list_shipped",
        help="list the shipped configs and exit (short for run --list)",
    )
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run (or resume) a config: experiment, sweep, active, compare")
    r.add_argument(
        "config",
        nargs="?",
        help="TOML config file, e.g. configs/paper.toml, or a shipped config's name (paper; --list)",
    )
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
    s = sub.add_parser(
        "results",
        help="docs/results.md (and docs/benchmarks.md) from run directories",
        description="The results Markdown (docs/results.md) of run directories and the "
        "benchmarks Markdown (docs/benchmarks.md) of benchmark outputs. Without --out "
        "(--benchmarks-out) the document is printed on stdout and no file is written; "
        "e.g. --out docs/results.md replaces the committed one.",
    )
    s.add_argument("run_dirs", nargs="*", type=Path, metavar="RUN_DIR", help="run directories")
    s.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="MD",
        help="write the results Markdown to MD (default: print it)",
    )
    s.add_argument(
        "--benchmarks", nargs="+", type=Path, default=[], metavar="JSON", help="benchmark outputs"
    )
    s.add_argument(
        "--benchmarks-out",
        type=Path,
        default=None,
        metavar="MD",
        help="write the benchmarks Markdown of --benchmarks to MD (default: print it)",
    )
    return p


def list_configs(directory: Path = SHIPPED_CONFIGS) -> list[tuple[str, str]]:
    """(file name, description line) of every shipped config (``extends`` resolved)."""
    out = []
    for path in sorted(directory.glob("*.toml")):
        try:
            desc = str(load_table(path).get("description", ""))
        except ConfigError as e:
            desc = f"(unreadable: {e})"
        out.append((path.name, desc))
    return out


def config_path(arg: str) -> Path:
    """The config file ``arg`` names: the path itself where it exists, else the shipped config
    of that name (``paper``, ``paper.toml``), so ``--list``'s names work from any directory."""
    path = Path(arg)
    if path.exists():
        return path
    for shipped in (SHIPPED_CONFIGS / arg, SHIPPED_CONFIGS / f"{arg}.toml"):
        if path.name == arg and shipped.is_file():
            return shipped
    return path  # load() names it in its one-line error


def _shown_path(path: Path) -> str:
    """``path`` relative to the working directory where it lies below it, else absolute."""
    rel = os.path.relpath(path)
    return str(path) if rel.startswith("..") else rel


def _run(args: argparse.Namespace) -> int:
    if args.list:
        for name, desc in list_configs():
            print(f"{_shown_path(SHIPPED_CONFIGS / name):<32} {desc}")
        return 0
    if not args.config:
        _parser().error("a config file is required (or --list)")
    config = load(config_path(args.config), args.overrides)
    with cluster(args.workers, args.scheduler) as executor:
        out = args.out or default_run_dir(config)
        summary = run(config, out, force=args.force, executor=executor)
    print(summary_text(summary))
    return 0


# Dataset.excluded's reasons, as the ranking's last line words them
_WHY_NOT = {
    "unreachable": "out of the arm's reach",
    "non-finite": "gone non-finite",
    "arm base": "jammed against the arm's base",
}


def _rank(args: argparse.Namespace) -> int:
    r = rank_run(args.run_dir, args.out)
    print(f"ranked {r.n_actions} actions in {r.seconds:.2f} s; most uncertain:")
    for row, tied in zip(r.top[:5], r.tied, strict=False):
        print(
            f"  #{row['rank']}: position {row['position']} ({row['position_name']}), speed "
            f"{row['speed']}, angle {row['angle']}: {row['uncertainty']:.3f} nats"
            + (f" (tied with {tied:,} other actions at this value)" if tied else "")
        )
    if r.n_distinct < r.n_actions:
        print(
            f"  {r.n_distinct:,} distinct values among {r.n_actions:,} actions (ties ranked in "
            "action order)" + (f"; {r.note}" if r.note else "")
        )
    if r.excluded:
        kinds = ", ".join(f"{n:,} {_WHY_NOT.get(why, why)}" for why, n in r.excluded.items())
        print(f"  ranked last, as the run could not push them: {kinds}")
    print(f"wrote {r.csv}, {r.json}, {r.png}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    print(compare_run(args.run_dir, eps=args.eps, recurrent=args.recurrent))
    return 0


def _results(args: argparse.Namespace) -> int:
    docs = write_results(
        args.run_dirs, out=args.out, benchmarks=args.benchmarks, benchmarks_out=args.benchmarks_out
    )
    printed = [text for path, text in docs if path is None]
    for text in printed:
        print(text, end="")
    for path, text in docs:  # on stderr where stdout carries a document
        if path is not None:
            print(
                f"wrote {path} ({len(text.splitlines())} lines)",
                file=sys.stderr if printed else sys.stdout,
            )
    return 0


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A Python warning as one line, without its source line, above any progress bar (the
    CLI's ``warnings.showwarning``)."""
    log(f"warning: {message}")


class _LibraryWarnings(logging.Handler):
    """The libraries' log records of WARNING and above (e.g. a damaged checkpoint step the
    extraction falls back from) as the CLI's own warning lines, above any progress bar."""

    def emit(self, record: logging.LogRecord) -> None:
        log(f"{record.levelname.lower()}: {record.getMessage()}")


@contextlib.contextmanager
def _library_warnings_as_lines():
    loggers = [logging.getLogger(name) for name in ("cryssmex_jax", "mjx_polyflap")]
    handler = _LibraryWarnings(logging.WARNING)
    saved = [(lg.propagate, lg.handlers) for lg in loggers]
    for lg in loggers:
        lg.handlers, lg.propagate = [handler], False
    try:
        yield
    finally:
        for lg, (propagate, handlers) in zip(loggers, saved, strict=True):
            lg.handlers, lg.propagate = handlers, propagate


def _misspelt_command(word: str) -> None:
    """A usage error for a first argument that is no config and reads like a command ("rnak"),
    instead of taking it for a config file and failing on the next argument."""
    if not word or word.startswith("-") or config_path(word).exists():
        return
    close = difflib.get_close_matches(word, COMMANDS, n=1)
    if close and not word.endswith(".toml"):
        _parser().error(
            f"unknown command {word!r} (did you mean {close[0]!r}?); commands: "
            f"{', '.join(COMMANDS)}, or a config file"
        )


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = DEBUG in argv
    argv = [a for a in argv if a != DEBUG]
    if not argv or argv[0] not in (*COMMANDS, "-h", "--help"):
        _misspelt_command(argv[0] if argv else "")
        argv = ["run", *argv]  # the short form: python -m experiments CONFIG ...
    args = _parser().parse_args(argv)
    if args.command == "rank" and args.out is not None and args.out.suffix.lower() != ".png":
        _parser().error(
            f"rank --out {args.out}: the ranking's picture is a PNG; give a name "
            "ending in .png (its CSV and JSON are written beside it)"
        )
    enable_compilation_cache()
    command = {
        "run": _run,
        "rank": _rank,
        "compare": _compare,
        "results": _results,
    }[args.command]
    previous = warnings.showwarning
    if not debug:
        warnings.showwarning = _one_line_warning
    try:
        with _library_warnings_as_lines():
            return _guarded(command, args, debug)
    finally:
        warnings.showwarning = previous


# Seconds between re-raises of an interrupt that has not reached the command's handler yet.
INTERRUPT_RESEND_S = 0.1


@contextlib.contextmanager
def _one_interrupt():
    """Ctrl-C, or SIGTERM, as one KeyboardInterrupt that reaches the command; yields the
    acknowledgement, which returns the signal that stopped the command (None if none did).

    Python raises the interrupt in whatever code runs when the signal arrives; where that is a
    garbage-collector callback or a finalizer, the exception is printed and dropped
    ("Exception ignored in ...") and the run would go on. So after a first SIGINT it is sent
    again every ``INTERRUPT_RESEND_S`` until the command's handler calls the acknowledgement;
    one that arrives while the collector runs (its callbacks, the finalizers it calls) waits for
    the next, and one dropped elsewhere (a finalizer run outside a collection) is not printed.
    From then on SIGINT and SIGTERM are ignored, so the one-line exit cannot itself be cut short.
    """
    if threading.current_thread() is not threading.main_thread():
        yield lambda: None  # signal handlers can only be set from the main thread
        return
    caught = threading.Event()
    first: list[int] = []  # the signal that stopped the command
    resender: list[threading.Thread] = []
    collecting = [False]  # between the collector's first "start" and last "stop" callback

    def collection_starts(phase, info) -> None:
        if phase == "start":
            collecting[0] = True

    def collection_stops(phase, info) -> None:
        if phase == "stop":
            collecting[0] = False

    def resend() -> None:
        while not caught.wait(INTERRUPT_RESEND_S):
            os.kill(os.getpid(), signal.SIGINT)

    def on_stop_signal(signum, frame):
        if caught.is_set():
            return  # sent just before the resender stopped
        if not first:
            first.append(signum)
        if not resender:
            resender.append(threading.Thread(target=resend, daemon=True))
            resender[0].start()
        if not collecting[0]:  # raised inside the collector it would be dropped
            raise KeyboardInterrupt

    def acknowledge() -> int | None:
        caught.set()
        for th in resender:
            th.join()
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # also through interpreter shutdown
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if resender:
            # An interrupt raised inside code run from a string (exec or eval of text: a
            # dataclass's generated methods, a namedtuple) marks the interpreter even when it is
            # caught, and under `python -m` CPython then ends the process with SIGINT instead of
            # the command's exit status. Every string evaluation clears the mark as it starts.
            exec("pass")
        return first[0] if first else None

    def unraisable(u) -> None:
        if not isinstance(u.exc_value, KeyboardInterrupt):  # a dropped one is sent again
            unraisable_before(u)

    previous, unraisable_before = signal.signal(signal.SIGINT, on_stop_signal), sys.unraisablehook
    previous_term = signal.signal(signal.SIGTERM, on_stop_signal)
    sys.unraisablehook = unraisable
    gc.callbacks.insert(0, collection_starts)  # around the callbacks registered so far (JAX's)
    gc.callbacks.append(collection_stops)
    try:
        yield acknowledge
    finally:
        interrupted = bool(resender)
        acknowledge()
        gc.callbacks.remove(collection_starts)
        gc.callbacks.remove(collection_stops)
        sys.unraisablehook = unraisable_before
        if not interrupted:
            signal.signal(signal.SIGINT, previous)
            signal.signal(signal.SIGTERM, previous_term)


def _guarded(command, args: argparse.Namespace, debug: bool) -> int:
    """Run the command; every error one line on stderr (with ``--debug`` its traceback too)."""
    with _one_interrupt() as acknowledge:
        try:
            return command(args)
        except BaseException as e:
            stopped_by = acknowledge()  # an interrupt not yet delivered must not cut the line short
            return _one_line(
                e, debug, getattr(args, "command", "run"), stopped_by == signal.SIGTERM
            )


def _interrupted(e: BaseException | None) -> bool:
    """Whether ``e`` is a Ctrl-C, or an error it caused: an extension module whose import it
    cut short raises ImportError("initialization failed") from it (pybind11)."""
    seen = 0
    while e is not None and seen < 10:
        if isinstance(e, KeyboardInterrupt):
            return True
        e, seen = e.__cause__ or e.__context__, seen + 1
    return False


def _one_line(e: BaseException, debug: bool, command: str = "run", terminated: bool = False) -> int:
    """Print the exception ``e`` of ``command`` as one line; the exit status it gets.
    ``terminated``: the interrupt was a SIGTERM's."""
    if _interrupted(e):
        if debug:
            traceback.print_exception(e)
        print(f"{'terminated' if terminated else 'interrupted'}; rerun to resume", file=sys.stderr)
        return EXIT_TERMINATED if terminated else EXIT_INTERRUPTED
    if not isinstance(e, Exception):
        raise e  # SystemExit and the like: not an error of the command's
    if isinstance(e, ConfigError | RunDirError | ResultsError):
        if debug:
            traceback.print_exception(e)
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    if isinstance(e, BrokenPipeError):  # the reader went away (`... | head`): nothing to say
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    if isinstance(e, OSError):
        if debug:
            traceback.print_exception(e)
        where = f"{e.filename}: " if e.filename else ""
        if isinstance(e, FileExistsError | NotADirectoryError):
            what, fix = "a file stands where a directory is needed", "choose another path"
        else:
            what, fix = e.strerror or str(e), "free space or fix permissions, then rerun"
        if command == "run":
            fix += " to resume"
        print(f"error: {where}{what} ({fix})", file=sys.stderr)
        return EXIT_FAILED
    if debug:
        raise e
    first = str(e).splitlines()[0] if str(e) else ""
    print(
        f"error: {type(e).__name__}: {first} (unexpected; rerun with {DEBUG} for the traceback)",
        file=sys.stderr,
    )
    return EXIT_FAILED
