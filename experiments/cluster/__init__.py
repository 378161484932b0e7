"""Units of work as tasks: run in this process (the default) or on a Dask distributed cluster.

A *unit* is one independent piece of a run (a fold, a sweep member, an active-learning seed)
done by a module-level function ``fn(config, run_dir, unit)`` that writes only its own
checkpointed sub-directory of ``run_dir`` and returns a small picklable result. A unit run again
(a rerun of the run, or a task rescheduled after its worker died) resumes from that
sub-directory. :func:`map_units` runs the units and returns their results in unit order, so the
stage that aggregates them writes the same bytes whoever ran them.

* ``executor=None`` (the default): a plain loop in this process; Dask is never imported.
* :func:`cluster` (the CLI's ``--workers N`` / ``--scheduler ADDRESS``): a
  ``distributed.Client``; every worker first gets this process's JAX settings and compilation
  cache (``experiments.cluster._worker.WorkerSettings``), so its units compute what this process would, bit for bit.

The run directory's lock stays with the driver (the process that called ``experiments.run``):
units never take it. A unit opens the directory with :func:`task_dir`, which checks that the
directory is there and holds this run's config, so a worker without the shared filesystem fails
with the path instead of writing a second, private run.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from experiments.config import ConfigError, canonical_json
from experiments.rundir import CONFIG_NAME, RunDir, RunDirError, log

__all__ = ["ClusterError", "TaskDir", "cluster", "map_units", "task_dir"]


class ClusterError(ConfigError):
    """``--workers`` / ``--scheduler`` cannot give a cluster (reported like a bad config value)."""


class TaskDir(RunDir):
    """A run directory opened by a unit: writes without the lock, which the driver holds."""

    def _require_lock(self) -> None:
        pass


def task_dir(config: Any, run_dir: str | Path) -> TaskDir:
    """``run_dir`` for a unit of the run of ``config``; raises RunDirError naming the path when
    the directory is missing (a worker that does not share the filesystem) or holds another run."""
    path = Path(run_dir)
    stored = path / CONFIG_NAME
    if not stored.is_file():
        raise RunDirError(
            f"{stored}: not found on the worker (pid {os.getpid()}); every worker must see the "
            "run directory at the same path (a shared filesystem)"
        )
    if stored.read_text(encoding="utf-8") != canonical_json(config):
        raise RunDirError(f"{path}: holds another run's {CONFIG_NAME} than this unit's")
    return TaskDir(path)


def _timed(fn: Callable, config: Any, run_dir: str, unit: Any) -> tuple[Any, float]:
    t0 = time.perf_counter()
    return fn(config, Path(run_dir), unit), time.perf_counter() - t0


def map_units(
    fn: Callable[..., Any],
    config: Any,
    run_dir: str | Path,
    units: Iterable[Any],
    *,
    executor: Any = None,
    desc: str = "tasks",
    **local: Any,
) -> list[Any]:
    """``[fn(config, run_dir, u) for u in units]``, in unit order, in this process or as one task
    per unit on ``executor`` (a ``distributed.Client``) behind one progress bar.

    local: keyword arguments only the in-process loop passes to ``fn`` (objects of this process,
    such as an iteration hook or a dataset already in memory); tasks rebuild them from
    ``run_dir``. A failed task raises its own exception here, after the other tasks are cancelled.
    """
    units = list(units)
    if executor is None:
        return [fn(config, Path(run_dir), u, **local) for u in units]
    from distributed import as_completed
    from tqdm.auto import tqdm

    tag = uuid.uuid4().hex[:8]
    # Absolute: a worker started in another directory reads the same run directory.
    where = str(Path(run_dir).absolute())
    futures = [
        executor.submit(_timed, fn, config, where, u, key=f"{fn.__name__}-{u}-{tag}", pure=False)
        for u in units
    ]
    try:
        with tqdm(total=len(futures), desc=desc, unit="task", file=sys.stderr) as bar:
            for f in as_completed(futures):
                f.result()  # raises the task's exception
                bar.update(1)
        out = []
        for u, f in zip(units, futures, strict=True):
            result, seconds = f.result()
            log(f"{desc}: unit {u} took {seconds:.1f} s")
            out.append(result)
        return out
    finally:
        for f in futures:
            f.cancel()


class _InterruptedCall(logging.Filter):
    """Drops the traceback Dask logs when Ctrl-C stops a blocking client call: the cancel
    callback of ``distributed.utils.sync`` then reads a variable the interrupt left unset (a
    NameError, logged through tornado), which would print after the one-line exit."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "sync.<locals>.cancel" not in record.getMessage()


def _quiet_interrupts() -> None:
    tornado = logging.getLogger("tornado.application")
    if not any(isinstance(f, _InterruptedCall) for f in tornado.filters):
        tornado.addFilter(_InterruptedCall())


@contextlib.contextmanager
def _stop_signals_ignored() -> Iterator[None]:
    """SIGINT and SIGTERM ignored in the block (in the main thread; elsewhere Python delivers
    none). While local worker processes start, so that they inherit them ignored (Python keeps an
    ignored SIGINT at startup): Ctrl-C reaches every process of the terminal's group, a batch
    system's SIGTERM every process of the job, and only the driver should answer (one line, then
    it ends the workers and shuts the cluster down); a worker would print its own
    KeyboardInterrupt traceback, or die and be restarted by its nanny. And while the cluster
    closes after an interrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


@contextlib.contextmanager
def cluster(workers: int | None = None, scheduler: str | None = None) -> Iterator[Any]:
    """The executor for :func:`map_units`: ``None`` (in-process) when neither is given, a
    ``distributed.Client`` of a new ``LocalCluster`` of ``workers`` single-threaded worker
    processes, or of the running scheduler at ``scheduler``. Raises ClusterError naming the
    address it cannot reach, or when Dask is not installed (the ``cluster`` extra)."""
    if workers is None and scheduler is None:
        yield None
        return
    if workers is not None and scheduler is not None:
        raise ClusterError("--workers and --scheduler: give one (a local cluster or a running one)")
    if workers is not None and workers < 1:
        raise ClusterError(f"--workers: expected a positive number of workers, got {workers}")
    try:
        import distributed
    except ImportError as e:
        raise ClusterError(
            f"--workers / --scheduler need Dask distributed (pip install -e '.[cluster]'): {e}"
        ) from e
    # The scheduler of a local cluster runs in this process: its INFO lines (every connection,
    # every plugin) would bury the progress bar.
    logging.getLogger("distributed").setLevel(logging.WARNING)
    _quiet_interrupts()
    with contextlib.ExitStack() as stack:
        if workers is not None:
            with _stop_signals_ignored():
                local = distributed.LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    # the scheduler's HTTP routes on a free port: several clusters on one machine;
                    # a worker busy compiling on a loaded machine can miss heartbeats for minutes
                    # (Dask's 5-minute default restarted one mid-fold); a killed worker's closed
                    # connection is still noticed at once
                    scheduler_kwargs={"dashboard_address": ":0", "worker_ttl": "30 minutes"},
                    silence_logs=logging.ERROR,
                )
            stack.enter_context(local)
            client = stack.enter_context(distributed.Client(local))
            log(f"cluster: {workers} local worker processes")
        else:
            try:
                client = stack.enter_context(distributed.Client(scheduler, timeout=10))
            except (OSError, TimeoutError, ValueError) as e:
                raise ClusterError(
                    f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({e})"
                ) from e
            log(
                f"cluster: scheduler {scheduler}, {len(client.scheduler_info()['workers'])} workers"
            )
        from experiments.cluster._worker import WorkerSettings

        client.register_plugin(WorkerSettings())
        try:
            yield client
        except BaseException:
            # Closed whole, Ctrl-C ignored meanwhile: a second one (or the CLI's resend of the
            # first) would cut the close short and leave workers running, which print after the
            # driver's last line ("interrupted; rerun to resume").
            with _stop_signals_ignored(), _dask_logs_silenced():
                if workers is not None:
                    _stop_local_workers(local)
                stack.close()
            raise


def _stop_local_workers(local: Any) -> None:
    """Ends the local cluster's worker processes at once, for a run that stops (Ctrl-C, or a
    unit's error): asked to close, a worker busy in a unit finishes it first, printing its
    lines, and its heartbeat to a scheduler that is going away logs a traceback. A unit writes
    each file whole, so a killed one leaves nothing a rerun cannot resume from. Each nanny is
    told first that its worker is not to be restarted."""
    for nanny in list(local.workers.values()):
        pid = nanny.pid  # None once its process is gone
        nanny.close_gracefully(reason="run stopped")
        if pid:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


@contextlib.contextmanager
def _dask_logs_silenced() -> Iterator[None]:
    """Dask's own log lines off in the block: closing a cluster whose workers were killed logs
    each lost worker and task, after the run has said why it stops."""
    dask_logger = logging.getLogger("distributed")
    level = dask_logger.level
    dask_logger.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        dask_logger.setLevel(level)
