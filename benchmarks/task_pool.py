"""Independent benchmark tasks run where the user has cores: here, in processes, or on a Ray cluster.

:func:`run_tasks` takes a picklable function and its tasks and yields ``(task, result)`` as each
finishes, in the order they finish, so a caller writes results as they arrive (and a killed run
loses only the tasks in flight). Three backends, the same tasks:

- ``workers=1``, ``backend="local"``: in this process (easiest to debug), or with
  ``in_process=False`` in one spawned worker (for tasks that set process-wide state, such as
  torch's thread count, or must run as they would beside others).
- ``workers=N``, ``backend="local"``: a ``spawn`` process pool, one BLAS/numba thread per worker.
- ``backend="ray"``: remote tasks on a Ray cluster (``pip install "f16lateral[ray]"``);
  ``address=None`` starts a local Ray instance with ``workers`` CPUs, ``address="auto"`` or
  ``"ray://host:10001"`` joins a running cluster, whose nodes must have the package installed.
  Each task asks Ray for one CPU and runs with one BLAS/numba thread.

Examples
--------
>>> [r for _, r in run_tasks(abs, [-1, -2])]
[1, 2]
"""

from __future__ import annotations

import argparse
import contextlib
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any, Callable, Final, Iterator, Sequence

__all__ = ["BACKENDS", "SINGLE_THREAD_ENV", "add_pool_arguments", "check_pool_arguments", "single_threaded_children", "run_tasks"]

BACKENDS: Final = ("local", "ray")
# One thread per task: the tasks are the parallelism, and oversubscribed BLAS/numba threads on
# shared cores cost more than they give (BENCHMARKS.md §1).
SINGLE_THREAD_ENV: Final = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}


def add_pool_arguments(parser: argparse.ArgumentParser, *, workers: int = 1) -> None:
    """Add ``--workers``, ``--backend`` and ``--address`` (where :func:`run_tasks` runs) to a command's parser.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The command's parser.
    workers : int
        The default of ``--workers``.
    """
    parser.add_argument("--workers", type=int, default=workers, help=f"parallel tasks (default {workers})")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes or a Ray cluster")
    parser.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray instance)")


def check_pool_arguments(workers: int, backend: str) -> None:
    """Raise unless ``workers`` is an integer >= 1 and ``backend`` one of :data:`BACKENDS`.

    Parameters
    ----------
    workers : int
        Parallel tasks.
    backend : str
        Where they run.

    Raises
    ------
    ValueError
        Naming the argument.
    """
    if int(workers) != workers or workers < 1:
        raise ValueError(f"`workers` must be an integer >= 1, got {workers!r}")
    if backend not in BACKENDS:
        raise ValueError(f"`backend` must be one of {list(BACKENDS)}, got {backend!r}")


def run_tasks(
    function: Callable[[Any], Any],
    tasks: Sequence[Any],
    *,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    in_process: bool = True,
) -> Iterator[tuple[Any, Any]]:
    """Run ``function(task)`` for every task; yield ``(task, result)`` as each one finishes.

    Parameters
    ----------
    function : callable
        A module-level (picklable) function of one task.
    tasks : sequence
        Picklable tasks.
    workers : int
        Parallel tasks (local processes, or the CPUs of a local Ray instance).
    backend : {"local", "ray"}
        Where the tasks run (module docstring).
    address : str, optional
        With ``backend="ray"``: the cluster to join (None: start a local instance).
    in_process : bool
        With ``workers=1`` and ``backend="local"``: run the tasks in this process (default) or in
        one spawned single-threaded worker, as ``workers > 1`` runs them.

    Yields
    ------
    (task, result)

    Raises
    ------
    ValueError
        If ``workers`` or ``backend`` is invalid, or ``address`` is given without Ray.
    ImportError
        If ``backend="ray"`` and Ray is not installed (the message says how to install it).
    """
    check_pool_arguments(workers, backend)
    if address is not None and backend != "ray":
        raise ValueError(f"`address` is for backend='ray' only, got address={address!r} with backend={backend!r}")
    if not tasks:
        return
    if backend == "ray":
        yield from _run_ray(function, tasks, workers, address)
    elif workers == 1 and in_process:
        for task in tasks:
            yield task, function(task)
    else:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"))
        try:
            with single_threaded_children():  # the workers start (at the submits) with it; this process keeps its own
                futures = {pool.submit(function, task): task for task in tasks}
            for future in as_completed(futures):
                yield futures[future], future.result()
        finally:  # a failed task or a caller that stops reading: the queued tasks are dropped, not run
            pool.shutdown(wait=True, cancel_futures=True)


@contextlib.contextmanager
def single_threaded_children() -> Iterator[None]:
    """Set :data:`SINGLE_THREAD_ENV` while child processes are started, then restore this process's.

    A spawned child reads the variables at its start (numba and BLAS fix their thread counts at
    import); this process must get its own back, since numba refuses a changed
    ``NUMBA_NUM_THREADS`` once its threads run.
    """
    saved = {name: os.environ.get(name) for name in SINGLE_THREAD_ENV}
    os.environ.update(SINGLE_THREAD_ENV)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _run_ray(function: Callable[[Any], Any], tasks: Sequence[Any], workers: int, address: str | None) -> Iterator[tuple[Any, Any]]:
    try:
        import ray
    except ImportError as err:
        raise ImportError('backend="ray" needs Ray: pip install "f16lateral[ray]" (or pip install ray)') from err
    started = False
    if not ray.is_initialized():
        init: dict[str, Any] = {"runtime_env": {"env_vars": dict(SINGLE_THREAD_ENV)}, "include_dashboard": False, "log_to_driver": False}
        if address is None:
            init["num_cpus"] = workers
        else:
            init["address"] = address
        ray.init(**init)
        started = True
    pending: dict[Any, Any] = {}
    try:
        remote = ray.remote(num_cpus=1)(function)
        pending = {remote.remote(task): task for task in tasks}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            task = pending.pop(done[0])
            yield task, ray.get(done[0])
    finally:
        if started:
            ray.shutdown()
        else:  # a cluster we joined keeps running: drop what this call left queued there
            for ref in pending:
                ray.cancel(ref)
