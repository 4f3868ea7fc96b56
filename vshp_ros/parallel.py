"""Run independent tasks (the designs of a study) in this process, in local worker processes,
or on a Dask distributed cluster, with one progress callback whichever way they run.

A task is a picklable callable without arguments: a module-level function of vshp_ros bound to
plain data with functools.partial (a design and the study's settings), so a worker imports
vshp_ros and receives data, never a closure. Each task is a pure function of its inputs (an
in-process lockstep run is deterministic), and the results come back in the order of the tasks
whatever order they finish in: `jobs=N` and a cluster give exactly the serial results.

Workers run with one BLAS thread (the runs multiply small matrices, where BLAS threads only add
wake-ups, and N workers on N cores must not each start N threads): the local workers start with
the BLAS thread variables set to 1 before anything imports numpy; on a cluster, where the
workers are already running, every task first limits the loaded BLAS with threadpoolctl (part
of the `cluster` extra) and Dask's nanny sets the same variables for the processes it starts.

This module imports no numpy at load: a local worker unpickles its initializer from here before
it imports anything else.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, TypeVar

from .errors import InputError

T = TypeVar("T")
Progress = Callable[[int, int], None]

#: the thread-count variables of the BLAS and OpenMP builds numpy and scipy may load
BLAS_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                         "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
#: seconds to wait for a Dask scheduler to answer
CONNECT_TIMEOUT_S = 20


def default_jobs() -> int:
    """The number of cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def pin_blas_threads() -> int | None:
    """One BLAS thread in this process: the variables for whatever loads BLAS next, and, when
    threadpoolctl is installed, the pools already loaded. Returns the largest thread count
    threadpoolctl then sees (None without threadpoolctl)."""
    for name in BLAS_THREAD_VARIABLES:
        os.environ[name] = "1"
    try:
        from threadpoolctl import threadpool_info, threadpool_limits
    except ImportError:
        return None
    threadpool_limits(limits=1)
    return max((pool["num_threads"] for pool in threadpool_info()), default=1)


def blas_threads() -> dict[str, Any]:
    """This process's BLAS threading, for checks: the variables and threadpoolctl's view."""
    info: dict[str, Any] = {name: os.environ.get(name) for name in BLAS_THREAD_VARIABLES}
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        info["pools"] = None
    else:
        info["pools"] = [pool["num_threads"] for pool in threadpool_info()]
    return info


def call(task: Callable[[], T]) -> T:
    """Run one task (in a worker: the function a worker process is sent)."""
    return task()


def call_pinned(task: Callable[[], T]) -> T:
    """Run one task on a cluster worker with one BLAS thread."""
    pin_blas_threads()
    return task()


def code_fingerprint() -> str:
    """A hash of the vshp_ros code and configuration this process runs with: workers on a
    cluster must run the same, or their results would not be a local run's."""
    from .paths import config_dir, msg_dir

    digest = hashlib.sha256()
    package = Path(__file__).resolve().parent
    roots = [(package, "*.py"), (config_dir(), "*.yaml"), (msg_dir(), "*.msg")]
    for root, pattern in roots:
        for path in sorted(root.rglob(pattern)):
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


@contextlib.contextmanager
def _child_blas_environment() -> Iterator[None]:
    """The BLAS thread variables set to 1 while local workers start (they inherit the
    environment at start, before they import numpy); this process's own restored after."""
    saved = {name: os.environ.get(name) for name in BLAS_THREAD_VARIABLES}
    try:
        for name in BLAS_THREAD_VARIABLES:
            os.environ[name] = "1"
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def run_tasks(tasks: Sequence[Callable[[], T]], jobs: int = 1, scheduler: str | None = None,
              progress: Progress | None = None) -> list[T]:
    """The results of `tasks`, in their order: here one after another (jobs 1), in `jobs` local
    processes, or on the Dask cluster whose scheduler is at `scheduler` (then `jobs` is unused).
    `progress(k, n)` is called as each task finishes. The first task to fail raises its error
    and cancels the tasks not started."""
    tasks = list(tasks)
    if jobs < 1:
        raise InputError(f"--jobs {jobs}: needs at least 1")
    if scheduler is not None:
        return _run_dask(tasks, scheduler, progress)
    if jobs == 1 or len(tasks) <= 1:
        results = []
        for i, task in enumerate(tasks):
            results.append(task())
            if progress is not None:
                progress(i + 1, len(tasks))
        return results
    return _run_local(tasks, jobs, progress)


def _run_local(tasks: list[Callable[[], T]], jobs: int, progress: Progress | None) -> list[T]:
    import multiprocessing
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

    n = len(tasks)
    results: list[Any] = [None] * n
    # spawn, not fork: a fresh interpreter per worker (no copied threads or locks of this one,
    # e.g. the progress bar's), which reads the BLAS variables when it loads numpy
    context = multiprocessing.get_context("spawn")
    with _child_blas_environment():
        pool = ProcessPoolExecutor(max_workers=min(jobs, n), mp_context=context, initializer=pin_blas_threads)
        try:
            index = {pool.submit(call, task): i for i, task in enumerate(tasks)}
            pending, done_count = set(index), 0
            while pending:
                done, pending = wait(pending, return_when=FIRST_EXCEPTION)
                for future in done:
                    results[index[future]] = future.result()  # a task's error is raised here
                    done_count += 1
                    if progress is not None:
                        progress(done_count, n)
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
    return results


def _run_dask(tasks: list[Callable[[], T]], address: str, progress: Progress | None) -> list[T]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise InputError("--scheduler needs Dask distributed: pip install 'vshp_ros[cluster]' "
                         "(or dask[distributed]) here and on the cluster's workers") from None
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as err:
        raise InputError(f"--scheduler {address}: no Dask scheduler answered ({err})") from None
    with client:
        _check_workers(client, address)
        futures = client.map(call_pinned, tasks, pure=False)
        index = {future.key: i for i, future in enumerate(futures)}
        results: list[Any] = [None] * len(tasks)
        try:
            for k, future in enumerate(as_completed(futures), 1):
                results[index[future.key]] = future.result()
                if progress is not None:
                    progress(k, len(tasks))
        except BaseException:
            client.cancel(futures)
            raise
    return results


def _check_workers(client: Any, address: str) -> None:
    """Refuse a cluster without workers, or whose workers run other vshp_ros code or
    configuration than this process (their results would differ from a local run's)."""
    try:
        prints = client.run(code_fingerprint)
    except ModuleNotFoundError as err:
        raise InputError(f"--scheduler {address}: the workers cannot import vshp_ros ({err}); "
                         "install it there (pip install 'vshp_ros[cluster]')") from None
    if not prints:
        raise InputError(f"--scheduler {address}: the cluster has no workers")
    mine = code_fingerprint()
    other = sorted(w for w, fp in prints.items() if fp != mine)
    if other:
        raise InputError(f"--scheduler {address}: worker(s) {', '.join(other)} run other vshp_ros code or "
                         "configuration than this checkout; install the same version there")
