"""Prometheus metrics of the service (prometheus-client), served at ``GET /metrics``.

Each `ServiceMetrics` has its own registry (several apps in one process do not collide). Run and
campaign counts are read from the store when scraped, so they are true for every instance that
shares the data directory and survive restarts; durations and request latencies are this
process's since it started.

- ``fleetsafe_runs{status}``: runs by status (queued, running, done, failed, cancelled) [runs]
- ``fleetsafe_campaigns{status}``: campaigns by status [campaigns]
- ``fleetsafe_campaigns_count``: all campaigns [campaigns]
- ``fleetsafe_run_duration_seconds{outcome}``: wall time of each run attempt, launch to result,
  by outcome (done, failed, retried, interrupted) [s]
- ``fleetsafe_runs_inflight``: runs this process is executing now [runs]
- ``fleetsafe_http_requests_total{method,route,status}`` and
  ``fleetsafe_http_request_duration_seconds{method,route}``: the API's requests [s]
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
"""The Prometheus text exposition format."""

RUN_BUCKETS_S = (0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300, 600, 1200, 1800, 3600)
"""Run duration histogram buckets [s]."""
HTTP_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10)
"""Request latency histogram buckets [s]."""


class _StoreCollector(Collector):
    def __init__(self, counts: Callable[[], dict[str, dict[str, int]]]) -> None:
        self._counts = counts

    def collect(self) -> Iterator[Any]:
        counts = self._counts()
        runs = GaugeMetricFamily("fleetsafe_runs", "Runs by status [runs]", labels=["status"])
        for status, n in counts["runs"].items():
            runs.add_metric([status], n)
        yield runs
        camps = GaugeMetricFamily(
            "fleetsafe_campaigns", "Campaigns by status [campaigns]", labels=["status"]
        )
        for status, n in counts["campaigns"].items():
            camps.add_metric([status], n)
        yield camps
        yield GaugeMetricFamily(
            "fleetsafe_campaigns_count",
            "Campaigns in the store [campaigns]",
            value=sum(counts["campaigns"].values()),
        )


class ServiceMetrics:
    """The service's metrics; ``counts`` gives {"runs": {status: n}, "campaigns": {status: n}}."""

    def __init__(self, counts: Callable[[], dict[str, dict[str, int]]]) -> None:
        self.registry = CollectorRegistry()
        self.registry.register(_StoreCollector(counts))
        self.run_duration = Histogram(
            "fleetsafe_run_duration_seconds",
            "Wall time of a run attempt from launch to result, by outcome [s]",
            ["outcome"],
            buckets=RUN_BUCKETS_S,
            registry=self.registry,
        )
        self.inflight = Gauge(
            "fleetsafe_runs_inflight",
            "Runs this process is executing [runs]",
            registry=self.registry,
        )
        self.requests = Counter(
            "fleetsafe_http_requests",
            "API requests by method, route and status code",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "fleetsafe_http_request_duration_seconds",
            "API request latency by method and route [s]",
            ["method", "route"],
            buckets=HTTP_BUCKETS_S,
            registry=self.registry,
        )

    def run_ended(self, outcome: str, duration_s: float) -> None:
        """One run attempt ended (done, failed, retried or interrupted) after ``duration_s``."""
        self.run_duration.labels(outcome=outcome).observe(duration_s)

    def request(self, method: str, route: str, status: int, duration_s: float) -> None:
        self.requests.labels(method=method, route=route, status=str(status)).inc()
        self.latency.labels(method=method, route=route).observe(duration_s)

    def render(self) -> bytes:
        """The text exposition of every metric."""
        return generate_latest(self.registry)
