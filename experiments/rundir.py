"""The run directory: one type for every kind of run (experiment, sweep, active learning).

A run directory holds one run of one config. :class:`RunDir` is the only code that decides
whether a directory may be used and that writes into it:

* **exclusive lock** -- :meth:`RunDir.locked` holds ``fcntl.flock`` on ``.lock`` (which names
  the holder's pid) for the whole run; a second process on the same directory gets
  :class:`RunDirLocked` naming that pid, and exits without touching anything. The kernel drops
  the lock when the holder ends, even on SIGKILL, so a killed run never blocks its rerun.
* **prepare** -- :meth:`RunDir.prepare` refuses a non-empty directory that is not a run
  directory, refuses a stored ``config.json`` that differs from the requested config (naming
  the differing keys; only ``description`` and ``report.*`` may change, and then the report
  outputs are dropped so the report is redone) or that is damaged or missing beside a run's
  files, and with ``force`` starts over.
* **damaged files** -- :meth:`RunDir.read_or_drop` reads a stored result; one that does not
  parse is removed with one warning line naming it, so its stage recomputes it.
* **atomic writes** -- every file goes through ``experiments._io`` (temp file, fsync, rename).
* **stages and timings** -- :meth:`RunDir.stage` runs one stage, logs it, records its seconds in
  ``timings.json`` (a stage reused on resume keeps its first timing) and which stages were reused.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
import sys
import time
from collections.abc import Callable, Collection, Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

from experiments import _io
from experiments.config import (
    canonical_json,
    config_diff,
    config_to_dict,
    defaults_of,
    with_defaults,
)
from experiments.provenance import provenance

__all__ = ["DAMAGED", "RunDir", "RunDirError", "RunDirLocked", "damage_reason", "log", "show_bars"]

T = TypeVar("T")
LOCK_NAME = ".lock"
CONFIG_NAME = "config.json"
TIMINGS_NAME = "timings.json"
# Files only a run writes: a directory holding one of them is a run directory that lost its
# config.json (``--force`` may start it over), not a stranger's directory.
PROVENANCE_NAME = "provenance.json"
RUN_FILES = (
    TIMINGS_NAME,
    "dataset.npz",
    "events.json",
    "extraction.json",
    "machine.json",
    "evaluation.json",
    "summary.json",
)
# What parsing a damaged stored file raises (json, the records' from_dict, Machine.from_json).
DAMAGED = (ValueError, KeyError, TypeError, IndexError, AttributeError, UnicodeDecodeError)


class RunDirError(ValueError):
    """The run directory cannot be used for this config (differs, or is not a run directory)."""


class RunDirLocked(RunDirError):
    """Another process holds the run directory's lock."""

    def __init__(self, path: Path, pid: int | None):
        self.pid = pid
        who = f"process {pid}" if pid is not None else "another process (pid not yet written)"
        super().__init__(
            f"{path}: in use by {who}, which holds {path / LOCK_NAME}; wait for it to end "
            "or choose another --out"
        )


def log(msg: str) -> None:
    """Progress line on stderr (stdout carries the summary), on a line of its own above any
    progress bar this process draws (tqdm lifts the bar and draws it again below). A process
    without bars (a Dask worker) prints it plainly: tqdm's write takes a lock it would first
    have to create, late enough to print after its driver's last line."""
    if show_bars():
        from tqdm import tqdm

        tqdm.write(msg, file=sys.stderr)
        sys.stderr.flush()
    else:
        print(msg, file=sys.stderr, flush=True)


def show_bars() -> bool:
    """Whether this process draws progress bars: not where ``TQDM_DISABLE`` is set, as in a Dask
    worker (``experiments.cluster._worker``), whose driver draws one bar over all tasks. Read at
    each bar, since tqdm reads the variable only when it is imported."""
    return os.environ.get("TQDM_DISABLE", "").lower() in ("", "0", "false")


def damage_reason(e: BaseException) -> str:
    """One line of what is wrong with a file's content."""
    if isinstance(e, json.JSONDecodeError):
        return f"not JSON ({e.msg} at line {e.lineno})"
    if isinstance(e, UnicodeDecodeError):
        return "not UTF-8 text"
    if isinstance(e, KeyError):
        return f"missing key {e}"
    if isinstance(e, TypeError | AttributeError | IndexError):  # JSON, of the wrong shape
        return "JSON, but not of the layout the run writes there"
    return (str(e) or type(e).__name__).splitlines()[0]


def _is_bookkeeping(p: Path) -> bool:
    return p.name == LOCK_NAME or p.name.startswith(".tmp-")


class RunDir:
    """One run directory (see the module docstring). Not thread-safe; one per process and run."""

    def __init__(self, path: str | Path, *, report_files: tuple[str, ...] = ()):
        """report_files: what the report stage writes -- dropped when only report keys change."""
        self.path = Path(path)
        self.report_files = report_files
        self.timings: dict[str, float] = {}
        self.resumed: list[str] = []
        self._lock_fd: int | None = None

    # ----------------------------------------------------------------- lock
    @contextlib.contextmanager
    def locked(self) -> Iterator[RunDir]:
        """Hold the exclusive lock for the block; raises RunDirLocked naming the holder's pid."""
        self._check_usable()
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            where = Path(e.filename) if e.filename else self.path
            fix = (
                "a parent of it is a file"
                if e.errno in (errno.ENOTDIR, errno.EEXIST)
                else "make it writable"
            )
            raise RunDirError(
                f"{where}: cannot create the run directory's lock {self.path / LOCK_NAME} "
                f"({e.strerror or e}; {fix}, or choose another --out)"
            ) from e
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip()
            os.close(fd)
            raise RunDirLocked(self.path, int(holder) if holder.isdigit() else None) from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            os.fsync(fd)
            self._lock_fd = fd
            yield self
        finally:
            self._lock_fd = None
            os.close(fd)  # releases the flock; the file stays (harmless, reused next time)

    def _require_lock(self) -> None:
        if self._lock_fd is None:
            raise RuntimeError(f"{self.path}: RunDir used for writing without holding its lock")

    # ----------------------------------------------------------------- prepare
    def _check_usable(self, *, force: bool | None = None) -> None:
        """Refuse a file, or a non-empty directory that is not a run directory. A run directory
        that lost its config.json (it holds RUN_FILES) passes the lock's check (force=None) and
        is refused by prepare unless ``force``."""
        p = self.path
        if p.exists() and not p.is_dir():
            raise RunDirError(f"{p}: exists and is not a directory (choose another --out)")
        if not p.is_dir() or (p / CONFIG_NAME).is_file():
            return
        if not any(not _is_bookkeeping(c) for c in p.iterdir()):
            return
        if not any((p / n).exists() for n in RUN_FILES):
            raise RunDirError(
                f"{p}: not empty and has no {CONFIG_NAME}, so it is not a run directory; "
                "refusing to write into it (choose another --out)"
            )
        if force is False:
            raise RunDirError(
                f"{p / CONFIG_NAME}: missing beside a run's files, so they cannot be checked "
                "against the config (use --force to start over, or another --out)"
            )

    def prepare(self, config: Any, *, force: bool = False) -> None:
        """Check the stored config against ``config`` (a config dataclass) and store it.

        force: remove the previous run's files first (only in a run directory).
        Raises RunDirError naming the differing keys (``description`` and ``report.*`` may
        differ: then ``report_files`` are removed so the report is redone).
        """
        self._require_lock()
        self._check_usable(force=force)
        stored = self.path / CONFIG_NAME
        if force and any(not _is_bookkeeping(c) for c in self.path.iterdir()):
            log(f"--force: removing the previous run in {self.path}")
            self.clear()
        if stored.is_file():
            try:
                previous = _io.read_json(stored)
                if not isinstance(previous, dict):
                    raise ValueError(f"a JSON {type(previous).__name__}, not an object")
            except DAMAGED as e:
                raise RunDirError(
                    f"{stored}: damaged ({damage_reason(e)}), so the run's files cannot be checked "
                    "against the config (use --force to start over, or another --out)"
                ) from e
            # A key the stored config lacks (written before that field existed) is its default.
            previous = with_defaults(previous, _io.roundtrip(defaults_of(config)))
            diff = config_diff(previous, _io.roundtrip(config_to_dict(config)))
            hard = [k for k in diff if not (k == "description" or k.startswith("report."))]
            if hard:
                raise RunDirError(
                    f"{self.path}: the stored config differs from the requested one in "
                    + ", ".join(hard)
                    + " (use --force to start over, or another --out)"
                )
            if diff:  # only report settings changed: keep the results, redo the report
                self.remove(*self.report_files)
        _io.write_text(stored, canonical_json(config))
        # Where this invocation's results come from: commit, machine, load (docs/results.md).
        _io.write_json(self.path / PROVENANCE_NAME, provenance())
        had = self.exists(TIMINGS_NAME)
        self.timings = self.read_or_drop(TIMINGS_NAME, _timings) or {}
        if had and not self.exists(TIMINGS_NAME):  # damaged: the stages' times are lost
            self.write_json(TIMINGS_NAME, self.timings)
        self.resumed = []

    def clear(self, only: Collection[str] | None = None) -> None:
        """Remove every file of the run, its config.json too (the lock stays); with ``only``,
        nothing where the directory holds a file not named there."""
        self._require_lock()
        names = {c.name for c in self.path.iterdir() if not _is_bookkeeping(c)}
        if only is not None and not names <= set(only):
            return
        for child in self.path.iterdir():
            if _is_bookkeeping(child):
                continue
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()

    # ----------------------------------------------------------------- files
    def __truediv__(self, name: str) -> Path:
        return self.path / name

    def exists(self, *names: str) -> bool:
        return all((self.path / n).exists() for n in names)

    def read_json(self, name: str) -> Any:
        return _io.read_json(self.path / name)

    def read_text(self, name: str) -> str:
        return (self.path / name).read_text(encoding="utf-8")

    def read_or_drop(
        self, name: str, parse: Callable[[Any], T], *, json_file: bool = True
    ) -> T | None:
        """``parse`` of the stored file ``name`` (its JSON value, or its text if not
        ``json_file``); None if it is missing, or damaged: then it is removed with one warning
        line naming it, so that its stage computes it again."""
        path = self.path / name
        if not path.is_file():
            return None
        try:
            text = path.read_text(encoding="utf-8")
            return parse(json.loads(text) if json_file else text)
        except DAMAGED as e:
            log(f"warning: {path}: damaged ({damage_reason(e)}); recomputing it")
            self.remove(name)
            return None

    def write_json(self, name: str, obj: Any) -> None:
        self._require_lock()
        _io.write_json(self.path / name, obj)

    def write_text(self, name: str, text: str) -> None:
        self._require_lock()
        _io.write_text(self.path / name, text)

    def write_with(self, name: str, writer: Callable[[Path], Any]) -> None:
        self._require_lock()
        _io.write_with(self.path / name, writer)

    def remove(self, *names: str) -> None:
        """Delete files or folders (missing ones are fine)."""
        self._require_lock()
        for n in names:
            p = self.path / n
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink(missing_ok=True)

    # ----------------------------------------------------------------- stages
    def stage(self, name: str, fn: Callable[[], tuple[T, bool]]) -> T:
        """Run one stage: ``fn() -> (value, reused)``; log it, time it, record a reuse."""
        t0 = time.perf_counter()
        value, reused = fn()
        if reused:
            self.resumed.append(name)
            log(f"{name}: already done, reused")
        else:
            self.timings[name] = time.perf_counter() - t0
            self.write_json(TIMINGS_NAME, self.timings)
            log(f"{name}: done in {self.timings[name]:.1f} s")
        return value

    def stage_timings(self, order: tuple[str, ...]) -> Mapping[str, float]:
        """Seconds per stage in ``order`` (stages never run are absent)."""
        return {k: self.timings[k] for k in order if k in self.timings}


def _timings(d: Any) -> dict[str, float]:
    if not isinstance(d, dict) or not all(isinstance(v, int | float) for v in d.values()):
        raise ValueError("expected an object of seconds per stage")
    return {str(k): float(v) for k, v in d.items()}
