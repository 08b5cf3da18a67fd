"""Running a benchmark's batches on a Dask distributed cluster (``bench --cluster ADDRESS`` or
``--workers N``), an optional extra: ``pip install 'agentcomm[cluster]'``.

Why Dask and not Ray: a batch is a pure function of plain data (:class:`BatchJob`) returning
small numpy arrays, exactly the unit Dask's ``Client.submit`` schedules; ``distributed`` is a
pure-Python install of ~40 MB (Ray's wheels are several hundred MB and bring their own object
store and dashboard we do not need), its ``LocalCluster`` gives the same code path on one
machine for tests, and a worker that dies has its tasks rescheduled on the others by the
scheduler (``allowed_failures``), which is the fault tolerance the benchmark needs.

Results are byte-identical to a local run: every draw is a pure function of the episode seed,
a batch's rows do not depend on which other episodes share it, and results are assembled by
batch index, not completion order.
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable
from typing import Any

from agentcomm.bench.runner import BatchResult
from agentcomm.bench.sweep import BatchJob, Executor, run_job
from agentcomm.settings import SettingsError

log = logging.getLogger(__name__)
#: How long to wait for a scheduler or for workers to come up before giving up (seconds).
CONNECT_TIMEOUT = 30.0


def _distributed():
    try:
        import distributed
    except ImportError:
        raise SettingsError("--cluster/--workers need Dask: pip install 'agentcomm[cluster]'"
                            ) from None
    return distributed


class DaskExecutor(Executor):
    """Submits every batch to a Dask cluster and hands results back as they complete.

    ``address``: a running scheduler (``tcp://host:8786``); else ``workers`` local worker
    processes (one thread each: a batch is numpy-bound and holds the GIL between calls).
    Use as a context manager; it closes what it started.
    """

    def __init__(self, address: str | None = None, workers: int | None = None,
                 retries: int = 2) -> None:
        if (address is None) == (workers is None):
            raise SettingsError("give one of --cluster ADDRESS or --workers N")
        if workers is not None and not 1 <= workers <= 1024:
            raise SettingsError(f"--workers {workers} is out of range: valid range is 1 to 1024")
        self.address, self.workers, self.retries = address, workers, retries
        self.cluster: Any = None
        self.client: Any = None

    def __enter__(self) -> DaskExecutor:
        d = _distributed()
        if self.address is not None:
            try:
                self.client = d.Client(self.address, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as exc:
                raise SettingsError(f"--cluster {self.address}: cannot reach the Dask "
                                    f"scheduler ({exc}); check the address and that "
                                    "`dask scheduler` runs there") from exc
        else:
            self.cluster = d.LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                          processes=True, dashboard_address=None)
            self.client = d.Client(self.cluster, timeout=CONNECT_TIMEOUT)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    @property
    def n_workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    def run(self, jobs: list[BatchJob], done: Callable[[int, BatchResult], None]) -> None:
        d = _distributed()
        token = uuid.uuid4().hex  # keys unique per run: a long-lived cluster caches by key
        futures = [self.client.submit(run_job, job, key=f"agentcomm-batch-{token}-{i}",
                                      pure=False, retries=self.retries)
                   for i, job in enumerate(jobs)]
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in d.as_completed(futures):
            done(index[fut.key], fut.result())
            fut.release()
