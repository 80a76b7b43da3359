"""Where a study's work units run: serially, on a local Dask cluster, or on an existing one.

``--scheduler none`` runs the units in this process (for debugging); ``local`` (the default)
starts a ``dask.distributed.LocalCluster`` sized to the machine (one single-threaded worker
process per core); anything else is the address of a running scheduler (``dask scheduler`` +
``dask worker ADDRESS`` on other machines, or dask-jobqueue on SLURM), tried for a few seconds.
The units are the same pure functions whichever runs them, so the results are the same.
"""

from __future__ import annotations

import os
from contextlib import contextmanager

from anatomy import AclplanError

CONNECT_TIMEOUT_S = 5


class SchedulerError(AclplanError):
    """A scheduler that cannot be reached or started."""


@contextmanager
def client_for(scheduler: str, workers: int | None = None):
    """A Dask client for ``scheduler`` ("local", an address), or None for "none"."""
    if scheduler == "none":
        yield None
        return
    from distributed import Client, LocalCluster

    if scheduler == "local":
        n = workers or max(1, min(os.cpu_count() or 1, 8))
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=40) as cluster, Client(cluster) as client:
            yield client
        return
    try:
        client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise SchedulerError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there within "
                             f"{CONNECT_TIMEOUT_S} s ({type(exc).__name__})") from None
    try:
        yield client
    finally:
        client.close()


def map_units(fn, shared, units, client=None, progress=False, label="work units"):
    """[fn(shared, u) for u in units], in order: serially, or on the client (shared data sent once)."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(units), desc=label, unit="unit", leave=False)
    try:
        if client is None:
            out = []
            for u in units:
                out.append(fn(shared, u))
                if bar is not None:
                    bar.update()
            return out
        from distributed import as_completed

        data = client.scatter(shared, broadcast=True)
        futures = client.map(fn, [data] * len(units), units, pure=False)
        for _ in as_completed(futures):
            if bar is not None:
                bar.update()
        return client.gather(futures)
    finally:
        if bar is not None:
            bar.close()
