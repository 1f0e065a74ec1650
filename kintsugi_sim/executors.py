"""Where work units run: in-process, a local process pool, or Ray — one interface.

An executor receives a picklable *worker factory* (a zero-argument callable returning a callable
``worker(unit) -> result``) and a sequence of units.  Every worker process or Ray actor calls the factory
once, so each owns its own simulator, and then processes units one at a time.  Results are yielded as
they finish, tagged with the unit's position; callers that need a fixed order sort by it.  Nothing in the
result may depend on which worker ran a unit — that is the caller's contract, checked in the tests by
comparing tables from 1 worker, 2 workers and Ray.

:meth:`Executor.imap_ready` runs units that become ready while others run (a campaign whose evaluation
may start as soon as its policy is trained): the caller's ``ready()`` is asked for new units after every
completion, and a worker that falls idle takes the next ready unit at once.

Every executor takes ``physics_threads``: with a positive count, the envs its workers build step their
slots on MuJoCo's batch executor with that many threads (:mod:`kintsugi_sim.task.batch_physics`;
bit-identical outcomes), instead of the loop engine.  On one machine, one in-process worker with
``physics_threads`` = cores (``SerialExecutor(physics_threads=2)``) shares the cores through threads in one
process; the process pool and Ray are for many machines, or for work whose Python side dominates.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

WorkerFactory = Callable[[], Callable[[Any], Any]]

EXECUTOR_KINDS = ("serial", "local", "ray")


def default_num_workers() -> int:
    """Worker count sized to the machine: the CPUs this process may use (at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def _check_physics_threads(physics_threads: int) -> int:
    if int(physics_threads) < 0:
        raise ValueError(f"physics_threads must be >= 0 (0 = the loop engine), got {physics_threads}")
    return int(physics_threads)


def _physics_context(physics_threads: int):
    """Context in which envs built get the batch engine with ``physics_threads`` threads (none for 0)."""
    if not physics_threads:
        return contextlib.nullcontext()
    from kintsugi_sim.task.batch_physics import use_physics

    return use_physics("batch", physics_threads)


def _set_process_physics(physics_threads: int) -> None:
    """Make the batch engine the default of every env this (worker) process builds, for its lifetime."""
    if physics_threads:
        from kintsugi_sim.task.batch_physics import set_default_physics

        set_default_physics("batch", physics_threads)


class Executor(ABC):
    """Runs units on workers built from a factory; subclasses decide where."""

    num_workers: int = 1
    #: Threads of the batch physics engine of each worker's envs; 0 = the loop engine.
    physics_threads: int = 0

    @abstractmethod
    def imap_unordered(self, factory: WorkerFactory, units: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, worker(units[index]))`` pairs in completion order."""

    def imap_ready(self, factory: WorkerFactory, ready: Callable[[], Sequence[Any]]) -> Iterator[tuple[Any, Any]]:
        """Yield ``(unit, worker(unit))`` pairs in completion order, asking ``ready()`` for new units as it goes.

        Parameters
        ----------
        factory : callable
            Picklable worker factory (see the module docstring).
        ready : callable
            Returns the units that may run now and were not returned before (the caller tracks which it
            handed out); it is called once at the start and again after every completion.  The run ends when
            nothing is running or queued and ``ready()`` returns nothing.

        Notes
        -----
        When a unit raises, no new unit starts; the units still running finish and are yielded, and then
        the first error is raised, so a caller that logs every yielded unit loses no finished work.

        This default runs in waves (every unit of one ``ready()`` call, then the next call); the process
        pool and Ray keep each worker busy with the next ready unit instead.
        """
        while True:
            batch = list(ready())
            if not batch:
                return
            for index, result in self.imap_unordered(factory, batch):
                yield batch[index], result

    def close(self) -> None:  # noqa: B027 - an optional hook: executors without workers keep the no-op
        """Release workers (no-op by default)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def describe(self) -> str:
        threads = f", physics_threads={self.physics_threads}" if self.physics_threads else ""
        return f"{type(self).__name__}(num_workers={self.num_workers}{threads})"


def _imap_ready_loop(ready: Callable[[], Sequence[Any]], capacity: int, *, submit: Callable[[Any], Any],
                     wait_any: Callable[[list], Sequence[Any]], collect: Callable[[Any], Any]
                     ) -> Iterator[tuple[Any, Any]]:
    """The scheduling loop of :meth:`Executor.imap_ready` for executors that keep ``capacity`` units running.

    Parameters
    ----------
    ready : callable
        As in :meth:`Executor.imap_ready`.
    capacity : int
        Units running at once (one per worker).
    submit : callable
        ``submit(unit) -> handle``: start a unit on a free worker.
    wait_any : callable
        ``wait_any(handles) -> finished handles`` (at least one); blocks until one finishes.
    collect : callable
        ``collect(handle) -> result``: the unit's result (raises the unit's error) and frees its worker.
    """
    queue: deque = deque()
    running: dict[Any, Any] = {}
    error: Exception | None = None
    while True:
        if error is None:
            queue.extend(ready())
            while queue and len(running) < capacity:
                unit = queue.popleft()
                running[submit(unit)] = unit
        if not running:
            break
        for handle in wait_any(list(running)):
            unit = running.pop(handle)
            try:
                result = collect(handle)
            except Exception as exc:  # a failed unit: let the running ones finish and be yielded first
                error = error or exc
                continue
            yield unit, result
    if error is not None:
        raise error


class SerialExecutor(Executor):
    """Runs every unit in the calling process with one worker (debugging, tests, replay; one machine).

    Parameters
    ----------
    physics_threads : int, optional
        With a positive count the worker's envs step on MuJoCo's batch executor on that many threads
        (the one-machine executor: threads before processes); 0 (default) keeps the loop engine.
    """

    num_workers = 1

    def __init__(self, physics_threads: int = 0):
        self.physics_threads = _check_physics_threads(physics_threads)

    def imap_unordered(self, factory, units):
        # workers may build their envs lazily, on their first unit: every call runs inside the context
        with _physics_context(self.physics_threads):
            worker = factory()
        for index, unit in enumerate(units):
            with _physics_context(self.physics_threads):
                result = worker(unit)
            yield index, result


# Module-level state of a pool worker process: the worker built by the factory in the initializer.
_POOL_WORKER: Callable[[Any], Any] | None = None


def _pool_init(factory: WorkerFactory, physics_threads: int = 0) -> None:
    global _POOL_WORKER
    _set_process_physics(physics_threads)
    _POOL_WORKER = factory()


def _pool_call(index: int, unit: Any) -> tuple[int, Any]:
    assert _POOL_WORKER is not None, "pool worker used before its initializer ran"
    return index, _POOL_WORKER(unit)


class LocalPoolExecutor(Executor):
    """A pool of ``num_workers`` local processes (``spawn`` start method), each owning one worker.

    Parameters
    ----------
    num_workers : int, optional
        Process count; defaults to :func:`default_num_workers`.
    max_in_flight : int, optional
        Units submitted ahead per worker; bounds memory for large campaigns.
    physics_threads : int, optional
        Batch-engine threads of each worker process's envs (0, default: the loop engine).  Workers ×
        threads above the cores oversubscribe them.
    """

    def __init__(self, num_workers: int | None = None, max_in_flight: int = 4, physics_threads: int = 0):
        self.num_workers = int(num_workers or default_num_workers())
        if self.num_workers < 1:
            raise ValueError(f"num_workers must be >= 1, got {num_workers}")
        self.max_in_flight = max(1, int(max_in_flight))
        self.physics_threads = _check_physics_threads(physics_threads)
        self._pool: ProcessPoolExecutor | None = None
        self._factory: WorkerFactory | None = None

    def _ensure_pool(self, factory: WorkerFactory) -> ProcessPoolExecutor:
        if self._pool is not None and self._factory is factory:
            return self._pool
        self.close()
        # spawn: MuJoCo / EGL contexts and threads must not be inherited through fork.
        self._pool = ProcessPoolExecutor(
            max_workers=self.num_workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_pool_init,
            initargs=(factory, self.physics_threads),
        )
        self._factory = factory
        return self._pool

    def imap_unordered(self, factory, units):
        pool = self._ensure_pool(factory)
        pending = set()
        queue = iter(enumerate(units))
        limit = self.num_workers * self.max_in_flight
        exhausted = False
        while True:
            while not exhausted and len(pending) < limit:
                try:
                    index, unit = next(queue)
                except StopIteration:
                    exhausted = True
                    break
                pending.add(pool.submit(_pool_call, index, unit))
            if not pending:
                return
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                yield future.result()

    def imap_ready(self, factory, ready):
        pool = self._ensure_pool(factory)
        # one unit per worker: a unit that becomes ready later is not stuck behind a pre-submitted backlog
        return _imap_ready_loop(
            ready, self.num_workers,
            submit=lambda unit: pool.submit(_pool_call, 0, unit),
            wait_any=lambda futures: wait(futures, return_when=FIRST_COMPLETED)[0],
            collect=lambda future: future.result()[1])

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
            self._factory = None


#: Local Ray starts tried before the error is raised.  Ray 2.60 waits a fixed 30 s (not configurable) for a new
#: node's raylet to register with its GCS; a loaded 2-core machine can exceed that.  A second start finds
#: Ray's modules and files in the page cache and is much quicker, so one retry is enough in practice.
RAY_START_ATTEMPTS = 2


def _is_start_timeout(err: BaseException) -> bool:
    text = str(err).lower()
    return "timed out" in text or "timeout" in text


def start_local_ray(ray, num_cpus: int, attempts: int = RAY_START_ATTEMPTS, log=None) -> int:
    """Start a local Ray instance with ``num_cpus`` CPUs, retrying a start that timed out.

    Parameters
    ----------
    ray : module
        The ``ray`` module (a parameter so that tests can pass a stand-in).
    num_cpus : int
        CPUs the instance offers (one actor each).
    attempts : int
        Starts tried in all; only a start-up time-out is retried, any other error is raised at once.
    log : callable, optional
        Receives the one line said before a retry (default: printed on stderr).

    Returns
    -------
    int
        The attempt that succeeded (1 = the first).
    """
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    for attempt in range(1, int(attempts) + 1):
        try:
            ray.init(num_cpus=int(num_cpus), include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
            return attempt
        except Exception as err:  # Ray raises a bare Exception when its node times out during start-up
            if attempt >= attempts or not _is_start_timeout(err):
                raise
            ray.shutdown()  # the half-started node's processes
            log(f"Ray's local node did not start in time ({str(err).splitlines()[0] if str(err) else err}); "
                f"a busy machine can exceed Ray's fixed 30 s start-up wait, so starting it again "
                f"(attempt {attempt + 1} of {attempts})")
    raise AssertionError("unreachable")  # pragma: no cover


class _RayWorker:
    """Body of the Ray actor: builds its worker once, then runs units."""

    def __init__(self, factory: WorkerFactory, physics_threads: int = 0):
        _set_process_physics(physics_threads)
        self._worker = factory()

    def run(self, index: int, unit: Any) -> tuple[int, Any]:
        return index, self._worker(unit)


class RayExecutor(Executor):
    """Ray actors, one per worker, each owning its simulator.

    Parameters
    ----------
    address : str, optional
        Address of an existing Ray cluster (``"auto"`` or ``"ray://host:10001"``); None starts a local
        Ray instance with ``num_workers`` CPUs (:func:`start_local_ray`: a start that times out on a busy
        machine is retried once, with a line on stderr) and shuts it down on :meth:`close`.
    num_workers : int, optional
        Number of actors (default: the cluster's CPU count, or the local machine's).
    physics_threads : int, optional
        Batch-engine threads of each actor's envs (0, default: the loop engine); each actor then asks Ray
        for that many CPUs.
    """

    def __init__(self, address: str | None = None, num_workers: int | None = None, physics_threads: int = 0):
        self.physics_threads = _check_physics_threads(physics_threads)
        import ray

        self._ray = ray
        self._started_here = False
        if not ray.is_initialized():
            if address is None:
                start_local_ray(ray, int(num_workers or default_num_workers()))
            else:
                ray.init(address=address, log_to_driver=False)
            self._started_here = True
        if num_workers is None:
            num_workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.num_workers = int(num_workers)
        self.address = address
        self._actors: list[Any] = []
        self._factory: WorkerFactory | None = None

    def _ensure_actors(self, factory: WorkerFactory) -> list[Any]:
        if self._actors and self._factory is factory:
            return self._actors
        self._kill_actors()
        remote_cls = self._ray.remote(num_cpus=max(1, self.physics_threads))(_RayWorker)
        self._actors = [remote_cls.remote(factory, self.physics_threads) for _ in range(self.num_workers)]
        self._factory = factory
        return self._actors

    def imap_unordered(self, factory, units):
        ray = self._ray
        actors = self._ensure_actors(factory)
        queue = iter(enumerate(units))
        in_flight: dict[Any, Any] = {}

        def submit(actor) -> bool:
            try:
                index, unit = next(queue)
            except StopIteration:
                return False
            in_flight[actor.run.remote(index, unit)] = actor
            return True

        for actor in actors:
            for _ in range(2):  # two units per actor keep it busy while the driver collects results
                submit(actor)
        while in_flight:
            done, _ = ray.wait(list(in_flight), num_returns=1)
            ref = done[0]
            actor = in_flight.pop(ref)
            yield ray.get(ref)
            submit(actor)

    def imap_ready(self, factory, ready):
        ray = self._ray
        idle = list(self._ensure_actors(factory))
        actor_of: dict[Any, Any] = {}

        def submit(unit):
            actor = idle.pop()
            ref = actor.run.remote(0, unit)
            actor_of[ref] = actor
            return ref

        def collect(ref):
            idle.append(actor_of.pop(ref))
            return ray.get(ref)[1]

        return _imap_ready_loop(ready, len(idle), submit=submit,
                                wait_any=lambda refs: ray.wait(refs, num_returns=1)[0], collect=collect)

    def _kill_actors(self) -> None:
        for actor in self._actors:
            self._ray.kill(actor)
        self._actors = []
        self._factory = None

    def close(self) -> None:
        self._kill_actors()
        if self._started_here and self._ray.is_initialized():
            self._ray.shutdown()
            self._started_here = False

    def describe(self) -> str:
        threads = f", physics_threads={self.physics_threads}" if self.physics_threads else ""
        return f"RayExecutor(address={self.address!r}, num_workers={self.num_workers}{threads})"


def make_executor(kind: str = "local", num_workers: int | None = None,
                  address: str | None = None, physics_threads: int = 0) -> Executor:
    """Build an executor by name: ``"serial"``, ``"local"`` (process pool) or ``"ray"``.

    ``physics_threads`` > 0 puts every worker's envs on the batch physics engine with that many threads
    (``"serial"`` then runs one process on that many threads); ``num_workers`` is unused by ``"serial"``.
    """
    if kind == "serial":
        return SerialExecutor(physics_threads=physics_threads)
    if kind == "local":
        return LocalPoolExecutor(num_workers, physics_threads=physics_threads)
    if kind == "ray":
        return RayExecutor(address=address, num_workers=num_workers, physics_threads=physics_threads)
    raise ValueError(f"unknown executor {kind!r}; choose one of {EXECUTOR_KINDS}")
