"""Where a sweep's independent jobs run: a local process pool (the default) or Ray tasks.

``run_jobs(fn, jobs, shared, engine=..., workers=...)`` yields ``fn(job, shared)`` for every job as
soon as it finishes, in any order; callers key the results by their job, so a report does not
depend on the engine. Neither engine is scheduled here: the pool is ``multiprocessing``'s and the
tasks are Ray's. ``shared`` (the predictor's weights) travels once: into each pool process with
the job, or into Ray's object store once for all tasks.

Ray is an optional extra (``pip install 'tnt-plan[ray]'``). ``engine="ray"`` starts a local Ray of
``workers`` CPUs, or joins the cluster at ``address`` (or ``RAY_ADDRESS``), where every task is
submitted at once and Ray runs as many as the cluster has CPUs.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any

ENGINES = ("local", "ray")
# Each task is one episode or shard on one core: more threads per task only fight over the cores.
TASK_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "SDL_VIDEODRIVER": "offscreen"}


class EngineUnavailable(ValueError):
    """The chosen engine cannot run here (Ray not installed, or no cluster at the address): a usage
    error, which the CLI reports in one line with exit status 2."""


def check_engine(engine: str, address: str | None = None) -> None:
    """Reject an unknown engine, an address without Ray, or Ray missing, before any work starts."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; known: {', '.join(ENGINES)}")
    if engine == "local" and address:
        raise ValueError("--address names a Ray cluster: it needs --engine ray")
    if engine == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise EngineUnavailable("--engine ray needs Ray, an optional extra: pip install 'tnt-plan[ray]'") from None


def run_jobs(
    fn: Callable[[Any, Any], Any],
    jobs: Iterable[Any],
    shared: Any = None,
    engine: str = "local",
    workers: int = 1,
    address: str | None = None,
) -> Iterator[Any]:
    """``fn(job, shared)`` for each job, yielded as each finishes.

    ``fn`` must be a module-level function (both engines pickle it). Stopping the iteration early
    (an exception, Ctrl-C) stops the pool or cancels the tasks still queued.

    :param workers: processes of the local pool, or CPUs of a local Ray (a cluster brings its own)
    :param address: a Ray cluster to join ("auto", "ray://host:10001", ...); default ``RAY_ADDRESS``
    """
    check_engine(engine, address)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    jobs = list(jobs)
    if not jobs:
        return iter(())
    if engine == "ray":
        return _ray_jobs(fn, jobs, shared, workers, address)
    return _local_jobs(fn, jobs, shared, min(workers, len(jobs)))


def _apply(fn, job, shared):
    # On Ray, fn and shared are given as object refs, which Ray resolves to their values first.
    return fn(job, shared)


def _call(payload):
    return _apply(*payload)


def _leave_interrupt_to_parent() -> None:
    """Ctrl-C reaches the whole process group; the parent stops the pool and says so once, so the
    workers ignore it rather than each printing a traceback. A worker's progress bars (disabled there)
    take a thread lock, not tqdm's default multiprocessing one: a worker the pool terminates would
    leave that semaphore behind, and the resource tracker would warn of it at exit."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())


def _local_jobs(fn, jobs, shared, workers):
    payloads = [(fn, job, shared) for job in jobs]
    if workers == 1:
        yield from map(_call, payloads)
        return
    pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_leave_interrupt_to_parent)
    try:
        yield from pool.imap_unordered(_call, payloads)
    finally:
        pool.terminate()
        pool.join()


@contextmanager
def session(engine: str = "local", workers: int = 1, address: str | None = None):
    """Keep one Ray up for several ``run_jobs`` calls (a sweep of many cells); nothing for the local pool."""
    check_engine(engine, address)
    started = engine == "ray" and _start_ray(workers, address)
    try:
        yield
    finally:
        if started:
            import ray

            ray.shutdown()


def _start_ray(workers: int, address: str | None) -> bool:
    """Join the cluster at ``address`` (or ``RAY_ADDRESS``), or start a local Ray; False if Ray is up already."""
    import ray

    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS") or None
    options = {"log_to_driver": False, "include_dashboard": False}
    try:
        if address:  # the cluster's workers get the task environment through the job's runtime environment
            ray.init(address=address, runtime_env={"env_vars": TASK_ENV}, **options)
        else:  # "local": a new instance, even where `ray start` left one running
            # A local Ray's workers inherit this process's environment, so the workers it starts with
            # it serve the tasks at once (a runtime environment would start others). Ray runs them at
            # niceness 15; here they are the work, and a busy machine would starve them.
            task_env = {**TASK_ENV, "RAY_worker_niceness": os.environ.get("RAY_worker_niceness", "0")}
            before = {name: os.environ.get(name) for name in task_env}
            os.environ.update(task_env)
            try:
                ray.init(address="local", num_cpus=workers, **options)
            finally:  # this process keeps its own settings
                for name, value in before.items():
                    if value is None:
                        os.environ.pop(name, None)
                    else:
                        os.environ[name] = value
    except ConnectionError as error:
        raise EngineUnavailable(f"no Ray cluster at {address}: {error}") from None
    return True


def _ray_jobs(fn, jobs, shared, workers, address):
    import ray

    with session("ray", workers, address):
        task = ray.remote(num_cpus=1, max_retries=0)(_apply)
        function, shared_ref = ray.put(fn), ray.put(shared)  # once, for every task
        pending = [task.remote(function, job, shared_ref) for job in jobs]
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                try:
                    result = ray.get(done[0])
                except ray.exceptions.RayTaskError as error:
                    if isinstance(error.cause, Exception):  # the task's own error, as the pool would raise it
                        raise error.cause from None
                    raise
                yield result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
