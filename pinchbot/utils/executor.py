"""Fan-out of independent jobs (demonstrations, evaluation episodes) over processes or a Ray cluster.

One small interface, two implementations:

* ``LocalExecutor(workers)``: this machine's processes (``workers=1``: in this process, no pool);
* ``RayExecutor(address=None)``: a Ray cluster (``address="auto"`` or ``"ray://host:10001"``), or a
  local Ray instance when no address is given. ``ray`` is an optional extra:
  ``pip install 'pinchbot[ray]'``.

``executor.map(fn, items, initializer=None, initargs=())`` returns an iterator over
``fn(item)`` for every item, **in the order of the items**, as soon as each next one is done (so a
caller can store results while later ones still run). ``map_unordered`` yields ``(index, result)``
pairs as they finish. ``initializer(*initargs)`` runs once in every worker before its first job
(e.g. load a policy and make an env once per process; ``fn`` then finds them in a module global).

Results do not depend on the executor or the number of workers as long as every job is a pure
function of its item (its seeds are in the item): that is how collection and evaluation are written,
so ``LocalExecutor(1)``, ``LocalExecutor(8)`` and ``RayExecutor()`` give identical results.
Local worker processes die with the process that started them (:func:`die_with_parent`): a SIGKILLed
``pinchbot experiment --jobs 2`` or ``eval --workers 4`` leaves nothing running.
``fn``, ``initializer`` and the items must be picklable (module-level functions).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol

EXECUTORS = ("local", "ray")
RAY_EXTRA_HINT = "pip install 'pinchbot[ray]'"


class Executor(Protocol):
    """Runs independent jobs; see the module docstring."""

    def map(
        self, fn: Callable, items: Iterable, initializer: Callable | None = None, initargs: tuple = ()
    ) -> Iterator[Any]: ...

    def map_unordered(
        self, fn: Callable, items: Iterable, initializer: Callable | None = None, initargs: tuple = ()
    ) -> Iterator[tuple[int, Any]]: ...


class LocalExecutor:
    """Processes on this machine; ``workers=1`` runs the jobs in this process unless ``fresh``.

    start_method: how worker processes start ("spawn" by default: safe with torch and numba threads
    on every platform; "fork" starts faster on Linux). fresh: run even a single job in a new worker
    process (a clean interpreter, e.g. for a long training after other work in this one).
    """

    def __init__(self, workers: int = 1, start_method: str = "spawn", fresh: bool = False):
        if not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        self.workers = workers
        self.start_method = start_method
        self.fresh = fresh

    def map(self, fn, items, initializer=None, initargs=()):
        items = list(items)
        results: dict[int, Any] = {}
        nxt = 0
        for i, res in self.map_unordered(fn, items, initializer, initargs):
            results[i] = res
            while nxt in results:
                yield results.pop(nxt)
                nxt += 1

    def map_unordered(self, fn, items, initializer=None, initargs=()):
        items = list(items)
        if (self.workers == 1 or len(items) <= 1) and not self.fresh:
            if initializer is not None:
                initializer(*initargs)
            for i, item in enumerate(items):
                yield i, fn(item)
            return
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        pool = ProcessPoolExecutor(
            min(self.workers, len(items)),
            mp_context=mp.get_context(self.start_method),
            initializer=_start_worker,
            initargs=(os.getpid(), initializer, initargs),
        )
        try:
            futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
        except BaseException:  # a job failed, Ctrl-C, or the caller stopped early: drop the rest
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=True)


def die_with_parent(parent_pid: int) -> None:
    """Make this process receive SIGKILL when its parent dies (Linux ``PR_SET_PDEATHSIG``), so a killed
    command leaves no worker behind (nor, once its workers are gone, multiprocessing's resource
    tracker, which lives as long as a process holds its pipe). Elsewhere this does nothing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL))  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent_pid:  # the parent died before the prctl: nobody would signal us
        os._exit(1)


def _start_worker(parent_pid: int, initializer, initargs) -> None:
    die_with_parent(parent_pid)
    if initializer is not None:
        initializer(*initargs)


class _Worker:
    """A Ray actor body: runs the initializer once, then jobs."""

    def __init__(self, initializer, initargs):
        if initializer is not None:
            initializer(*initargs)

    def run(self, fn, item):
        return fn(item)


class RayExecutor:
    """Jobs on a pool of Ray actors (one CPU each) that each ran the initializer, if any, once.

    address: the cluster to join (``"auto"``, ``"ray://head:10001"``); None starts a local instance
    unless this process is already connected. workers: how many actors run the jobs (default: the
    cluster's CPUs). init_kwargs: passed to ``ray.init`` (e.g.
    ``num_cpus=1``, ``runtime_env={...}`` to ship this package to a remote cluster). Ray starts (or
    is joined) at the first ``map``, not here.
    """

    def __init__(self, address: str | None = None, workers: int | None = None, **init_kwargs):
        try:
            import ray
        except ImportError as e:
            raise ImportError(f"the Ray executor needs the optional extra 'ray': {RAY_EXTRA_HINT}") from e
        if workers is not None and (not isinstance(workers, int) or workers < 1):
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        self._ray = ray
        self.address = address
        self.init_kwargs = {"include_dashboard": False, "log_to_driver": False, **init_kwargs}
        self._workers = workers

    @property
    def workers(self) -> int:
        """How many actors run jobs: as given, else the cluster's CPUs (connects)."""
        self._connect()
        return self._workers or max(int(self._ray.cluster_resources().get("CPU", 1)), 1)

    def _connect(self) -> None:
        if not self._ray.is_initialized():
            self._ray.init(address=self.address, **self.init_kwargs)

    def _actors(self, items, initializer, initargs) -> list:
        """Actors for these items, each having run the initializer once."""
        self._connect()
        actor = self._ray.remote(num_cpus=1)(_Worker)
        return [actor.remote(initializer, initargs) for _ in range(min(self.workers, max(len(items), 1)))]

    # Jobs always run on actors, killed when the iteration ends (all done, a failed job, Ctrl-C, or
    # the caller stopping early). Plain tasks stopped with ``ray.cancel`` race with their own
    # completion inside Ray (a RAY_CHECK in TaskManager::CompletePendingTask that takes the driver
    # down, ray-project/ray PR 54798); killing actors does not.
    def map(self, fn, items, initializer=None, initargs=()):
        from ray.util import ActorPool

        items = list(items)
        actors = self._actors(items, initializer, initargs)
        try:
            yield from ActorPool(actors).map(lambda a, item: a.run.remote(fn, item), items)
        finally:
            self._kill(actors)

    def map_unordered(self, fn, items, initializer=None, initargs=()):
        from ray.util import ActorPool

        items = list(items)
        actors = self._actors(items, initializer, initargs)
        try:
            yield from ActorPool(actors).map_unordered(
                lambda a, job: _indexed(a, fn, job), list(enumerate(items))
            )
        finally:
            self._kill(actors)

    def _kill(self, actors) -> None:
        for a in actors:
            self._ray.kill(a)


def _indexed(actor, fn, job):
    i, item = job
    return actor.run.remote(_IndexedFn(fn, i), item)


class _IndexedFn:
    """fn(item) -> (i, fn(item)), picklable."""

    def __init__(self, fn, i):
        self.fn, self.i = fn, i

    def __call__(self, item):
        return self.i, self.fn(item)


def make_executor(name: str = "local", workers: int = 1, address: str | None = None) -> Executor:
    """An executor by name (``"local"`` or ``"ray"``; ``address`` only for Ray), or a ValueError."""
    if name == "local":
        if address is not None:
            raise ValueError("--address is only for the Ray executor (--executor ray)")
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(address=address, workers=workers if workers > 1 else None)
    raise ValueError(f"executor must be one of {EXECUTORS}, got {name!r}")
