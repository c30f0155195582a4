"""Running independent chunks of work: in-process, on joblib workers, or on a Dask cluster.

Every parallel job in hoflon (dataset generation, closed-loop evaluation) splits its episodes
into chunks whose results do not depend on where they run, so each backend gives identical
results. ``run_chunks`` yields results in task order, calling ``progress`` as they arrive.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from hoflon_cli.errors import ConfigError, HoflonError

__all__ = ["BACKENDS", "check_backend", "dask_scheduler", "run_chunks"]

BACKENDS = ("local", "dask")


def check_backend(backend: str, scheduler: str | None = None) -> None:
    """Refuse an unknown backend, or a scheduler address without the dask backend.

    Raises:
        ConfigError: naming the problem in one line.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r} (known: {', '.join(BACKENDS)})")
    if scheduler is not None and backend != "dask":
        raise ConfigError("--scheduler goes with --backend dask")


def run_chunks(
    func: Callable[..., Any],
    tasks: Sequence[tuple[Any, ...]],
    *,
    jobs: int = 1,
    backend: str = "local",
    scheduler: str | None = None,
) -> Iterator[Any]:
    """Yield ``func(*task)`` for every task, in order.

    Args:
        func: A picklable top-level function.
        tasks: Argument tuples, one per chunk.
        jobs: Worker processes: joblib workers for ``local`` (1 = in this process), local-cluster
            workers for ``dask`` without a scheduler.
        backend: ``local`` (joblib) or ``dask`` (``pip install 'hoflon[distributed]'``).
        scheduler: Address of a running Dask scheduler (``tcp://host:8786``); None starts a
            local cluster of ``jobs`` worker processes for the duration of the call.

    Raises:
        ConfigError: an unknown backend, or a scheduler without the dask backend.
        HoflonError: dask not installed, or the scheduler cannot be reached.
    """
    check_backend(backend, scheduler)
    if backend == "dask":
        yield from _run_dask(func, tasks, jobs, scheduler)
        return
    if jobs == 1 or len(tasks) <= 1:
        for task in tasks:
            yield func(*task)
        return
    from joblib import Parallel, delayed

    parallel = Parallel(n_jobs=min(jobs, len(tasks)), return_as="generator")
    yield from parallel(delayed(func)(*task) for task in tasks)


def _distributed() -> Any:
    try:
        import dask.distributed as distributed
    except ImportError:
        raise HoflonError(
            "--backend dask needs the distributed extra: pip install 'hoflon[distributed]'"
        ) from None
    return distributed


@contextmanager
def dask_scheduler(jobs: int, scheduler: str | None = None) -> Iterator[str]:
    """The address of a Dask scheduler for the duration of the ``with`` block.

    Args:
        jobs: Worker processes of the local cluster started when ``scheduler`` is None.
        scheduler: Address of a running scheduler (``tcp://host:8786``), yielded as it is.

    Raises:
        HoflonError: dask's distributed extra is not installed.
    """
    distributed = _distributed()
    if scheduler is not None:
        yield scheduler
        return
    cluster = distributed.LocalCluster(
        n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None
    )
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


def _run_dask(
    func: Callable[..., Any], tasks: Sequence[tuple[Any, ...]], jobs: int, scheduler: str | None
) -> Iterator[Any]:
    distributed = _distributed()
    with dask_scheduler(jobs, scheduler) as address:
        try:
            client = distributed.Client(address, timeout="10s")
        except OSError as err:
            raise HoflonError(f"cannot reach the Dask scheduler {address}: {err}") from None
        try:
            futures = [client.submit(func, *task, pure=False) for task in tasks]
            for future in futures:
                yield future.result()
        finally:
            client.close()
