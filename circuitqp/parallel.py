"""Where parallel work runs: a dask ``LocalCluster``, an existing scheduler, or inline (no dask).

    client, cluster = connect(None)            # one single-threaded worker process per core
    client, cluster = connect("tcp://host:8786", timeout=5.0)
    client, cluster = connect("inline")        # (None, None): evaluate in this process

Used by the Monte Carlo sweeps (:mod:`circuitqp.analysis.montecarlo`) and the closed-loop sweeps
(:mod:`circuitqp.control.sweeps`); it sits in the bottom layer so neither of them imports the other.
"""
from __future__ import annotations

import logging
import os
import re

from circuitqp.errors import InputError

__all__ = ["SchedulerError", "connect"]


class SchedulerError(InputError):
    """The dask scheduler address is malformed or unreachable."""


_ADDR = re.compile(r"^(tcp|tls|inproc|ucx|ws|wss)://[^\s:/]+(:\d{1,5})?$|^[^\s:/]+:\d{1,5}$")


def connect(scheduler=None, n_workers: int | None = None, timeout: float = 5.0):
    """(client, cluster) for the scheduler choice (see module docstring); (None, None) for "inline"."""
    if scheduler == "inline":
        return None, None
    from distributed import Client, LocalCluster
    if scheduler is None:
        n = n_workers or os.cpu_count() or 1
        if not (isinstance(n, int) and n > 0):
            raise SchedulerError(f"n_workers {n_workers!r} must be a positive integer")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
        return Client(cluster), cluster
    if not isinstance(scheduler, str) or not _ADDR.match(scheduler):
        raise SchedulerError(f"scheduler address {scheduler!r}: use tcp://HOST:PORT (or 'inline')")
    try:
        client = Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError) as e:
        raise SchedulerError(f"cannot reach the dask scheduler at {scheduler} within {timeout:g} s: {e}") from None
    return client, None
