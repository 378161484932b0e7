"""The worker side of a Dask cluster (imported only when one is used: it needs ``distributed``)."""

from __future__ import annotations

import atexit
import os
import threading
from pathlib import Path
from typing import Any

from distributed import WorkerPlugin

__all__ = ["JAX_OPTIONS", "WorkerSettings"]

# JAX options that change what a program computes or where it runs; a worker copies the driver's.
JAX_OPTIONS = (
    "jax_enable_x64",
    "jax_default_matmul_precision",
    "jax_platforms",
    "jax_numpy_rank_promotion",
    "jax_numpy_dtype_promotion",
    "jax_default_prng_impl",
    "jax_threefry_partitionable",
)


class WorkerSettings(WorkerPlugin):
    """A Dask worker plugin: the driver's ``XLA_FLAGS``, JAX options and compilation cache in the
    worker before its first task (workers of one machine share the cache directory), and no
    progress bars of its own (the driver shows one over all tasks). Refuses a worker whose JAX
    already started with another device count (its programs would differ)."""

    name = "polyflap-worker-settings"

    def __init__(self) -> None:
        import jax

        self.xla_flags = os.environ.get("XLA_FLAGS")
        self.options = {k: getattr(jax.config, k) for k in JAX_OPTIONS if hasattr(jax.config, k)}
        self.n_devices = len(jax.local_devices())
        cache = jax.config.jax_compilation_cache_dir
        # enable_compilation_cache puts entries in base/<config tag>: the worker computes its tag.
        self.cache_base = str(Path(cache).parent) if cache else None

    def setup(self, worker: Any = None) -> None:
        os.environ["TQDM_DISABLE"] = "1"
        # tqdm's default lock is a multiprocessing semaphore: a worker ended mid-task (the
        # cluster closing after Ctrl-C) would leak it, and the resource tracker would warn
        # after the driver's last line.
        from tqdm import tqdm

        tqdm.set_lock(threading.RLock())
        # A worker process ends without the interpreter's finalization: torn down there, a
        # thread of XLA's that is still running aborts the process with a C++ runtime message
        # ("FATAL: exception not rethrown") after the driver's last line. The driver holds the
        # results; the worker has nothing left to flush.
        atexit.register(os._exit, 0)
        if self.xla_flags is not None:
            os.environ["XLA_FLAGS"] = self.xla_flags
        import jax

        for k, v in self.options.items():
            jax.config.update(k, v)
        n = len(jax.local_devices())
        if n != self.n_devices:
            raise RuntimeError(
                f"worker pid {os.getpid()}: JAX has {n} local devices, the driver {self.n_devices} "
                f"(XLA_FLAGS={self.xla_flags!r}); start the worker with the driver's XLA_FLAGS"
            )
        if self.cache_base is not None:
            from experiments._jax_cache import enable_compilation_cache

            enable_compilation_cache(self.cache_base)
