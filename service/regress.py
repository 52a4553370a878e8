"""`fleetsafe regress`: the nightly regression of fleet scenarios against a baseline.

A *suite* (TOML, e.g. ``regression/nightly.toml``) names cases; each case is a campaign (a fleet
scenario with penetration rates, mu values, variants and fixed seeds) plus per-metric
tolerances. The suite runs through the campaign machinery (in this process with local worker
processes, on a Dask cluster with ``--dask``, or on a running service with ``--url``) and each
case's statistics table (`service.stats.campaign_statistics`, one row per variant x mu x
penetration rate) is compared with the *baseline* (JSON, e.g.
``regression/baselines/nightly.json``), which records the same tables and what produced them.

Two checks, both reported:

- **Exact**: every column of every row against the baseline. With the same code, SUMO version,
  assist settings and seeds the results are identical; any difference is listed metric by
  metric. When the baseline was produced by the same clean commit, SUMO version and assist
  settings, a difference is a determinism failure (exit code 1). The baseline's collision-rate
  interval columns are first restated from its own counts with the current methods
  (`service.stats.collision_rate_columns`), so a baseline recorded before those methods changed
  stays usable; every other value is compared as recorded.
- **Statistical** (for intended changes): each metric with a tolerance in the suite is
  classified *improved*, *unchanged*, *regressed*, *missing* (defined in the baseline, undefined
  now: no hazards now, or a null; fails the night like a regression) or *new* (undefined in the
  baseline, defined now: a note):

  - ``collision_rate`` (collisions per hazard; a hazard can end in several collisions) and
    ``auto_activations_per_hazard``, ``guidance_activations_per_hazard``: Poisson rates with the
    hazards as exposure, compared by the exact conditional test (statsmodels
    ``test_poisson_2indep(method="exact-cond")``: the current count of the sum is binomial),
    one-sided in the direction of the change. The p-values are corrected for multiple
    comparisons by Holm's step-down method (``multipletests(method="holm")``) over all the
    run's tests of one metric (every case and group, one family per metric and ``alpha``; the
    worse-direction p-values for regressions and the better-direction ones for improvements),
    so ``alpha`` bounds the chance that a night without a real change regresses that metric
    anywhere (improvements are a family of their own, at the same ``alpha``). A change counts
    when the adjusted p < ``alpha`` and it is large enough: |difference| >= ``min_difference``
    or the rate ratio (larger over smaller; a rise from 0 is infinite) >= ``min_ratio``.
    ``collision_rate`` can instead use ``method = "interval-overlap"``: exact Poisson
    intervals at confidence 1 - ``alpha`` (95 % at the default) that do not overlap, and the
    same size rule (not part of the correction).
  - distribution quantiles (``utilisation_p50/p95/max``, ``workload_p50/p95/max``,
    ``conflict_share``, ``collisions_per_million_vkm``, ``ttc_p5``...): a change counts when
    |difference| > ``tolerance`` (absolute, in the metric's unit).

  ``better = "lower"`` or ``"higher"`` turns a change into improved or regressed.

Exit codes: 0 nothing regressed, 1 something regressed, 2 the suite could not run (bad suite,
missing or corrupt baseline, a baseline made for a different case definition, failed runs, an
unreachable service).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

EXIT_OK = 0
EXIT_REGRESSED = 1
EXIT_CANNOT_RUN = 2

BASELINE_FORMAT = "fleetsafe-regression-baseline"
BASELINE_VERSION = 1
GROUP_COLUMNS = ("variant", "mu", "penetration_rate")
"""A case's rows are identified by these (the scenario is the case's)."""

Verdict = Literal["improved", "unchanged", "regressed", "missing", "new"]
"""``missing`` (defined in the baseline, undefined now) fails the night like ``regressed``;
``new`` (undefined in the baseline, defined now) is a note."""
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"
"""Suite and case names (a case's name becomes a file name in the report)."""


class RegressError(Exception):
    """The suite cannot run or be compared; the message says what to do."""


# ============================================================================ suite model
METRIC_KINDS: dict[str, str] = {
    "collision_rate": "count",
    "auto_activations_per_hazard": "rate",
    "guidance_activations_per_hazard": "rate",
    "utilisation_mean": "quantile",
    "utilisation_p50": "quantile",
    "utilisation_p95": "quantile",
    "utilisation_max": "quantile",
    "workload_mean": "quantile",
    "workload_p50": "quantile",
    "workload_p95": "quantile",
    "workload_max": "quantile",
    "conflict_share": "quantile",
    "collisions_per_million_vkm": "quantile",
    "odca_max": "quantile",
    "laca_max": "quantile",
    "ttc_p5": "quantile",
}
"""Metrics the statistical check knows, and how each is compared (see the module docstring):
``count``: the row's collisions, a Poisson count with the hazards as exposure; ``rate``: the
metric times the hazards, likewise; ``quantile``: an absolute tolerance."""

TESTED_KINDS = ("count", "rate")


class Tolerance(BaseModel):
    """How one metric is compared and which direction is better."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    better: Literal["lower", "higher"] = "lower"
    alpha: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.05
    """Family-wise significance level of the tests (count and rate metrics) [-]: the Holm
    adjusted p-value must be below it, the family being all the run's tests of the metric."""
    min_difference: Annotated[float, Field(ge=0.0)] = 0.0
    """|current - baseline| that counts as a large enough change (count and rate metrics)."""
    min_ratio: Annotated[float, Field(ge=1.0)] = 2.0
    """Rate ratio (the larger rate over the smaller; a rise or fall from 0 is infinite) that
    counts as a large enough change even below ``min_difference`` (count and rate metrics);
    ``inf`` disables it. A change counts when significant and either is reached."""
    tolerance: Annotated[float, Field(ge=0.0)] = 0.0
    """Largest |current - baseline| still unchanged (quantile metrics), in the metric's unit."""
    method: Literal["exact-poisson", "interval-overlap"] = "exact-poisson"
    """collision_rate only: the exact conditional Poisson test (corrected for multiple
    comparisons), or non-overlapping exact Poisson intervals at confidence 1 - ``alpha``
    (95 % at the default; not corrected)."""


def _check_metric_names(v: dict[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(v) - set(METRIC_KINDS))
    if unknown:
        raise ValueError(
            f"unknown metric(s) {', '.join(unknown)}; known: {', '.join(sorted(METRIC_KINDS))}"
        )
    return v


class Case(BaseModel):
    """One regression case: a fleet campaign with fixed seeds and its tolerances."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: Annotated[str, Field(min_length=1, max_length=64, pattern=NAME_PATTERN)]
    description: str = ""
    scenario: Annotated[str, Field(min_length=1, max_length=64)]
    penetration_rates: list[float]
    mu: list[float]
    variants: list[str]
    seeds: Annotated[list[int], Field(min_length=1)]
    """Fixed seeds (explicit, so the baseline stays comparable)."""
    duration_s: float | None = None
    hazard_rate_per_veh_h: float | None = None
    quick: bool = False
    """Part of the ``--quick`` selection."""
    tolerances: dict[str, Tolerance] = Field(default_factory=dict)
    """Per-metric tolerances over the suite's, field by field (`Suite.tolerances_for`)."""

    @field_validator("tolerances")
    @classmethod
    def _known(cls, v: dict[str, Tolerance]) -> dict[str, Tolerance]:
        return _check_metric_names(v)

    def campaign_data(self) -> dict[str, Any]:
        data: dict[str, Any] = {
            "name": f"regress-{self.name}",
            "scenario": self.scenario,
            "penetration_rates": self.penetration_rates,
            "mu": self.mu,
            "variants": self.variants,
            "seeds": self.seeds,
        }
        if self.duration_s is not None:
            data["duration_s"] = self.duration_s
        if self.hazard_rate_per_veh_h is not None:
            data["hazard_rate_per_veh_h"] = self.hazard_rate_per_veh_h
        return data


class Suite(BaseModel):
    """A regression suite: named cases and suite-wide default tolerances."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: Annotated[str, Field(min_length=1, max_length=64, pattern=NAME_PATTERN)]
    description: str = ""
    tolerances: dict[str, Tolerance] = Field(default_factory=dict)
    cases: Annotated[list[Case], Field(min_length=1, alias="case")]
    """The [[case]] tables."""

    @field_validator("tolerances")
    @classmethod
    def _known(cls, v: dict[str, Tolerance]) -> dict[str, Tolerance]:
        return _check_metric_names(v)

    @field_validator("cases")
    @classmethod
    def _unique(cls, v: list[Case]) -> list[Case]:
        names = [c.name for c in v]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"case names must be unique; repeated: {', '.join(dup)}")
        return v

    def selected(self, quick: bool) -> list[Case]:
        return [c for c in self.cases if c.quick] if quick else list(self.cases)

    def tolerances_for(self, case: Case) -> dict[str, Tolerance]:
        """The suite's tolerances with the case's over them, field by field: a case that sets
        only ``min_difference`` of a metric keeps the suite's ``alpha`` (and the rest) for it."""
        out = dict(self.tolerances)
        for metric, tol in case.tolerances.items():
            base = out.get(metric)
            out[metric] = (
                tol
                if base is None
                else base.model_copy(update={k: getattr(tol, k) for k in tol.model_fields_set})
            )
        return out


@dataclass(frozen=True)
class LoadedSuite:
    suite: Suite
    path: Path
    specs: dict[str, dict[str, Any]]
    """Each case's validated campaign spec (CampaignSpec.model_dump())."""


def load_suite(path: Path, *, max_runs: int = 100_000) -> LoadedSuite:
    """Read and validate a suite; every case's campaign is validated like a submitted one."""
    from service.campaign import CampaignError, parse_campaign

    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise RegressError(f"{path}: cannot read the suite: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise RegressError(f"{path}: not UTF-8 text (a TOML file is): {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise RegressError(f"{path}: not valid TOML: {exc}") from None
    try:
        suite = Suite.model_validate(data)
    except ValidationError as exc:
        msgs = []
        for err in exc.errors():
            loc = list(err["loc"])
            if len(loc) >= 2 and loc[0] == "case" and isinstance(loc[1], int):
                cases = data.get("case", [])
                name = cases[loc[1]].get("name", loc[1]) if loc[1] < len(cases) else loc[1]
                loc = [f"case[{name}]", *loc[2:]]
            msgs.append(".".join(str(p) for p in loc) + f": {err['msg']}")
        raise RegressError(f"{path}: invalid suite: " + "; ".join(msgs)) from None
    specs: dict[str, dict[str, Any]] = {}
    for case in suite.cases:
        try:
            spec = parse_campaign(
                case.campaign_data(), source=f"case[{case.name}]", max_runs=max_runs
            )
        except CampaignError as exc:
            raise RegressError(f"{path}: {exc}") from None
        specs[case.name] = spec.model_dump()
    return LoadedSuite(suite, path, specs)


# ============================================================================ provenance
PRODUCER_KEYS = ("fleetsafe", "sumo", "libsumo", "commit", "dirty", "python", "assist")
"""The fields of `service.versions.code_versions` a provenance record holds."""


def provenance(
    *,
    executor: str,
    service: dict[str, Any] | None = None,
    workers: dict[str, dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """What produces results here: fleetsafe and SUMO versions, commit, assist settings.

    With ``service`` (its ``GET /health`` answer) the runs execute in the service, so its
    versions are what counts (``"unknown (service)"`` where it does not report one). With
    ``workers`` (a Dask cluster's `code_versions` by worker address, asked once the runs are
    done: the workers there then) the runs execute on those workers, so their code counts: a
    field on which the workers disagree is ``"mixed"`` (never `same_producer`), and
    ``workers`` records how many answered. The assist settings are this process's there too
    (the runs of the campaigns this process creates record them, see `service.assist_config`).
    ``platform`` is this process's.
    """
    from service.versions import assist_record, code_versions

    if workers:
        reports = list(workers.values())
        versions = {}
        for k in PRODUCER_KEYS:
            values = [r.get(k, "unknown") for r in reports]
            versions[k] = values[0] if all(v == values[0] for v in values) else "mixed"
        versions["assist"] = assist_record()  # what the submitted runs carried
        versions["workers"] = len(reports)
    elif service is None:
        versions = code_versions()
    else:
        reported = service.get("versions") or {}
        versions = {k: reported.get(k, "unknown (service)") for k in PRODUCER_KEYS if k != "dirty"}
        versions["dirty"] = reported.get("dirty")
    return {
        **versions,
        "platform": platform.platform(terse=True),
        "executor": executor,
        "created_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    }


def same_producer(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two provenance records describe the same clean code, SUMO and assist settings."""
    keys = ("fleetsafe", "sumo", "libsumo", "commit", "assist")
    if any(str(a.get(k, "unknown")).startswith(("unknown", "mixed")) for k in keys):
        return False  # not known, or Dask workers that disagree: not one producer
    return all(a.get(k) == b.get(k) for k in keys) and a.get("dirty") is False is b.get("dirty")


# ============================================================================ running
ProgressFn = Callable[[int, int], None]
"""progress(finished runs, total runs)."""


@dataclass
class CaseResult:
    name: str
    spec: dict[str, Any]
    rows: list[dict[str, Any]]
    failed: list[str] = field(default_factory=list)
    """Runs that failed: "key: reason"."""


def _strict_rows(payload_rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows exactly as JSON holds them (so in-process and HTTP results compare equal)."""
    rows: list[dict[str, Any]] = json.loads(json.dumps(payload_rows, allow_nan=False))
    return rows


def run_local(
    loaded: LoadedSuite,
    cases: list[Case],
    *,
    workers: int | None = None,
    dask: str | None = None,
    data_dir: Path | None = None,
    progress: ProgressFn | None = None,
    producers: dict[str, dict[str, Any]] | None = None,
) -> list[CaseResult]:
    """Run the cases through the store and dispatcher in this process (local pool or Dask).

    ``producers``: filled with the Dask workers' `code_versions` by address once the runs are
    done (with ``dask``; see `provenance`)."""
    from service.campaign import CampaignSpec, DaskExecutor, LocalExecutor, expand
    from service.runner import CampaignRunner, submit_campaign
    from service.store import Store, StoreError
    from service.telemetry import endpoint_owner

    tmp = None
    if data_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="fleetsafe-regress-")
        data_dir = Path(tmp.name)
    try:
        store = Store(data_dir)
    except StoreError as exc:
        raise RegressError(f"--data {data_dir}: {exc}") from None
    try:
        executor = DaskExecutor(dask) if dask else LocalExecutor(workers)
    except Exception as exc:
        store.close()
        raise RegressError(f"--dask {dask}: cannot reach the Dask scheduler: {exc}") from None
    from service.settings import SettingsError, load_settings
    from service.telemetry import Hub, NullHub

    hub: Hub | NullHub | None = None
    runner: CampaignRunner | None = None
    try:  # whatever fails from here on, the prestarted run processes end with the executor
        executor.prestart(  # warm while the cases are set up
            sum(len(expand(CampaignSpec.model_validate(loaded.specs[c.name]))) for c in cases)
        )
        try:
            max_attempts = load_settings().max_attempts  # FLEETSAFE_MAX_ATTEMPTS
        except SettingsError as exc:
            raise RegressError(str(exc)) from None
        hub = owner = endpoint_owner()
        ids = {
            c.name: submit_campaign(store, CampaignSpec.model_validate(loaded.specs[c.name]))
            for c in cases
        }
        runner = CampaignRunner(
            store=store,
            executor=executor,
            max_attempts=max_attempts,
            on_progress=owner.progress,
            campaigns=list(ids.values()),  # not the other campaigns of a shared --data store
        )
        runner.start()
        while True:
            seen = runner.run_ends()  # before the read: an end after it wakes the wait below
            counts = [store.get_campaign(cid)["counts"] for cid in ids.values()]  # type: ignore[index]
            total = sum(c["total"] for c in counts)
            finished = sum(c["done"] + c["failed"] for c in counts)
            if progress:
                progress(finished, total)
            if finished == total:
                break
            runner.wait_run_end(seen, 0.25)
        from service.stats import campaign_statistics, results_json  # pandas, statsmodels

        results = []
        for c in cases:
            cid = ids[c.name]
            record = store.get_campaign(cid)
            assert record is not None
            table = campaign_statistics(
                store.campaign_run_table(cid), store.campaign_event_table(cid)
            )
            failed_runs, _ = store.list_runs(cid, status="failed", limit=10_000)
            failed = [f"{r['key']}: {r.get('error') or 'failed'}" for r in failed_runs]
            rows = _strict_rows(results_json(record, table)["rows"])
            results.append(CaseResult(c.name, loaded.specs[c.name], rows, failed))
        if producers is not None and isinstance(executor, DaskExecutor):
            producers.update(executor.worker_versions())
        return results
    finally:
        if runner is not None:
            runner.stop()
        executor.shutdown()
        if hub is not None:
            hub.close()
        store.close()
        if tmp is not None:
            tmp.cleanup()


def run_remote(
    loaded: LoadedSuite,
    cases: list[Case],
    *,
    url: str,
    key: str | None,
    progress: ProgressFn | None = None,
    poll_s: float = 1.0,
    timeout_s: float = 24 * 3600.0,
) -> tuple[list[CaseResult], dict[str, Any]]:
    """Submit the cases to a running service and collect their statistics over HTTP."""
    import httpx

    headers = {"Authorization": f"Bearer {key}"} if key else {}
    base = url.rstrip("/")
    try:
        with httpx.Client(base_url=base, headers=headers, timeout=30.0) as client:
            health = client.get("/health")
            health.raise_for_status()
            ids: dict[str, str] = {}  # case -> campaign id, filled as they are submitted
            try:
                results = _remote_night(
                    client, loaded, cases, ids, url=url, progress=progress, poll_s=poll_s,
                    timeout_s=timeout_s,
                )  # fmt: skip
            except BaseException:
                # A night that ends without its results (a case refused, cancelled, timed out,
                # the service unreachable, Ctrl-C) leaves nothing of its own running there.
                _cancel_remote(client, ids.values())
                raise
            return results, health.json()
    except httpx.HTTPError as exc:
        raise RegressError(f"--url {url}: cannot use the service: {exc}") from None


def _remote_night(
    client: Any,
    loaded: LoadedSuite,
    cases: list[Case],
    ids: dict[str, str],
    *,
    url: str,
    progress: ProgressFn | None,
    poll_s: float,
    timeout_s: float,
) -> list[CaseResult]:
    """`run_remote`'s night on the service: submit the cases (``ids`` gets each campaign's id
    as it is accepted, for the caller's clean-up), poll them to their end, fetch the results."""
    for c in cases:
        r = client.post("/campaigns", json=loaded.specs[c.name])
        if r.status_code != 202:
            raise RegressError(
                f"--url {url}: the service refused case {c.name} "
                f"(HTTP {r.status_code}): {_detail(r)}"
            )
        ids[c.name] = r.json()["id"]
    t0 = time.monotonic()
    while True:
        recs = {}
        for name, cid in ids.items():
            r = client.get(f"/campaigns/{cid}")
            r.raise_for_status()
            recs[name] = r.json()
        prog = [rec["progress"] for rec in recs.values()]
        total = sum(p["total"] for p in prog)
        finished = sum(p["done"] + p["failed"] for p in prog)
        if progress:
            progress(finished, total)
        if finished == total:
            break
        cancelled = sorted(n for n, rec in recs.items() if rec["status"] == "cancelled")
        if cancelled:  # its runs will never all finish: a night cut short is no result
            raise RegressError(
                f"--url {url}: case(s) {', '.join(cancelled)} were cancelled on the "
                f"service (campaign {', '.join(ids[n] for n in cancelled)}); run again"
            )
        if time.monotonic() - t0 > timeout_s:
            raise RegressError(f"--url {url}: the suite did not finish in {timeout_s:g} s")
        time.sleep(poll_s)
    results = []
    for c in cases:
        cid = ids[c.name]
        r = client.get(f"/campaigns/{cid}/results", params={"format": "json"})
        r.raise_for_status()
        rows = _strict_rows(r.json()["rows"])
        failed: list[str] = []
        if recs[c.name]["progress"]["failed"]:
            runs = client.get(f"/campaigns/{cid}/runs", params={"status": "failed", "limit": 1000})
            if runs.status_code == 200:
                body = runs.json()
                items = body.get("items", body) if isinstance(body, dict) else body
                failed = [f"{x.get('key')}: {x.get('error')}" for x in items]
            if not failed:
                failed = [f"{recs[c.name]['progress']['failed']} run(s) failed"]
        results.append(CaseResult(c.name, loaded.specs[c.name], rows, failed))
    return results


def _cancel_remote(client: Any, campaign_ids: Iterable[str], *, within_s: float = 10.0) -> None:
    """Cancel the campaigns a failed night submitted, within ``within_s`` [s] in all (best
    effort: a service that does not answer is told about once, not waited for per campaign)."""
    import httpx

    todo = list(campaign_ids)
    deadline = time.monotonic() + within_s
    for i, cid in enumerate(todo):
        left = deadline - time.monotonic()
        try:
            if left <= 0:
                raise TimeoutError(f"not within {within_s:g} s")
            r = client.post(
                f"/campaigns/{cid}/cancel", timeout=httpx.Timeout(left, connect=min(left, 2.0))
            )
        except Exception as exc:  # unreachable, or too slow: the rest are not tried either
            print(f"regress: campaign(s) {', '.join(todo[i:])} not cancelled on the service: "
                  f"{exc}", file=sys.stderr)  # fmt: skip
            return
        if r.status_code >= 400 and r.status_code != 409:  # 409: it had finished anyway
            print(f"regress: campaign {cid} not cancelled on the service (HTTP "
                  f"{r.status_code}): {_detail(r)}", file=sys.stderr)  # fmt: skip


def _detail(r: Any) -> str:
    try:
        body = r.json()
    except ValueError:
        return str(r.text)[:300]
    return str(body.get("detail", body))[:300] if isinstance(body, dict) else str(body)[:300]


# ============================================================================ baseline
def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _bad_row(row: dict[str, Any]) -> str | None:
    """What makes a results row unusable (its group columns, its counts), or None."""
    if not isinstance(row.get("variant"), str):
        return "'variant' is not a text"
    for col in ("mu", "penetration_rate"):
        if not (_is_number(row.get(col)) and math.isfinite(row[col])):
            return f"{col!r} is not a finite number"
    for col in ("hazards", "collisions"):
        value = row.get(col)
        if col in row and not (_is_number(value) and value >= 0 and float(value).is_integer()):
            return f"{col!r} is not a count (an integer >= 0): {value!r}"
    return None


def read_baseline(path: Path, *, missing_ok: bool = False) -> dict[str, Any] | None:
    """The baseline at ``path``; RegressError (exit 2) if missing or corrupt."""
    if not path.exists():
        if missing_ok:
            return None
        raise RegressError(
            f"baseline {path} does not exist; create it with --update-baseline "
            "(it records the results of this code as the reference)"
        )
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise RegressError(f"baseline {path}: cannot read it: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RegressError(
            f"baseline {path} is corrupt (not valid JSON: {exc}); restore it from version "
            "control or recreate it with --update-baseline after removing it"
        ) from None
    problems = []
    if not isinstance(data, dict) or data.get("format") != BASELINE_FORMAT:
        problems.append(f"format is not {BASELINE_FORMAT!r}")
    elif data.get("version") != BASELINE_VERSION:
        problems.append(f"version {data.get('version')!r} is not {BASELINE_VERSION}")
    elif not isinstance(data.get("cases"), dict):
        problems.append("it has no 'cases' object")
    else:
        for name, case in data["cases"].items():
            if not (
                isinstance(case, dict)
                and isinstance(case.get("spec"), dict)
                and isinstance(case.get("rows"), list)
                and all(isinstance(r, dict) for r in case["rows"])
                and isinstance(case.get("produced_by"), dict)
            ):
                problems.append(f"case {name!r} lacks spec, rows or produced_by")
            else:
                for i, row in enumerate(case["rows"]):
                    if (why := _bad_row(row)) is not None:
                        problems.append(f"case {name!r} row {i}: {why}")
    if problems:
        raise RegressError(
            f"baseline {path} is corrupt ({'; '.join(problems)}); restore it from version "
            "control or recreate it with --update-baseline after removing it"
        )
    return data


def check_baseline_cases(baseline: dict[str, Any], loaded: LoadedSuite, cases: list[Case]) -> None:
    """Every selected case is in the baseline, made for the same campaign definition."""
    problems = []
    for c in cases:
        entry = baseline["cases"].get(c.name)
        if entry is None:
            problems.append(f"case {c.name} has no baseline")
        elif entry["spec"] != loaded.specs[c.name]:
            diff = sorted(
                k
                for k in set(entry["spec"]) | set(loaded.specs[c.name])
                if entry["spec"].get(k) != loaded.specs[c.name].get(k)
            )
            problems.append(
                f"case {c.name} was baselined with a different definition ({', '.join(diff)})"
            )
    if problems:
        raise RegressError(
            "; ".join(problems) + "; run with --update-baseline to record the current definition"
        )


def write_baseline(
    path: Path,
    existing: dict[str, Any] | None,
    suite: Suite,
    results: list[CaseResult],
    prov: dict[str, Any],
) -> None:
    """Write (atomically) the baseline with these cases' results; other cases are kept."""
    cases = dict(existing["cases"]) if existing else {}
    for r in results:
        cases[r.name] = {"spec": r.spec, "produced_by": prov, "rows": r.rows}
    data = {
        "format": BASELINE_FORMAT,
        "version": BASELINE_VERSION,
        "suite": suite.name,
        "produced_by": prov,
        "cases": {k: cases[k] for k in sorted(cases)},
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
    os.replace(tmp, path)


def results_document(
    suite: Suite, results: list[CaseResult], prov: dict[str, Any]
) -> dict[str, Any]:
    """This night's results in the baseline's format (usable as a baseline or with --results)."""
    return {
        "format": BASELINE_FORMAT,
        "version": BASELINE_VERSION,
        "suite": suite.name,
        "produced_by": prov,
        "cases": {
            r.name: {"spec": r.spec, "produced_by": prov, "rows": r.rows, "failed": r.failed}
            for r in results
        },
    }


# ============================================================================ comparison
def group_key(row: dict[str, Any]) -> tuple[str, float, float]:
    """The row's `GROUP_COLUMNS`: (variant, mu, penetration rate)."""
    variant, mu, p = (row[c] for c in GROUP_COLUMNS)
    return (str(variant), float(mu), float(p))


def group_label(key: tuple[str, float, float]) -> str:
    return f"{key[0]} mu={key[1]:g} p={key[2]:g}"


@dataclass
class MetricResult:
    case: str
    group: str
    metric: str
    baseline: float | None
    current: float | None
    verdict: Verdict
    test: str
    """How it was judged, e.g. "exact conditional Poisson test ... p=0.003 (...)" or
    "|diff| 0.02 <= tolerance 0.05"; `how` adds the multiple-comparison correction."""
    p_value: float | None = None
    """Tested metrics: the test's one-sided p-value in the direction of the change (1 when
    there is no change); None when nothing was tested."""
    p_adjusted: float | None = None
    """That p-value adjusted by Holm's method over its family (`correct_verdicts`)."""
    family_size: int | None = None
    """How many tests the family has: the run's tests of this metric at this alpha."""
    worse: bool | None = None
    """Whether the change is in the worse direction; None when there is no change."""
    sizeable: bool = False
    """Whether the change reaches min_difference or min_ratio."""
    alpha: float | None = None
    """The family-wise significance level it is judged at (tested metrics)."""

    @property
    def how(self) -> str:
        if self.p_adjusted is None or self.family_size is None:
            return self.test
        return f"{self.test}; Holm over {self.family_size} test(s): p={self.p_adjusted:.3g}"


@dataclass
class ExactDiff:
    case: str
    group: str
    metric: str
    baseline: Any
    current: Any


@dataclass
class CaseComparison:
    name: str
    metrics: list[MetricResult]
    exact: list[ExactDiff]
    missing_groups: list[str]
    """Groups of the baseline absent from the current results (runs lost)."""
    new_groups: list[str]
    baseline_rows: list[dict[str, Any]]
    current_rows: list[dict[str, Any]]

    @property
    def regressed(self) -> list[MetricResult]:
        return [m for m in self.metrics if m.verdict == "regressed"]

    @property
    def missing(self) -> list[MetricResult]:
        """Metrics defined in the baseline and undefined now: they fail the night."""
        return [m for m in self.metrics if m.verdict == "missing"]

    @property
    def new(self) -> list[MetricResult]:
        """Metrics undefined in the baseline and defined now: a note."""
        return [m for m in self.metrics if m.verdict == "new"]

    @property
    def improved(self) -> list[MetricResult]:
        return [m for m in self.metrics if m.verdict == "improved"]


def _num(v: Any) -> float | None:
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _is_worse(diff: float, tol: Tolerance) -> bool:
    return diff > 0 if tol.better == "lower" else diff < 0


def _direction(diff: float, tol: Tolerance) -> Verdict:
    return "regressed" if _is_worse(diff, tol) else "improved"


RESTATED_COLUMNS = (
    "collision_rate_ci_low",
    "collision_rate_ci_high",
    "collision_rate_change_ci_low",
    "collision_rate_change_ci_high",
)
"""Columns of a stored table that `restate_intervals` recomputes from its counts."""


def restate_intervals(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A stored case's rows with their `RESTATED_COLUMNS` recomputed from their counts.

    The intervals are functions of the group's and its penetration-0 group's hazards and
    collisions (`service.stats.collision_rate_columns`), so a table recorded with older
    interval methods compares exactly with one computed now. Only columns a row has are
    replaced; rows without the group columns, hazards and collisions are returned as they are.
    """
    import pandas as pd

    from service.stats import collision_rate_columns

    need = (*GROUP_COLUMNS, "hazards", "collisions")
    if not rows or not all(all(k in r for k in need) for r in rows):
        return rows
    frame = pd.DataFrame(
        {
            "scenario": [str(r.get("scenario", "")) for r in rows],
            **{k: [r[k] for r in rows] for k in need},
        }
    )
    table = collision_rate_columns(frame)
    out = []
    for i, r in enumerate(rows):
        r = dict(r)
        for col in RESTATED_COLUMNS:
            if col in r:
                r[col] = _num(float(table[col].iloc[i]))
        out.append(r)
    return out


@dataclass(frozen=True)
class _Assessment:
    verdict: Verdict
    how: str
    baseline: float | None
    current: float | None
    p_value: float | None = None
    worse: bool | None = None
    sizeable: bool = False


def _events(metric: str, row: dict[str, Any]) -> tuple[int | None, int]:
    """(events, hazards) of a tested metric: the collisions, or the rate times the hazards;
    events is None when the metric is undefined (no hazards, or a null)."""
    h = _num(row.get("hazards"))
    n = int(h) if h is not None and h > 0 else 0
    if metric == "collision_rate":
        k = _num(row.get("collisions"))
    else:
        v = _num(row.get(metric))
        k = None if v is None else v * n
    if n == 0 or k is None or k < 0:
        return None, n
    return round(k), n


def _poisson_pvalue(kc: int, nc: int, kb: int, nb: int, alternative: str) -> float:
    """One-sided exact conditional test that the current rate is larger / smaller."""
    import warnings

    from statsmodels.stats.rates import test_poisson_2indep

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        p = float(
            test_poisson_2indep(kc, nc, kb, nb, method="exact-cond", alternative=alternative).pvalue
        )
    return min(p, 1.0) if math.isfinite(p) else 1.0


def _assess_poisson(
    metric: str, base: dict[str, Any], cur: dict[str, Any], tol: Tolerance
) -> _Assessment:
    kb, nb = _events(metric, base)
    kc, nc = _events(metric, cur)
    unit = "collisions" if metric == "collision_rate" else "activations"
    if kb is None and kc is None:
        return _Assessment(
            "unchanged", "undefined in both (no hazards or null): not compared", None, None
        )
    if kc is None:
        assert kb is not None
        why = "no hazards now" if nc == 0 else f"{metric} is null now"
        return _Assessment(
            "missing",
            f"{why}, the baseline has {kb} {unit} in {nb} hazards: this value was lost",
            kb / nb if metric == "collision_rate" else _num(base.get(metric)),
            None,
        )
    if kb is None:
        why = "no hazards in the baseline" if nb == 0 else f"{metric} is null in the baseline"
        return _Assessment(
            "new",
            f"{why}, now {kc} {unit} in {nc} hazards: new, not compared",
            None,
            kc / nc if metric == "collision_rate" else _num(cur.get(metric)),
        )
    rb: float | None
    rc: float | None
    if metric == "collision_rate":
        rb, rc = kb / nb, kc / nc
    else:  # the rows' values, not the rounded counts
        rb, rc = _num(base.get(metric)), _num(cur.get(metric))
    diff = kc / nc - kb / nb
    lo_rate, hi_rate = min(kb / nb, kc / nc), max(kb / nb, kc / nc)
    ratio = hi_rate / lo_rate if lo_rate > 0 else (math.inf if hi_rate > 0 else 1.0)
    sizeable = abs(diff) >= tol.min_difference or (
        math.isfinite(tol.min_ratio) and ratio >= tol.min_ratio
    )
    counts = f"{kb}/{nb} vs {kc}/{nc} {unit} per hazard, ratio {ratio:.3g}"
    small = (
        ""
        if sizeable
        else f"; below min_difference {tol.min_difference:g} and min_ratio {tol.min_ratio:g}"
    )
    worse = None if diff == 0 else _is_worse(diff, tol)
    if metric == "collision_rate" and tol.method == "interval-overlap":
        from service.stats import poisson_rate_interval

        level = 1.0 - tol.alpha  # the intervals' confidence: 95 % at the default alpha
        lo_b, hi_b = poisson_rate_interval(kb, nb, level)
        lo_c, hi_c = poisson_rate_interval(kc, nc, level)
        changed = (lo_c > hi_b or hi_c < lo_b) and sizeable
        how = (
            f"exact Poisson {100.0 * level:g} % [{lo_b:.3f}, {hi_b:.3f}] vs [{lo_c:.3f}, "
            f"{hi_c:.3f}] ({counts}; not corrected for multiple comparisons){small}"
        )
        return _Assessment(
            _direction(diff, tol) if changed else "unchanged", how, rb, rc, None, worse, sizeable
        )
    if kb + kc == 0:
        return _Assessment("unchanged", f"no {unit} in either ({counts}): nothing to test", rb, rc)
    if diff == 0:
        p = 1.0
        side = "no change"
    else:
        p = _poisson_pvalue(kc, nc, kb, nb, "larger" if diff > 0 else "smaller")
        side = "one-sided, worse" if worse else "one-sided, better"
    how = f"exact conditional Poisson test ({side}) p={p:.3g} ({counts}){small}"
    changed = worse is not None and p < tol.alpha and sizeable
    return _Assessment(
        _direction(diff, tol) if changed else "unchanged", how, rb, rc, p, worse, sizeable
    )


def _assess(metric: str, base: dict[str, Any], cur: dict[str, Any], tol: Tolerance) -> _Assessment:
    if METRIC_KINDS[metric] in TESTED_KINDS:
        return _assess_poisson(metric, base, cur, tol)
    b, c = _num(base.get(metric)), _num(cur.get(metric))
    if b is None and c is None:
        return _Assessment("unchanged", "both undefined", None, None)
    if c is None:
        return _Assessment("missing", f"undefined now (null), {b:.4g} in the baseline", b, None)
    if b is None:
        return _Assessment("new", f"undefined in the baseline, {c:.4g} now: not compared", None, c)
    diff = c - b
    changed = abs(diff) > tol.tolerance
    how = f"|diff| {abs(diff):.4g} {'>' if changed else '<='} tolerance {tol.tolerance:g}"
    return _Assessment(_direction(diff, tol) if changed else "unchanged", how, b, c)


def judge_metric(
    metric: str, base: dict[str, Any], cur: dict[str, Any], tol: Tolerance
) -> tuple[Verdict, str, float | None, float | None]:
    """Classify one metric of one group on its own: (verdict, how, baseline, current value).

    A tested metric's verdict here is that of a single test (no multiple-comparison
    correction); `compare_case` and `compare` correct it over all their tests.
    """
    a = _assess(metric, base, cur, tol)
    return a.verdict, a.how, a.baseline, a.current


def correct_verdicts(
    comparisons: list[CaseComparison], *, method: Literal["holm", "none"] = "holm"
) -> None:
    """Set the tested metrics' verdicts from p-values corrected for multiple comparisons.

    A family is every test of one metric at one alpha across ``comparisons`` (all cases and
    groups of a run). Holm's step-down method (statsmodels ``multipletests``) adjusts the
    worse-direction p-values (a change in the better direction counts as p = 1 there) for
    regressions and the better-direction ones for improvements, so for each metric the chance
    that a night without a real change regresses it anywhere is at most its alpha (and so is
    the chance that it improves it: a family of its own). A change counts when its adjusted
    p < alpha and it is sizeable (min_difference or min_ratio). ``method = "none"`` applies
    no correction (each test at alpha on its own; for comparison). Metrics without a p-value
    (quantiles, missing, new, interval-overlap) keep their verdicts.
    """
    from statsmodels.stats.multitest import multipletests

    families: dict[tuple[str, float], list[MetricResult]] = {}
    for comp in comparisons:
        for m in comp.metrics:
            if m.p_value is not None and m.alpha is not None:
                families.setdefault((m.metric, m.alpha), []).append(m)
    for (_metric, alpha), ms in families.items():
        adjusted = {}
        for direction in (True, False):
            pv = [m.p_value if m.worse is direction and m.p_value is not None else 1.0 for m in ms]
            if method == "holm":
                adj = [float(x) for x in multipletests(pv, alpha=alpha, method="holm")[1]]
            else:
                adj = [float(x) for x in pv]
            adjusted[direction] = adj
        for i, m in enumerate(ms):
            p_adj = 1.0 if m.worse is None else adjusted[m.worse][i]
            m.p_adjusted = p_adj
            m.family_size = len(ms) if method == "holm" else 1
            if m.worse is not None and m.sizeable and p_adj < alpha:
                m.verdict = "regressed" if m.worse else "improved"
            else:
                m.verdict = "unchanged"


def compare_case(
    name: str,
    base_rows: list[dict[str, Any]],
    cur_rows: list[dict[str, Any]],
    tolerances: dict[str, Tolerance],
    *,
    correct: bool = True,
) -> CaseComparison:
    """Exact and statistical comparison of one case's rows.

    With ``correct`` the tests are corrected for multiple comparisons over this case
    (`correct_verdicts`); `compare` corrects over all the run's cases instead.
    """
    base = {group_key(r): r for r in base_rows}
    cur = {group_key(r): r for r in cur_rows}
    exact: list[ExactDiff] = []
    metrics: list[MetricResult] = []
    for key in sorted(set(base) & set(cur)):
        b, c = base[key], cur[key]
        label = group_label(key)
        for col in sorted(set(b) | set(c)):
            if b.get(col) != c.get(col):
                exact.append(ExactDiff(name, label, col, b.get(col), c.get(col)))
        for metric, tol in tolerances.items():
            a = _assess(metric, b, c, tol)
            metrics.append(
                MetricResult(
                    name,
                    label,
                    metric,
                    a.baseline,
                    a.current,
                    a.verdict,
                    a.how,
                    p_value=a.p_value,
                    worse=a.worse,
                    sizeable=a.sizeable,
                    alpha=tol.alpha if a.p_value is not None else None,
                )
            )
    comp = CaseComparison(
        name=name,
        metrics=metrics,
        exact=exact,
        missing_groups=[group_label(k) for k in sorted(set(base) - set(cur))],
        new_groups=[group_label(k) for k in sorted(set(cur) - set(base))],
        baseline_rows=base_rows,
        current_rows=cur_rows,
    )
    if correct:
        correct_verdicts([comp])
    return comp


@dataclass
class Outcome:
    comparisons: list[CaseComparison]
    baseline_prov: dict[str, Any]
    current_prov: dict[str, Any]
    deterministic_expected: bool
    """Same clean commit, SUMO and assist settings: the exact check must pass."""

    @property
    def nondeterministic(self) -> bool:
        return self.deterministic_expected and any(
            c.exact or c.missing_groups or c.new_groups for c in self.comparisons
        )

    @property
    def regressed(self) -> bool:
        return self.nondeterministic or any(
            c.regressed or c.missing or c.missing_groups for c in self.comparisons
        )

    @property
    def exit_code(self) -> int:
        return EXIT_REGRESSED if self.regressed else EXIT_OK


def compare(
    loaded: LoadedSuite,
    cases: list[Case],
    baseline: dict[str, Any],
    results: list[CaseResult],
    prov: dict[str, Any],
) -> Outcome:
    """Compare the cases with the baseline; the tests are corrected over all of them."""
    by_name = {r.name: r for r in results}
    comps = [
        compare_case(
            c.name,
            restate_intervals(baseline["cases"][c.name]["rows"]),
            by_name[c.name].rows,
            loaded.suite.tolerances_for(c),
            correct=False,
        )
        for c in cases
    ]
    correct_verdicts(comps)
    base_provs = [baseline["cases"][c.name]["produced_by"] for c in cases]
    same = all(same_producer(bp, prov) for bp in base_provs)
    return Outcome(comps, base_provs[0] if base_provs else {}, prov, same)


# ============================================================================ reports
def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def markdown_report(outcome: Outcome, suite: Suite, *, quick: bool) -> str:
    lines = [f"# Regression: {suite.name}{' (quick)' if quick else ''}", ""]
    n_reg = sum(len(c.regressed) for c in outcome.comparisons)
    n_miss = sum(len(c.missing) for c in outcome.comparisons)
    n_new = sum(len(c.new) for c in outcome.comparisons)
    n_imp = sum(len(c.improved) for c in outcome.comparisons)
    n_exact = sum(len(c.exact) for c in outcome.comparisons)
    n_tests = sum(1 for c in outcome.comparisons for m in c.metrics if m.p_value is not None)
    verdict = "REGRESSED" if outcome.regressed else "OK"
    lines += [
        f"**{verdict}**: {n_reg} metric(s) regressed, {n_miss} missing (defined in the baseline, "
        f"undefined now), {n_imp} improved, {n_new} new; exact check: "
        + ("identical to the baseline" if n_exact == 0 else f"{n_exact} value(s) differ")
        + (
            " (same code, SUMO and assist settings as the baseline: a determinism failure)"
            if outcome.nondeterministic
            else ""
        ),
        "",
        f"Rates ({n_tests} tests: collisions and activations per hazard) by the exact "
        "conditional Poisson test, one-sided in the direction of the change, with Holm's "
        "correction over all of this run's tests of each metric; a change counts when the "
        "adjusted p < alpha and |difference| >= min_difference or the rate ratio >= min_ratio. "
        "A missing value fails the night; a new one is a note.",
        "",
        "| | baseline | current |",
        "|---|---|---|",
    ]
    for k in ("fleetsafe", "sumo", "commit", "dirty", "assist", "executor", "created_at"):
        b, c = outcome.baseline_prov.get(k), outcome.current_prov.get(k)
        lines.append(f"| {k} | {_fmt(b)} | {_fmt(c)} |")
    for comp in outcome.comparisons:
        lines += ["", f"## {comp.name}", ""]
        if comp.missing_groups:
            lines.append(f"Missing groups (no finished runs): {', '.join(comp.missing_groups)}")
        if comp.new_groups:
            lines.append(f"Groups without a baseline: {', '.join(comp.new_groups)}")
        lines += [
            "| group | metric | baseline | current | change | verdict | test |",
            "|---|---|---|---|---|---|---|",
        ]
        for m in comp.metrics:
            change = (
                f"{m.current - m.baseline:+.4g}"
                if m.current is not None and m.baseline is not None
                else "-"
            )
            mark = {"regressed": "**regressed**", "missing": "**missing**"}.get(
                m.verdict, m.verdict
            )
            how = m.how.replace("|", "\\|")  # a bar inside a table cell
            lines.append(
                f"| {m.group} | {m.metric} | {_fmt(m.baseline)} | {_fmt(m.current)} | {change} "
                f"| {mark} | {how} |"
            )
        if comp.exact:
            lines += ["", f"Exact differences ({len(comp.exact)}):", ""]
            lines += ["| group | column | baseline | current |", "|---|---|---|---|"]
            lines += [
                f"| {d.group} | {d.metric} | {_fmt(d.baseline)} | {_fmt(d.current)} |"
                for d in comp.exact
            ]
        else:
            lines += ["", "Exact check: identical to the baseline."]
    return "\n".join(lines) + "\n"


def junit_report(outcome: Outcome, suite: Suite, path: Path) -> None:
    from junitparser import Failure, JUnitXml, TestCase, TestSuite

    xml = JUnitXml(f"fleetsafe-regress-{suite.name}")
    for comp in outcome.comparisons:
        ts = TestSuite(comp.name)
        for k in ("fleetsafe", "sumo", "commit"):
            ts.add_property(f"current.{k}", str(outcome.current_prov.get(k)))
            ts.add_property(f"baseline.{k}", str(outcome.baseline_prov.get(k)))
        exact = TestCase("exact", classname=f"{suite.name}.{comp.name}")
        if comp.exact and outcome.deterministic_expected:
            exact.result = [Failure(f"{len(comp.exact)} value(s) differ with the same code")]
        exact.system_out = (
            "\n".join(f"{d.group} {d.metric}: {d.baseline!r} -> {d.current!r}" for d in comp.exact)
            or "identical"
        )
        ts.add_testcase(exact)
        for g in comp.missing_groups:
            tc = TestCase(f"{g} present", classname=f"{suite.name}.{comp.name}")
            tc.result = [Failure(f"group {g} has no finished runs")]
            ts.add_testcase(tc)
        for m in comp.metrics:
            tc = TestCase(f"{m.group} {m.metric}", classname=f"{suite.name}.{comp.name}")
            if m.verdict in ("regressed", "missing"):
                tc.result = [
                    Failure(f"{m.verdict}: {_fmt(m.baseline)} -> {_fmt(m.current)} ({m.how})")
                ]
            tc.system_out = f"{m.verdict}: {_fmt(m.baseline)} -> {_fmt(m.current)} ({m.how})"
            ts.add_testcase(tc)
        ts.update_statistics()
        xml.add_testsuite(ts)
    xml.update_statistics()
    xml.write(str(path), pretty=True)


def plot_case(comp: CaseComparison, path: Path) -> None:
    """Collision rate (with exact Poisson intervals) against penetration, baseline vs current
    (a `matplotlib.figure.Figure` of its own, no pyplot: see `service.plots`)."""
    from matplotlib.figure import Figure

    keys = sorted(
        {(str(r["variant"]), float(r["mu"])) for r in comp.current_rows + comp.baseline_rows}
    )
    fig = Figure(figsize=(6.4, 4.0), dpi=110)
    ax = fig.subplots()
    for label, rows, style in (
        ("baseline", comp.baseline_rows, "--"),
        ("current", comp.current_rows, "-"),
    ):
        for variant, mu in keys:
            sel = sorted(
                (r for r in rows if r["variant"] == variant and float(r["mu"]) == mu),
                key=lambda r: float(r["penetration_rate"]),
            )
            xs = [float(r["penetration_rate"]) for r in sel]
            ys = [_num(r.get("collision_rate")) for r in sel]
            lo = [_num(r.get("collision_rate_ci_low")) for r in sel]
            hi = [_num(r.get("collision_rate_ci_high")) for r in sel]
            pts = [
                (x, y, lo_, hi_)
                for x, y, lo_, hi_ in zip(xs, ys, lo, hi, strict=True)
                if y is not None
            ]
            if not pts:
                continue
            x_, y_, l_, h_ = zip(*pts, strict=True)
            # Exact Poisson intervals contain the rate; the clip only guards old tables.
            err = [
                [
                    max(0.0, y - (lo_ if lo_ is not None else y))
                    for y, lo_ in zip(y_, l_, strict=True)
                ],
                [
                    max(0.0, (hi_ if hi_ is not None else y) - y)
                    for y, hi_ in zip(y_, h_, strict=True)
                ],
            ]
            ax.errorbar(
                x_,
                y_,
                yerr=err,
                fmt="o" + style,
                capsize=3,
                label=f"{label}: {variant}, mu {mu:g}",
            )
    ax.set_xlabel("penetration rate [-]")
    ax.set_ylabel("collisions per hazard [1/event]")
    ax.set_title(f"{comp.name}: collision rate, baseline vs current (95 % exact Poisson)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def history_record(
    outcome: Outcome | None,
    results: list[CaseResult],
    prov: dict[str, Any],
    *,
    suite: Suite,
    quick: bool,
) -> dict[str, Any]:
    metrics: dict[str, dict[str, dict[str, Any]]] = {}
    for r in results:
        metrics[r.name] = {
            group_label(group_key(row)): {
                k: row.get(k) for k in ("collisions", "hazards", *METRIC_KINDS) if k in row
            }
            for row in r.rows
        }
    return {
        "time": prov.get("created_at"),
        "suite": suite.name,
        "quick": quick,
        "commit": prov.get("commit"),
        "fleetsafe": prov.get("fleetsafe"),
        "sumo": prov.get("sumo"),
        "verdict": None if outcome is None else ("regressed" if outcome.regressed else "ok"),
        "metrics": metrics,
    }


def append_history(path: Path, record: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        f.write(json.dumps(record, allow_nan=False) + "\n")


def read_history(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        raise RegressError(f"history file {path} does not exist (regress --report writes one)")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RegressError(f"history file {path}: cannot read it as text: {exc}") from None
    records = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise RegressError(f"{path}:{n}: not a JSON line ({exc})") from None
        if not isinstance(rec, dict) or not isinstance(rec.get("metrics"), dict):
            raise RegressError(f"{path}:{n}: not a history record (no 'metrics')")
        if not all(isinstance(v, dict) for v in rec["metrics"].values()):
            raise RegressError(f"{path}:{n}: not a history record ('metrics' of each case)")
        records.append(rec)
    if not records:
        raise RegressError(f"history file {path} has no records")
    return records


def plot_history(
    records: list[dict[str, Any]], out: Path, *, metrics: Iterable[str] | None = None
) -> list[Path]:
    """One PNG per case: each metric's trend over nights, one line per group."""
    from matplotlib.figure import Figure

    wanted = list(metrics or ("collision_rate", "auto_activations_per_hazard", "utilisation_p95"))
    out.mkdir(parents=True, exist_ok=True)
    cases = sorted({c for rec in records for c in rec["metrics"]})
    paths = []
    for case in cases:
        fig = Figure(figsize=(7.0, 2.4 * len(wanted)), dpi=110)
        axes = fig.subplots(len(wanted), 1, sharex=True, squeeze=False)
        groups = sorted({g for rec in records for g in rec["metrics"].get(case, {})})
        for ax, metric in zip(axes[:, 0], wanted, strict=True):
            for g in groups:
                xs, ys = [], []
                for i, rec in enumerate(records):
                    v = _num(rec["metrics"].get(case, {}).get(g, {}).get(metric))
                    if v is not None:
                        xs.append(i)
                        ys.append(v)
                if xs:
                    ax.plot(xs, ys, "o-", label=g, markersize=3)
            ax.set_ylabel(metric, fontsize=8)
            ax.grid(alpha=0.3)
        axes[0, 0].set_title(f"{case}: trend over nights")
        axes[0, 0].legend(fontsize=6, ncol=2)
        labels = [
            f"{str(rec.get('time', ''))[:10]}\n{str(rec.get('commit', ''))[:7]}" for rec in records
        ]
        axes[-1, 0].set_xticks(range(len(records)), labels, fontsize=6, rotation=0)
        axes[-1, 0].set_xlabel("night (date, commit)")
        fig.tight_layout()
        p = out / f"history-{case}.png"
        fig.savefig(p)
        paths.append(p)
    return paths


def write_report(
    report: Path,
    outcome: Outcome | None,
    suite: Suite,
    results: list[CaseResult],
    prov: dict[str, Any],
    *,
    quick: bool,
) -> None:
    report.mkdir(parents=True, exist_ok=True)
    doc = results_document(suite, results, prov)
    (report / "results.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    if outcome is not None:
        (report / "summary.md").write_text(markdown_report(outcome, suite, quick=quick))
        junit_report(outcome, suite, report / "junit.xml")
        (report / "comparison.json").write_text(
            json.dumps(
                {
                    "verdict": "regressed" if outcome.regressed else "ok",
                    "exit_code": outcome.exit_code,
                    "nondeterministic": outcome.nondeterministic,
                    "cases": {
                        c.name: {
                            "metrics": [{**m.__dict__, "how": m.how} for m in c.metrics],
                            "exact": [d.__dict__ for d in c.exact],
                            "missing_groups": c.missing_groups,
                            "new_groups": c.new_groups,
                        }
                        for c in outcome.comparisons
                    },
                },
                indent=1,
                default=str,
            )
            + "\n"
        )
        for comp in outcome.comparisons:
            plot_case(comp, report / f"{comp.name}.png")


# ============================================================================ command line
def add_parser(sub: Any) -> None:
    """Register `fleetsafe regress` on the top-level subparsers."""
    p = sub.add_parser(
        "regress",
        help="re-run a regression suite against a baseline (exit 0 ok, 1 regressed, 2 error)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Run the cases of a regression SUITE (TOML) through the campaign machinery and compare "
            "them with a BASELINE (JSON): an exact check (identical results with the same code, "
            "SUMO and seeds; any difference listed metric by metric) and a statistical check "
            "(collisions and activations per hazard by exact conditional Poisson tests, "
            "Holm-corrected over the run's tests of each metric; utilisation and workload "
            "quantiles by a tolerance), each metric classified improved / unchanged / regressed "
            "/ missing (undefined now: fails) / new against the suite's tolerances.\n\n"
            "Exit code: 0 nothing regressed, 1 something regressed, 2 the suite could not run.\n\n"
            "  fleetsafe regress regression/nightly.toml --baseline "
            "regression/baselines/nightly.json --quick --report out/regress\n"
            "  fleetsafe regress history out/nightly/history.jsonl --out out/nightly/history"
        ),
    )
    p.add_argument("suite", help="suite file (.toml), or the word 'history' (see below)")
    p.add_argument("history_file", nargs="?", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--baseline", type=Path, help="baseline JSON (required unless 'history')")
    p.add_argument("--quick", action="store_true", help="only the cases marked quick = true")
    p.add_argument(
        "--case",
        action="append",
        default=None,
        metavar="NAME",
        help="only this case (repeatable; combines with --quick)",
    )
    p.add_argument(
        "--update-baseline",
        action="store_true",
        help="rewrite the baseline with these results (selected cases), recording what produced "
        "them; exit 0",
    )
    p.add_argument(
        "--report",
        type=Path,
        default=None,
        help="write results.json, summary.md, junit.xml, comparison.json, one PNG per case, and "
        "append the night to history.jsonl in this folder (not with --results, which re-judges "
        "a night already run, nor with --update-baseline, which compares nothing)",
    )
    p.add_argument(
        "--history", type=Path, default=None, help="history file (default REPORT/history.jsonl)"
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument("--url", default=None, help="run on a running service (http://HOST:PORT)")
    where.add_argument(
        "--dask",
        default=None,
        metavar="ADDR",
        help="run on a Dask scheduler (FLEETSAFE_DASK_ADDRESS is not read: a suite runs where "
        "its command line says)",
    )
    where.add_argument(
        "--results",
        type=Path,
        default=None,
        help="judge saved results (a report's results.json) instead of running the suite",
    )
    p.add_argument("--key", default=None, help="API key for --url (or FLEETSAFE_API_KEY)")
    where.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local worker processes, in [1, 256] (default: the usable cores; FLEETSAFE_WORKERS "
        "is not read)",
    )
    p.add_argument("--data", type=Path, default=None, help="store folder (default: temporary)")
    p.add_argument("--out", type=Path, default=None, help="history: folder of the trend plots")
    p.add_argument(
        "--metric",
        action="append",
        default=None,
        help="history: a metric to plot; repeat it for several (--metric a --metric b)",
    )
    p.set_defaults(func=_cmd_regress)


def _err(msg: str) -> int:
    print(f"fleetsafe regress: error: {msg}", file=sys.stderr)
    return EXIT_CANNOT_RUN


def _cmd_history(args: argparse.Namespace) -> int:
    if args.history_file is None:
        return _err("usage: fleetsafe regress history HISTORY.jsonl [--out DIR] [--metric M]")
    try:
        records = read_history(args.history_file)
        unknown = sorted(set(args.metric or ()) - set(METRIC_KINDS) - {"collisions", "hazards"})
        if unknown:
            raise RegressError(
                f"--metric: unknown {', '.join(unknown)}; known: {', '.join(sorted(METRIC_KINDS))}"
            )
        out = args.out or args.history_file.parent / "history"
        if out.exists() and not out.is_dir():
            raise RegressError(f"--out {out}: exists and is not a folder")
        paths = plot_history(records, out, metrics=args.metric)
    except RegressError as exc:
        return _err(str(exc))
    print(f"{len(records)} night(s); trend plots: " + ", ".join(str(p) for p in paths))
    return EXIT_OK


def _load_results(
    path: Path, cases: list[Case], loaded: LoadedSuite
) -> tuple[list[CaseResult], dict[str, Any]]:
    """Saved results (a report's results.json) of these cases, and what produced them."""
    doc = read_baseline(path)
    assert doc is not None
    check_baseline_cases(doc, loaded, cases)
    results = [
        CaseResult(
            c.name,
            doc["cases"][c.name]["spec"],
            restate_intervals(doc["cases"][c.name]["rows"]),
            list(doc["cases"][c.name].get("failed", [])),
        )
        for c in cases
    ]
    return results, doc["produced_by"]


def _cmd_regress(args: argparse.Namespace) -> int:
    if args.suite == "history":
        return _cmd_history(args)
    if args.history_file is not None:
        return _err(f"unexpected argument {args.history_file}")
    if args.baseline is None:
        return _err("--baseline FILE is required (the reference results to compare with)")
    if args.workers is not None and not 1 <= args.workers <= 256:
        return _err(f"--workers must be in [1, 256], got {args.workers}")
    from service.assist_config import AssistSettingsError, load_assist_settings

    try:
        load_assist_settings()
        loaded = load_suite(Path(args.suite))
        cases = loaded.suite.selected(args.quick)
        if args.case:
            known = {c.name for c in cases}
            unknown = sorted(set(args.case) - known)
            if unknown:
                raise RegressError(
                    f"--case: no case {', '.join(unknown)} in the selection; cases: "
                    + ", ".join(sorted(known))
                )
            cases = [c for c in cases if c.name in set(args.case)]
        if not cases:
            raise RegressError(f"{args.suite}: no case is marked quick = true")
        from service.paths import unusable_folder, unwritable_file

        outputs: list[tuple[str, Path, str | None]] = []
        if args.report is not None:
            outputs.append(("--report", args.report, unusable_folder(args.report)))
        if args.update_baseline:
            outputs.append(("--baseline", args.baseline, unwritable_file(args.baseline)))
        elif args.history is not None and args.results is None:  # a night's record is added
            why = unwritable_file(args.history, append=True)
            outputs.append(("--history", args.history, why))
        for flag, path, why in outputs:
            if why:  # before the suite runs, not after
                raise RegressError(f"{flag} {path}: {why}")
        baseline = read_baseline(args.baseline, missing_ok=args.update_baseline)
        if baseline is not None and not args.update_baseline:
            check_baseline_cases(baseline, loaded, cases)
    except (RegressError, AssistSettingsError) as exc:
        return _err(str(exc))

    n_runs = sum(len(_grid(loaded.specs[c.name])) for c in cases)
    print(
        f"regress {loaded.suite.name}{' --quick' if args.quick else ''}: {len(cases)} case(s), "
        f"{n_runs} run(s)",
        file=sys.stderr,
    )
    try:
        if args.results is not None:
            results, prov = _load_results(args.results, cases, loaded)
        else:
            results, prov = _execute(args, loaded, cases, n_runs)
    except RegressError as exc:
        return _err(str(exc))
    failed = [f"{r.name}: {f}" for r in results for f in r.failed]
    if failed:
        shown = "; ".join(failed[:5]) + (f"; ... ({len(failed)} in all)" if len(failed) > 5 else "")
        return _err(f"{len(failed)} run(s) failed, the suite is incomplete: {shown}")

    if args.update_baseline:
        write_baseline(args.baseline, baseline, loaded.suite, results, prov)
        if args.report:
            write_report(args.report, None, loaded.suite, results, prov, quick=args.quick)
        print(
            f"baseline {args.baseline} updated: {len(results)} case(s) from commit "
            f"{str(prov.get('commit'))[:12]} (fleetsafe {prov.get('fleetsafe')}, SUMO "
            f"{prov.get('sumo')})"
        )
        return EXIT_OK

    assert baseline is not None
    outcome = compare(loaded, cases, baseline, results, prov)
    if args.report:
        write_report(args.report, outcome, loaded.suite, results, prov, quick=args.quick)
    history = args.history or (args.report / "history.jsonl" if args.report else None)
    if history is not None and args.results is None:  # re-judged results are not a new night
        append_history(
            history, history_record(outcome, results, prov, suite=loaded.suite, quick=args.quick)
        )
    _print_outcome(outcome)
    if args.report:
        what = "history" if args.results is None else "no history: re-judged results"
        print(f"report in {args.report} (summary.md, junit.xml, PNGs, {what})", file=sys.stderr)
    return outcome.exit_code


def _grid(spec: dict[str, Any]) -> list[Any]:
    from service.campaign import CampaignSpec, expand

    return expand(CampaignSpec.model_validate(spec))


def _execute(
    args: argparse.Namespace, loaded: LoadedSuite, cases: list[Case], n_runs: int
) -> tuple[list[CaseResult], dict[str, Any]]:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        disable=not sys.stderr.isatty(),
        transient=True,
    ) as bar:
        task = bar.add_task(f"regress {loaded.suite.name}", total=n_runs)

        def show(done: int, total: int) -> None:
            bar.update(task, total=total, completed=done)

        if args.url:
            key = args.key or os.environ.get("FLEETSAFE_API_KEY")
            results, health = run_remote(loaded, cases, url=args.url, key=key, progress=show)
            return results, provenance(executor=f"service {args.url}", service=health)
        producers: dict[str, dict[str, Any]] = {}
        results = run_local(
            loaded, cases, workers=args.workers, dask=args.dask, data_dir=args.data,
            progress=show, producers=producers,
        )  # fmt: skip
        if not args.dask:
            return results, provenance(executor="local")
        prov = provenance(executor=f"dask {args.dask}", workers=producers)
        if not producers:
            print("note: the Dask workers did not report their versions; the results record "
                  "this process's", file=sys.stderr)  # fmt: skip
        else:
            from service.versions import code_versions

            here = code_versions()
            other = [k for k in PRODUCER_KEYS if prov[k] != here.get(k)]
            if other:
                print(f"note: the Dask workers run other {', '.join(other)} than this process; "
                      "the results record the workers'", file=sys.stderr)  # fmt: skip
        return results, prov


def _print_outcome(outcome: Outcome) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=None if sys.stdout.isatty() else 160)
    for comp in outcome.comparisons:
        t = Table(title=f"{comp.name}", title_justify="left")
        for col in ("group", "metric", "baseline", "current", "verdict"):
            t.add_column(col)
        for m in comp.metrics:
            style = {"regressed": "bold red", "missing": "bold red", "improved": "green",
                     "new": "yellow"}.get(m.verdict, "")  # fmt: skip
            t.add_row(m.group, m.metric, _fmt(m.baseline), _fmt(m.current), m.verdict, style=style)
        console.print(t)
        if comp.exact:
            console.print(f"exact check: {len(comp.exact)} value(s) differ from the baseline")
            for d in comp.exact[:20]:
                console.print(f"  {d.group} {d.metric}: {_fmt(d.baseline)} -> {_fmt(d.current)}")
        else:
            console.print("exact check: identical to the baseline")
        for g in comp.missing_groups:
            console.print(f"[bold red]missing group {g} (no finished runs)[/]")
        for m in comp.missing:
            console.print(f"[bold red]missing {m.group} {m.metric}: {m.test}[/]")
    verdict = "REGRESSED" if outcome.regressed else "OK"
    if outcome.nondeterministic:
        verdict += " (results differ although code, SUMO and assist settings are the baseline's)"
    console.print(f"[bold]{verdict}[/]")
