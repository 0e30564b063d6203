"""Sweep points on a dask.distributed cluster (``smdob sweep --executor dask``).

The same runs as the local pool (:class:`smdob.sweep.pool.Runner`): each point is one
seeded run of the virtual network, so a point gives the same row wherever it runs.  The
workers get the scenario's text and the overrides, not a path, so a worker on another
machine needs the project installed, not the file.  ``--scheduler ADDRESS`` attaches to a
running scheduler (``dask scheduler`` / ``dask worker ADDRESS`` on the machines); without
one, a ``LocalCluster`` of ``--jobs`` single-threaded worker processes runs here.
"""

from __future__ import annotations

import pathlib

from ..scenario import ScenarioError
from .grid import Point
from .pool import Progress, label, run_text_point


class DaskRunner:
    """Runs points on a dask.distributed cluster; rows come back in the points' order."""

    def __init__(self, path: str, overrides: list[str], jobs: int, channels: tuple[str, ...], scheduler: str | None):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ScenarioError(
                "--executor dask: dask.distributed is not installed (pip install 'smdob-mas[dask]')"
            ) from None
        path_ = pathlib.Path(path)
        self.text, self.suffix = path_.read_text(encoding="utf-8"), path_.suffix
        self.overrides, self.channels = list(overrides), channels
        self.cluster = None
        if scheduler is None:
            self.cluster = LocalCluster(
                n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
            )
            scheduler = self.cluster.scheduler_address
        try:
            self.client = Client(scheduler, timeout=3)
        except OSError as exc:
            self.close()
            raise ScenarioError(f"--scheduler {scheduler}: cannot connect ({exc})") from None

    def run(self, points: list[Point], progress: Progress | None = None) -> list[dict]:
        from distributed import as_completed

        futures = [
            self.client.submit(run_text_point, self.text, self.suffix, self.overrides, p, self.channels, pure=False)
            for p in points
        ]
        index = {f.key: i for i, f in enumerate(futures)}
        rows: list[dict | None] = [None] * len(points)
        for fut in as_completed(futures):
            i = index[fut.key]
            rows[i] = fut.result()
            if progress:
                progress.step(label(points[i]))
        return rows

    def close(self) -> None:
        client = getattr(self, "client", None)
        if client is not None:
            client.close()
        if self.cluster is not None:
            self.cluster.close()
