"""Running a list of specs: a local pool of J run processes, or a Dask distributed cluster.

Both call :func:`~.worker.execute` once per run (one process group per run: controller + SITL)
and hand each row to ``on_row`` as it completes, in completion order; the caller sorts. The local
pool keeps at most ``jobs`` runs alive (threads that each wait on one run process); on Dask each
run is one task (``pure=False``, no Dask retries: ``execute`` retries transient failures itself
and a failed run is a row), so a worker thread per core is the right cluster shape. Dask is imported only here, only when asked.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from typing import Any

from ..errors import ConfigError
from .spec import RunSpec
from .worker import execute, failed_row, kill_all_live

RowSink = Callable[[dict[str, Any]], None]


def run_local(specs: list[RunSpec], jobs: int, on_row: RowSink) -> None:
    """At most ``jobs`` runs at a time on this machine; Ctrl-C kills the live runs and re-raises."""
    if jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {jobs}")
    pool = ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="run")
    futures: dict[Future[dict[str, Any]], RunSpec] = {}
    try:
        futures = {pool.submit(execute, s.to_dict()): s for s in specs}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for f in done:
                on_row(_row_of(f, futures[f]))
    except BaseException:
        for f in futures:
            f.cancel()
        kill_all_live()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _row_of(f: Future[dict[str, Any]], spec: RunSpec) -> dict[str, Any]:
    try:
        return f.result()
    except Exception as exc:  # execute() itself failed (e.g. could not start a process)
        return failed_row(spec, f"launcher: {type(exc).__name__}: {exc}")


def check_scheduler_address(address: str) -> str:
    if not address.startswith(("tcp://", "tls://", "inproc://", "ucx://")):
        raise ConfigError(f"--scheduler {address!r}: expected tcp://HOST:PORT")
    return address


def run_dask(specs: list[RunSpec], address: str, on_row: RowSink, *, connect_timeout_s: float = 10.0) -> None:
    """One task per run on the Dask cluster at ``address``; rows as the tasks complete."""
    try:
        from distributed import Client, as_completed
    except ImportError as exc:
        raise ConfigError("--scheduler needs the 'distributed' package (pip install 'tvpomdp-hil[cluster]')") from exc
    check_scheduler_address(address)
    try:
        client = Client(address, timeout=connect_timeout_s)
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {address}: {exc}") from exc
    tag = uuid.uuid4().hex[:8]  # task keys unique per sweep (two sweeps may share a cluster)
    by_key: dict[str, RunSpec] = {}
    futures: list[Any] = []
    try:
        for s in specs:
            f = client.submit(execute, s.to_dict(), key=f"tvpomdp-run-{s.run_id}-{tag}", pure=False, retries=0)
            by_key[f.key] = s
            futures.append(f)
        for f in as_completed(futures):
            spec = by_key[f.key]
            try:
                row = f.result()
            except Exception as exc:  # the task itself died (worker lost, serialisation, ...)
                row = failed_row(spec, f"dask task: {type(exc).__name__}: {exc}")
            on_row(row)
    except BaseException:
        if futures:
            client.cancel(futures, force=True)
        raise
    finally:
        client.close()
