"""The `fleetsafe` command line."""

from __future__ import annotations

import argparse
import gc
import importlib
import json
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from assist.constants import DEFAULT_CAP_MPS2, DEFAULT_DELAY_S
from service.cores import usable_cores

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_DATA_DIR = 73
"""The data directory cannot be used (read-only, disk full, not a directory)."""


def _float_in(name: str, low: float, high: float, *, low_open: bool = False):  # type: ignore[no-untyped-def]
    """An argparse type accepting floats in [low, high] (or (low, high]) with a clear error."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        ok = (value > low if low_open else value >= low) and value <= high
        if not ok:
            bracket = "(" if low_open else "["
            raise argparse.ArgumentTypeError(
                f"{name} must be in {bracket}{low:g}, {high:g}], got {value:g}"
            )
        return value

    return parse


def _int_in(name: str, low: int, high: int):  # type: ignore[no-untyped-def]
    """An argparse type accepting integers in [low, high] with a clear error."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{name} must be in [{low}, {high}], got {value}")
        return value

    return parse


def _cmd_threat(args: argparse.Namespace) -> int:
    from assist.threat import ThreatParams
    from service.threat_io import InputError, run_threat

    params = ThreatParams(
        delay_brake_s=args.delay_brake, delay_steer_s=args.delay_steer, cap_mps2=args.cap
    )
    from service.paths import unwritable_file

    problem = unwritable_file(args.output)
    if problem:  # before the input is read: a long read must not end in a traceback
        print(f"fleetsafe threat: error: --output {args.output}: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    start = time.perf_counter()
    try:
        n = run_threat(args.input, args.output, params=params, default_mu=args.mu)
    except InputError as exc:
        print(f"fleetsafe threat: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    elapsed = time.perf_counter() - start
    print(
        f"wrote {n} rows to {args.output} in {elapsed:.2f} s "
        f"({n / max(elapsed, 1e-9):,.0f} rows/s)",
        file=sys.stderr,
    )
    return EXIT_OK


def _not_a_folder(command: str, flag: str, path: Path | None) -> bool:
    """Print an error and say True when ``path`` exists and is not a folder, or cannot be
    made one (`service.paths.unusable_folder`): checked before any work, since a run must
    not end in a traceback after its simulation."""
    from service.paths import unusable_folder

    why = None if path is None else unusable_folder(path)
    if why:
        print(f"fleetsafe {command}: error: {flag} {path}: {why}", file=sys.stderr)
        return True
    return False


def _cmd_paper_numerical(args: argparse.Namespace) -> int:
    if _not_a_folder("paper numerical", "--out", args.out):
        return EXIT_BAD_INPUT
    from assist.avoidance import ActivationIndex, AvoidanceParams
    from service.plots import numerical_study_figure
    from service.studies.numerical import NumericalStudy, VehicleModel, run_numerical_study

    factor = args.activation_factor
    if factor is None:
        factor = 1.0 if args.activation == "dca" else 0.95
    study = NumericalStudy(
        dt_s=args.dt,
        vehicle_model=VehicleModel(args.vehicle_model),
        avoidance=AvoidanceParams(
            activation_index=ActivationIndex(args.activation), activation_factor=factor
        ),
    )
    result = run_numerical_study(study)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    result.timeseries.to_csv(out / "timeseries.csv", index=False, float_format="%.6g")
    numerical_study_figure(result.timeseries, result.summary, out / "figure.png")
    (out / "summary.json").write_text(json.dumps(result.summary, indent=2) + "\n")
    if args.json:
        from service.run_output import jsonable_summary

        print(json.dumps(jsonable_summary(result.summary), indent=2))
    else:
        _print_summary(result.summary, out)
    return EXIT_OK


def _print_summary(summary: dict[str, object], out: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="Numerical study (two vehicles, automatic avoidance)")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for key, value in summary.items():
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        table.add_row(key, shown)
    console = Console()
    console.print(table)
    console.print(f"wrote {out / 'timeseries.csv'}, {out / 'figure.png'}, {out / 'summary.json'}")


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from service.scenario import list_scenarios

    scenarios = list_scenarios()
    if args.json:
        print(
            json.dumps(
                [
                    {"name": s.name, "network": s.network, "description": s.description}
                    for s in scenarios
                ],
                indent=2,
            )
        )
        return EXIT_OK
    table = Table(title="Built-in scenarios (fleetsafe run NAME)")
    for col in ("name", "network", "description"):
        table.add_column(col)
    for s in scenarios:
        table.add_row(s.name, s.network, s.description)
    Console().print(table)
    return EXIT_OK


def _cmd_run(args: argparse.Namespace) -> int:
    if _not_a_folder("run", "--out", args.out):
        return EXIT_BAD_INPUT
    from service.assist_config import run_config_overrides
    from service.scenario import ScenarioError, load_scenario, with_overrides
    from service.sumo_adapter import SumoError
    from service.traffic import RunConfig, run

    try:
        scenario = with_overrides(load_scenario(args.scenario), duration_s=args.duration)
        pattern = None
        if scenario.pair_study is not None:
            names = [p.name for p in scenario.pair_study.patterns]
            wanted = args.pattern or names[0]
            if wanted not in names:
                raise ScenarioError(f"--pattern must be one of {', '.join(names)}; got {wanted!r}")
            pattern = scenario.pair_study.patterns[names.index(wanted)]
        d = scenario.defaults
        mu = args.mu if args.mu is not None else (pattern.mu if pattern and pattern.mu else d.mu)
        cfg = RunConfig(
            scenario=scenario,
            penetration_rate=args.penetration
            if args.penetration is not None
            else d.penetration_rate,
            mu=mu,
            variant=args.variant or d.variant,
            seed=args.seed if args.seed is not None else d.seed,
            pattern=pattern,
            gui=args.gui,
            **run_config_overrides(),  # FLEETSAFE_ASSIST_*, as every run of a campaign
        )
    except (ScenarioError, ValueError) as exc:  # AssistSettingsError is a ValueError
        print(f"fleetsafe run: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    from service.telemetry import endpoint_owner, open_run_telemetry

    hub = endpoint_owner()
    run_id = f"{scenario.name}/p{cfg.penetration_rate:g}/mu{cfg.mu:g}/{cfg.variant}/s{cfg.seed}"
    tel = open_run_telemetry(campaign="local", run=run_id)
    try:
        result = run(cfg, tel)
    except SumoError as exc:
        print(f"fleetsafe run: SUMO error: {exc}", file=sys.stderr)
        return 1
    finally:
        tel.close()
        hub.close()
    if args.out is not None:
        from service.run_output import write_run

        write_run(result, args.out)
    if args.json:
        from service.run_output import jsonable_summary

        print(json.dumps(jsonable_summary(result.summary), indent=2))
    else:
        _print_table("Run summary", [result.summary], transpose=True)
        if args.out is not None:
            print(f"wrote events, collisions and summary to {args.out}", file=sys.stderr)
    return EXIT_OK


def _cmd_paper_sim(args: argparse.Namespace) -> int:
    from service.scenario import ScenarioError
    from service.studies.simulator import study1, study2

    study = study1 if args.study == "ds1" else study2

    def note(text: str) -> None:
        if not args.json:
            print(f"running {text} ...", file=sys.stderr)

    try:
        rows = study(drivers=args.drivers, seed=args.seed, step_length_s=args.step, on_run=note)
    except (ScenarioError, ValueError) as exc:
        print(f"fleetsafe paper {args.study}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        _print_table(f"Simulator study {args.study[-1]} in SUMO", rows)
    return EXIT_OK


def _cmd_paper_fit_drivers(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from service.scenario import ScenarioError
    from service.studies.calibration import (
        REPORT_STUDY1_COLLISIONS,
        REPORT_STUDY1_DRIVERS,
        CalibrationError,
        fit_reaction_times,
        outcome_grid,
    )
    from service.studies.simulator import study1

    progress = Progress(
        "{task.description}", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
        console=Console(stderr=True), disable=args.json,
    )  # fmt: skip
    try:
        with progress:
            task = progress.add_task("study 1, one reaction time a run", total=None)
            grid = outcome_grid(
                drivers=args.drivers,
                seed=args.seed,
                step_length_s=args.step,
                workers=args.workers or usable_cores(),
                on_run=lambda done, total: progress.update(task, completed=done, total=total),
            )
        fit = fit_reaction_times(grid)
        check: dict[str, int] = {}
        if args.check:
            if not args.json:
                print(f"checking: study 1 with the fit, {args.check} drivers ...", file=sys.stderr)
            rows = study1(
                drivers=args.check,
                seed=args.seed + 1,  # other drivers than the fit's
                step_length_s=args.step,
                variants=("off",),
                population={
                    "reaction_time_median_s": fit.median_s,
                    "reaction_time_log_sd": fit.log_sd,
                    "practice_factor_per_trial": fit.practice_factor,
                },
            )
            check = {r["pattern"]: int(r["collisions"]) for r in rows}
    except CalibrationError as exc:
        print(f"fleetsafe paper fit-drivers: the model cannot be fitted: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except (ScenarioError, ValueError) as exc:
        print(f"fleetsafe paper fit-drivers: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    n = REPORT_STUDY1_DRIVERS
    patterns: list[dict[str, object]] = [
        {
            "pattern": name,
            "report": REPORT_STUDY1_COLLISIONS[name],
            "fit": n * fit.predicted[name],
            **({"check": n * check[name] / args.check} if check else {}),
        }
        for name in fit.predicted
    ]
    out = {
        "step_length_s": grid.step_length_s,
        "drivers": grid.drivers,
        "seed": grid.seed,
        "reaction_time_median_s": fit.median_s,
        "reaction_time_log_sd": fit.log_sd,
        "practice_factor_per_trial": fit.practice_factor,
        "deviance": fit.deviance,
        "patterns": patterns,
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return EXIT_OK
    _print_table(
        f"Reaction-time fit to study 1 ({grid.drivers} drivers, step {grid.step_length_s:g} s)",
        [
            {
                "median [s]": fit.median_s,
                "log-sd": fit.log_sd,
                "practice factor": fit.practice_factor,
                "deviance (descriptive)": fit.deviance,
            }
        ],
        transpose=True,
    )
    _print_table(
        f"Collisions of {n} without the system"
        + (f" (check: {args.check} other drivers, scaled to {n})" if check else ""),
        patterns,
    )
    return EXIT_OK


def _add_step_argument(parser: argparse.ArgumentParser) -> None:
    """``--step``: the SUMO step length of a study's runs."""
    parser.add_argument(
        "--step",
        type=_float_in("--step", 0.01, 1.0),
        default=None,
        help="SUMO step length [s] (default: the scenario's, 0.1)",
    )


def _print_table(title: str, rows: list[dict[str, object]], *, transpose: bool = False) -> None:
    from rich.console import Console
    from rich.table import Table

    def fmt(v: object) -> str:
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    table = Table(title=title)
    if transpose:
        table.add_column("quantity")
        table.add_column("value", justify="right")
        for k, v in rows[0].items():
            table.add_row(k, fmt(v))
    else:
        for k in rows[0]:
            table.add_column(k, justify="right")
        for r in rows:
            table.add_row(*(fmt(v) for v in r.values()))
    Console(width=None if sys.stdout.isatty() else 200).print(table)


END_MODULES = (
    "service.stats",
    "service.plots",
    "matplotlib.figure",
    "matplotlib.backends.backend_agg",
)
"""What `campaign run` needs once its runs are done (statistics: statsmodels and scipy.stats;
the figure: matplotlib): ~2-3 s of imports, made ahead by `EndPreload`."""


class EndPreload:
    """Imports `END_MODULES` on a thread of their own while the runs execute, on a core that
    they leave idle, so that the statistics and the figure at the end wait for little: as soon
    as a run has started where this machine has more cores than local workers (or the runs
    execute on a Dask cluster: ``workers`` None), else once no run is queued and fewer than
    ``workers`` run (the last runs of the campaign). The first run starts sooner too: these
    imports used to come before it."""

    def __init__(
        self,
        workers: int | None,
        *,
        cores: int | None = None,
        modules: tuple[str, ...] = END_MODULES,
    ) -> None:
        if cores is None:  # the cores this process may keep busy (affinity, cgroup quota)
            cores = usable_cores()
        self.modules = modules
        self._spare_core = workers is None or cores > workers
        self._workers = workers
        self._thread: threading.Thread | None = None

    @property
    def started(self) -> bool:
        return self._thread is not None

    def update(self, counts: dict[str, int]) -> None:
        """Start the imports if a core is idle now (``counts``: the campaign's run counts)."""
        if self._thread is not None:
            return
        if self._spare_core:
            idle = counts.get("running", 0) + counts.get("done", 0) + counts.get("failed", 0) > 0
        else:
            assert self._workers is not None
            idle = counts.get("queued", 0) == 0 and counts.get("running", 0) < self._workers
        if idle:
            self._thread = threading.Thread(target=self._run, name="fleetsafe-preload", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        for name in self.modules:
            try:
                importlib.import_module(name)
            except Exception:  # the command imports it again where it needs it, and says why
                return

    def join(self) -> None:
        """Wait for the imports that have started (none started: nothing to wait for)."""
        if self._thread is not None:
            self._thread.join()


def _dask_asked(args: argparse.Namespace) -> str | None:
    """The Dask scheduler the options of `campaign run` and `serve` ask for: ``--dask`` (empty:
    the local pool), else "" (the local pool) where ``--workers`` is given, else None
    (FLEETSAFE_DASK_ADDRESS decides)."""
    if args.dask is not None:
        return str(args.dask)
    return "" if args.workers else None


def _cmd_campaign_run(args: argparse.Namespace) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from service.campaign import (
        CampaignError,
        DaskExecutor,
        LocalExecutor,
        expand,
        load_campaign_file,
    )
    from service.runner import CampaignRunner, submit_campaign
    from service.settings import SettingsError, check_dask_address, load_settings
    from service.store import Store, StoreError

    try:
        settings = load_settings()  # FLEETSAFE_MAX_RUNS, _MAX_ATTEMPTS, _DATA_DIR, _WORKERS, ...
        spec = load_campaign_file(args.spec, max_runs=settings.max_runs)
        max_attempts = settings.max_attempts
        data: Path = args.data or settings.data_dir
        workers: int = args.workers or settings.workers
        asked = _dask_asked(args)
        dask: str | None = settings.dask_address if asked is None else asked.strip()
        dask_from = "FLEETSAFE_DASK_ADDRESS" if asked is None else "--dask"
        if args.dask and dask:
            try:
                dask = check_dask_address(dask)
            except ValueError as exc:
                raise ValueError(f"--dask: {exc}") from None
        if _not_a_folder("campaign run", "--out", args.out):
            return EXIT_BAD_INPUT
    except (CampaignError, SettingsError, ValueError) as exc:
        print(f"fleetsafe campaign run: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        store = Store(data)
    except StoreError as exc:
        print(f"fleetsafe campaign run: error: {exc}", file=sys.stderr)
        return EXIT_DATA_DIR
    from service.telemetry import Hub, NullHub, endpoint_owner

    if dask:
        try:
            executor: DaskExecutor | LocalExecutor = DaskExecutor(dask)
        except Exception as exc:  # an address of the right form where no scheduler answers
            store.close()
            print(f"fleetsafe campaign run: error: {dask_from} {dask}: cannot reach the Dask "
                  f"scheduler: {exc}", file=sys.stderr)  # fmt: skip
            return EXIT_BAD_INPUT
    else:
        executor = LocalExecutor(workers)
    hub: Hub | NullHub | None = None
    runner: CampaignRunner | None = None
    preload = EndPreload(None if dask else workers)
    try:  # whatever fails from here on, the prestarted run processes end with the executor
        executor.prestart(len(expand(spec)))  # warm while the campaign is set up
        hub = owner = endpoint_owner()  # the Zenoh endpoint; workers publish through it
        cid = submit_campaign(store, spec)
        runner = CampaignRunner(
            store=store,
            executor=executor,
            max_attempts=max_attempts,
            on_progress=owner.progress,
            campaigns=[cid],  # other campaigns queued in this store are not this command's
        )
        runner.start()
        with Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            disable=args.json or not sys.stderr.isatty(),
            transient=True,
        ) as bar:
            task = bar.add_task(f"campaign {spec.name}", total=None)

            def show(c: dict[str, object]) -> None:
                counts = c["counts"]
                assert isinstance(counts, dict)
                bar.update(task, total=counts["total"], completed=counts["done"] + counts["failed"])
                preload.update(counts)

            record = runner.wait(cid, progress=show)
    finally:
        if runner is not None:
            runner.stop()
        executor.shutdown()
        if hub is not None:
            hub.close()
    preload.join()
    from service.stats import campaign_statistics, results_json

    try:
        table = campaign_statistics(store.campaign_run_table(cid), store.campaign_event_table(cid))
    finally:
        store.close()  # its WAL checkpointed now, not left to the exit
    out: Path = args.out or Path("out") / "campaigns" / cid
    out.mkdir(parents=True, exist_ok=True)
    payload = results_json(record, table)
    (out / "results.json").write_text(json.dumps(payload, indent=2) + "\n")
    table.to_csv(out / "results.csv", index=False)
    table.to_parquet(out / "results.parquet", index=False)
    if len(table):
        from service.plots import campaign_figure

        campaign_figure(table, out / "collision_rate.png", title=f"{spec.name}: {spec.scenario}")
    failed = record["counts"]["failed"]
    if args.json:
        print(json.dumps(payload, indent=2))
    else:
        cols = ["variant", "mu", "penetration_rate", "runs", "hazards", "collisions",
                "collision_rate", "collision_rate_ci_low", "collision_rate_ci_high",
                "auto_activations_per_hazard", "utilisation_mean", "utilisation_p95"]  # fmt: skip
        rows = table[[c for c in cols if c in table.columns]].to_dict(orient="records")
        if rows:
            _print_table(f"Campaign {spec.name} ({cid})", rows)
        print(f"results in {out} (results.json/csv/parquet, collision_rate.png)", file=sys.stderr)
        if failed:
            print(f"{failed} run(s) failed; see the store in {data}", file=sys.stderr)
    if record["status"] == "failed":  # every run failed: nothing to show for it
        print(f"campaign {cid}: every run failed", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _cannot_listen(host: str, port: int) -> str | None:
    """Why the server could not listen on (host, port): a name that does not resolve, an
    address of no interface of this machine, a port in use; None if a socket binds there."""
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        return f"not a host name or address this machine can resolve ({exc.strerror})"
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds
        try:
            s.bind(addr)
        except OSError as exc:
            return f"cannot listen there: {exc.strerror}"
    return None


def _cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from api.app import EXIT_DATA_DIR, StartupError, create_app
    from service.settings import SettingsError, load_settings

    try:
        settings = load_settings(
            data_dir=args.data, workers=args.workers, dask_address=_dask_asked(args)
        )
    except SettingsError as exc:
        print(f"fleetsafe serve: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    why = _cannot_listen(args.host, args.port)
    if why:  # before the workers and the store start
        print(f"fleetsafe serve: error: --host {args.host} --port {args.port}: {why}",
              file=sys.stderr)  # fmt: skip
        return EXIT_BAD_INPUT
    try:
        app = create_app(settings)
    except StartupError as exc:
        print(f"fleetsafe serve: error: {exc}", file=sys.stderr)
        return EXIT_DATA_DIR
    # logging is configured by create_app (FLEETSAFE_LOG_FORMAT): uvicorn must not redo it
    uvicorn.run(app, host=args.host, port=args.port, log_config=None)
    return EXIT_OK


def _keys_dir(args: argparse.Namespace) -> tuple[Path, list[str]]:
    from service.settings import load_settings

    settings = load_settings(data_dir=args.data)
    return Path(settings.data_dir), settings.key_list()


def _cmd_keys(args: argparse.Namespace) -> int:
    from service.keys import KeysError, KeyStore
    from service.settings import SettingsError

    try:
        data, env = _keys_dir(args)
        keys = KeyStore(data, env)
        if args.keys_command == "create":
            key, rec = keys.create(scope=args.scope, name=args.name)
            if args.json:
                print(json.dumps({**rec.public(), "key": key}))
            else:
                print(key)
                print(
                    f"key {rec.id} ({rec.scope}{', ' + rec.name if rec.name else ''}) created in "
                    f"{keys.path}; the key is shown only now",
                    file=sys.stderr,
                )
        elif args.keys_command == "list":
            rows = [r.public() for r in keys.records()]
            if args.json:
                print(json.dumps(rows, indent=2))
            elif rows:
                _print_table(f"API keys ({keys.path})", rows)
            else:
                print(f"no API keys in {keys.path} or FLEETSAFE_API_KEYS", file=sys.stderr)
        else:
            rec = keys.revoke(args.id)
            if args.json:
                print(json.dumps(rec.public()))
            print(f"key {rec.id} revoked at {rec.revoked_at}", file=sys.stderr)
    except (KeysError, SettingsError) as exc:
        print(f"fleetsafe keys: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(
            f"fleetsafe keys: error: cannot write the keys in {args.data or 'the data folder'} "
            f"({exc.strerror or exc}): use a writable FLEETSAFE_DATA_DIR / --data",
            file=sys.stderr,
        )
        return EXIT_DATA_DIR
    return EXIT_OK


def _client_call(
    args: argparse.Namespace, method: str, path: str, *, allow: tuple[int, ...] = (), **kw: object
) -> object:
    """One HTTP call to a running service; prints problem details and exits 2 on 4xx (but for
    the statuses in ``allow``, returned to the caller)."""

    import httpx

    headers = {}
    key = args.key or os.environ.get("FLEETSAFE_API_KEY")
    if key:
        headers["Authorization"] = f"Bearer {key}"
    try:
        r = httpx.request(method, args.url.rstrip("/") + path, headers=headers, timeout=60, **kw)  # type: ignore[arg-type]
    except httpx.HTTPError as exc:
        raise SystemExit(f"fleetsafe campaign: cannot reach {args.url}: {exc}") from None
    if r.status_code >= 400 and r.status_code not in allow:
        try:
            detail = r.json().get("detail", r.text)
        except ValueError:
            detail = r.text
        print(f"fleetsafe campaign: {r.status_code}: {detail}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT if r.status_code < 500 else 1)
    return r


def _cmd_campaign_submit(args: argparse.Namespace) -> int:
    import tomllib

    try:
        body = tomllib.loads(args.spec.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        print(f"fleetsafe campaign submit: error: {args.spec}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    r = _client_call(args, "POST", "/campaigns", json=body)
    print(r.json()["id"])  # type: ignore[attr-defined]
    return EXIT_OK


def _cmd_campaign_status(args: argparse.Namespace) -> int:
    r = _client_call(args, "GET", f"/campaigns/{args.id}")
    print(json.dumps(r.json(), indent=2))  # type: ignore[attr-defined]
    return EXIT_OK


def _cmd_campaign_results(args: argparse.Namespace) -> int:
    r = _client_call(args, "GET", f"/campaigns/{args.id}/results", params={"format": args.format})
    if args.format == "parquet":
        sys.stdout.buffer.write(r.content)  # type: ignore[attr-defined]
    else:
        sys.stdout.write(r.text)  # type: ignore[attr-defined]
    return EXIT_OK


def _cmd_campaign_cancel(args: argparse.Namespace) -> int:
    r = _client_call(args, "POST", f"/campaigns/{args.id}/cancel", allow=(409,))
    if r.status_code == 409:  # type: ignore[attr-defined]  # done or failed already
        status = _client_call(args, "GET", f"/campaigns/{args.id}").json()["status"]  # type: ignore[attr-defined]
        print(f"fleetsafe campaign cancel: campaign {args.id} is {status}: nothing to cancel",
              file=sys.stderr)  # fmt: skip
        print(status)
        return EXIT_OK
    print(r.json()["status"])  # type: ignore[attr-defined]
    return EXIT_OK


def _cmd_watch(args: argparse.Namespace) -> int:
    from service.watch import watch

    return watch(args.keyexpr, connect=args.connect, as_json=args.json, seconds=args.seconds)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the `fleetsafe` command."""
    parser = argparse.ArgumentParser(
        prog="fleetsafe",
        description=(
            "Traffic-level safety evaluation of a collision-avoidance assist: threat indices "
            "(DCA/ODCA/PDCA, LACA), automatic brake-and-steer avoidance and haptic guidance. "
            "Units are SI; lateral is left positive (see README)."
        ),
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    threat = sub.add_parser(
        "threat",
        help="batch threat indices on recorded (ego, leader) pairs from a CSV file",
        description=(
            "Read one row per (ego, leader) state with columns xr, yr, vf, vp, af, ap, vry, ary, "
            "apy, wf, wp (SI units; xr = x_ego_front - x_leader_rear < 0 while following; "
            "relative quantities are ego minus leader; left positive) and optional mu, and write "
            "the same rows with dca, odca, pdca, laca_right, laca_left, ttc, thw, "
            "brake_insufficient and steer_feasible added. Infinite values are written as inf. "
            "Bad input exits with code 2, naming the row and column, and writes nothing."
        ),
    )
    threat.add_argument("--input", required=True, type=Path, help="input CSV of pairs")
    threat.add_argument("--output", required=True, type=Path, help="output CSV")
    threat.add_argument(
        "--delay-brake",
        type=_float_in("--delay-brake", 0.0, 5.0),
        default=DEFAULT_DELAY_S,
        help="braking delay T_D,a used by DCA/ODCA/PDCA [s] (default %(default)s)",
    )
    threat.add_argument(
        "--delay-steer",
        type=_float_in("--delay-steer", 0.0, 5.0),
        default=DEFAULT_DELAY_S,
        help="steering delay T_L,a used by LACA [s] (default %(default)s)",
    )
    threat.add_argument(
        "--cap",
        type=_float_in("--cap", 0.0, 100.0, low_open=True),
        default=DEFAULT_CAP_MPS2,
        help="cap on reported DCA and |LACA| [m/s^2] (default %(default)s)",
    )
    threat.add_argument(
        "--mu",
        type=_float_in("--mu", 0.0, 1.2, low_open=True),
        default=0.8,
        help="road friction for rows without a mu column, in (0, 1.2] (default %(default)s)",
    )
    threat.set_defaults(func=_cmd_threat)

    paper = sub.add_parser("paper", help="reproduce the report's studies")
    paper_sub = paper.add_subparsers(dest="study", required=True, metavar="STUDY")
    num = paper_sub.add_parser(
        "numerical",
        help="the report's two-vehicle numerical study (no SUMO)",
        description=(
            "Two vehicles, no traffic: the leader brakes at 0.2 G then 0.6 G, the ego's driver "
            "brakes at 0.5 G too late; the automatic avoidance steers around. Writes "
            "DIR/timeseries.csv, DIR/figure.png and DIR/summary.json and prints the summary."
        ),
    )
    num.add_argument("--out", type=Path, default=Path("out/numerical"), help="output folder")
    num.add_argument(
        "--vehicle-model",
        choices=["bicycle", "point-mass"],
        default="bicycle",
        help="ego vehicle model (default %(default)s)",
    )
    num.add_argument(
        "--activation",
        choices=["dca", "odca"],
        default="dca",
        help="activation index: dca (> mu g, the numerical study) or odca (> 0.95 mu g, "
        "the experiments); default %(default)s",
    )
    num.add_argument(
        "--activation-factor",
        type=_float_in("--activation-factor", 0.1, 2.0),
        default=None,
        help="activation level as a fraction of mu g (default: 1.0 for dca, 0.95 for odca)",
    )
    num.add_argument(
        "--dt",
        type=_float_in("--dt", 0.0005, 0.1),
        default=0.01,
        help="control step [s], in [0.0005, 0.1] (default %(default)s)",
    )
    num.add_argument("--json", action="store_true", help="print the summary as JSON")
    num.set_defaults(func=_cmd_paper_numerical)
    for name, what in (
        ("ds1", "study 1: leader braking patterns P1-P4, without and with automatic avoidance"),
        ("ds2", "study 2: hard braking while weaving, mu 0.6/0.8, off / system A / system B"),
    ):
        sim = paper_sub.add_parser(
            name,
            help=f"the report's driving-simulator {what} (SUMO)",
            description=(
                f"Run the report's driving-simulator {what}, in SUMO, for every condition and "
                "print one row per condition: collisions, activations, and means over drivers "
                "of each driver's maximum or mean deceleration, lateral acceleration, "
                "utilisation, ODCA and |LACA|."
            ),
        )
        sim.add_argument(
            "--drivers",
            type=_int_in("--drivers", 1, 1000),
            default=None,
            help="number of drivers (default: the scenario's, 24 as in the report)",
        )
        sim.add_argument("--seed", type=_int_in("--seed", 0, 2**31 - 1), default=1)
        _add_step_argument(sim)
        sim.add_argument("--json", action="store_true", help="print the rows as JSON")
        sim.set_defaults(func=_cmd_paper_sim, study=name)

    fit = paper_sub.add_parser(
        "fit-drivers",
        help="fit the driver model's reaction times to study 1's collisions (SUMO)",
        description=(
            "Fit the human driver model's reaction time (log-normal median and log-sd, and the "
            "practice factor per earlier trial) to the report's study 1 counts without the "
            "system (10, 1, 19, 13 of 24). Study 1 runs in SUMO once per reaction-time cell of "
            "the step grid with every driver given that reaction time (the other traits as the "
            "population's), and the fit maximises the binomial likelihood of the counts. Then "
            "study 1 runs with the fitted population and other drivers as a check. The fitted "
            "values are what assist.driver.DriverPopulation ships (rounded). Exits 2 on bad "
            "arguments, 1 when the model cannot be fitted (the grid does not cover its range)."
        ),
    )
    fit.add_argument(
        "--drivers",
        type=_int_in("--drivers", 1, 1000),
        default=240,
        help="drivers a pattern in each run of the fit, in [1, 1000] (default %(default)s)",
    )
    fit.add_argument(
        "--check",
        type=_int_in("--check", 0, 1000),
        default=240,
        help="drivers a pattern in the check with the fitted population; 0: no check "
        "(default %(default)s)",
    )
    fit.add_argument(
        "--seed",
        type=_int_in("--seed", 0, 2**31 - 2),
        default=1,
        help="seed of the fit's drivers, in [0, 2^31 - 2]; the check uses SEED + 1 (default "
        "%(default)s)",
    )
    _add_step_argument(fit)
    fit.add_argument(
        "--workers",
        type=_int_in("--workers", 1, 256),
        default=None,
        help="processes running the fit's study 1 runs at once, in [1, 256]; the fit is the "
        "same for any number (default: one per core)",
    )
    fit.add_argument("--json", action="store_true", help="print the fit as JSON")
    fit.set_defaults(func=_cmd_paper_fit_drivers)

    scen = sub.add_parser("scenarios", help="list the built-in scenarios")
    scen.add_argument("--json", action="store_true", help="print as JSON")
    scen.set_defaults(func=_cmd_scenarios)

    runp = sub.add_parser(
        "run",
        help="run one SUMO simulation of a scenario with the assist",
        description=(
            "Run one scenario (a built-in name, see `fleetsafe scenarios`, or a path to a TOML "
            "file) at a penetration rate, road friction and assist variant, and print the run "
            "summary. Unset options take the scenario's defaults."
        ),
    )
    runp.add_argument("scenario", help="built-in scenario name or path to a .toml file")
    runp.add_argument(
        "--penetration",
        type=_float_in("--penetration", 0.0, 1.0),
        default=None,
        help="share of equipped vehicles, in [0, 1]",
    )
    runp.add_argument(
        "--mu",
        type=_float_in("--mu", 0.0, 1.2, low_open=True),
        default=None,
        help="road friction coefficient, in (0, 1.2]",
    )
    runp.add_argument(
        "--variant",
        choices=["off", "auto", "guided"],
        default=None,
        help="off: no system; auto: automatic avoidance; guided: haptic guidance + automatic",
    )
    runp.add_argument("--seed", type=_int_in("--seed", 0, 2**31 - 1), default=None)
    runp.add_argument(
        "--duration",
        type=_float_in("--duration", 0.0, 86400.0, low_open=True),
        default=None,
        help="simulated time [s], in (0, 86400]",
    )
    runp.add_argument("--pattern", default=None, help="pair studies: the braking pattern to run")
    runp.add_argument("--out", type=Path, default=None, help="write events/collisions/summary here")
    runp.add_argument("--json", action="store_true", help="print the summary as JSON")
    runp.add_argument("--gui", action="store_true", help="show the run in sumo-gui (via TraCI)")
    runp.set_defaults(func=_cmd_run)

    camp = sub.add_parser("campaign", help="campaigns: grids of runs with statistics")
    camp_sub = camp.add_subparsers(dest="campaign_command", required=True, metavar="ACTION")
    crun = camp_sub.add_parser(
        "run",
        help="run a campaign in-process (no server) and print its statistics",
        description=(
            "Run a campaign spec (TOML: name, scenario, penetration_rates, mu, variants, seeds, "
            "optional duration_s and hazard_rate_per_veh_h) through the same store and "
            "dispatcher as the service, with a progress bar; print the statistics table and "
            "write results.json/csv/parquet and collision_rate.png. Exit status 0 when the "
            "campaign is done (a run that failed is reported, with the count), 1 when every "
            "run failed, 2 for a bad spec or options, 73 for an unusable data folder."
        ),
    )
    crun.add_argument("spec", type=Path, help="campaign spec (.toml)")
    crun.add_argument(
        "--data",
        type=Path,
        default=None,
        help="data folder (default: FLEETSAFE_DATA_DIR, else fleetsafe-data)",
    )
    where = crun.add_mutually_exclusive_group()  # a Dask cluster brings its own workers
    where.add_argument(
        "--workers",
        type=_int_in("--workers", 1, 256),
        default=None,
        help="local worker processes (default: FLEETSAFE_WORKERS, else one per core)",
    )
    where.add_argument(
        "--dask",
        default=None,
        metavar="ADDR",
        help="Dask scheduler, tcp://HOST:8786 (default: FLEETSAFE_DASK_ADDRESS where it is set "
        "and --workers is not given; else, or with an empty ADDR, the local pool)",
    )
    crun.add_argument("--out", type=Path, default=None, help="results folder")
    crun.add_argument("--json", action="store_true", help="print the results JSON")
    crun.set_defaults(func=_cmd_campaign_run)
    for name, what, func in (
        ("submit", "submit a campaign spec (.toml) to a running service; prints its id", None),
        ("status", "show a campaign's status and progress", _cmd_campaign_status),
        ("results", "print a campaign's statistics (json, csv or parquet)", _cmd_campaign_results),
        (
            "cancel",
            "cancel a campaign (running runs stop, queued ones never start)",
            _cmd_campaign_cancel,
        ),
    ):
        sp = camp_sub.add_parser(name, help=what, description=what)
        if name == "submit":
            sp.add_argument("spec", type=Path, help="campaign spec (.toml)")
            sp.set_defaults(func=_cmd_campaign_submit)
        else:
            sp.add_argument("id", help="campaign id")
            sp.set_defaults(func=func)
        if name == "results":
            sp.add_argument("--format", choices=["json", "csv", "parquet"], default="json")
        sp.add_argument("--url", default="http://127.0.0.1:8000", help="service address")
        sp.add_argument("--key", default=None, help="API key (or FLEETSAFE_API_KEY)")

    serve = sub.add_parser(
        "serve",
        help="serve the REST API (campaigns over HTTP; OpenAPI at /docs)",
        description=(
            "Serve the REST API with uvicorn. Settings come from FLEETSAFE_* environment "
            "variables (FLEETSAFE_DATA_DIR, FLEETSAFE_API_KEYS, FLEETSAFE_WORKERS, "
            "FLEETSAFE_DASK_ADDRESS, ...); the options here override them."
        ),
    )
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=_int_in("--port", 1, 65535), default=8000)
    serve.add_argument("--data", type=Path, default=None, help="data folder (FLEETSAFE_DATA_DIR)")
    serve.add_argument(
        "--workers", type=_int_in("--workers", 1, 256), default=None, help="local worker processes"
    )
    serve.add_argument(
        "--dask",
        default=None,
        metavar="ADDR",
        help="Dask scheduler address (default: FLEETSAFE_DASK_ADDRESS unless --workers is given)",
    )
    serve.set_defaults(func=_cmd_serve)

    keys = sub.add_parser(
        "keys",
        help="API keys of the service: create, list, revoke (in the data folder)",
        description=(
            "API keys with a scope: read (GET endpoints, where reads need a key), submit (also "
            "submit and cancel campaigns), admin (everything). Only their SHA-256 is stored, in "
            "DATA/api_keys.json; a key is shown once, at creation. A running service sees the "
            "changes at its next request."
        ),
    )
    keys_sub = keys.add_subparsers(dest="keys_command", required=True, metavar="ACTION")
    kc = keys_sub.add_parser("create", help="create a key and print it (only this once)")
    kc.add_argument("--scope", choices=["read", "submit", "admin"], required=True)
    kc.add_argument("--name", default="", help="what the key is for (shown in listings)")
    kl = keys_sub.add_parser("list", help="list the keys (ids, names, scopes; never the keys)")
    kr = keys_sub.add_parser("revoke", help="revoke a key by id (it stops working at once)")
    kr.add_argument("id", help="key id (from `fleetsafe keys list`)")
    for p in (kc, kl, kr):
        p.add_argument("--data", type=Path, default=None, help="data folder (FLEETSAFE_DATA_DIR)")
        p.add_argument("--json", action="store_true", help="print JSON")
        p.set_defaults(func=_cmd_keys)

    w = sub.add_parser(
        "watch",
        help="live view of the telemetry bus (threatened vehicles, events, progress)",
        description=(
            "Subscribe to fleetsafe's Zenoh telemetry and show the most threatened vehicles, "
            "recent run events and campaign progress; --json prints one JSON line per sample. "
            "Key expressions: fleetsafe/<campaign>/<run>/vehicle/<vehicle>/threat, "
            "fleetsafe/<campaign>/<run>/step, fleetsafe/<campaign>/<run>/event/<kind>, "
            "fleetsafe/<campaign>/progress."
        ),
    )
    w.add_argument("keyexpr", nargs="?", default="fleetsafe/**", help="key expression")
    w.add_argument("--connect", default="tcp/127.0.0.1:7447", help="Zenoh endpoint(s)")
    w.add_argument("--json", action="store_true", help="JSON lines instead of the live view")
    w.add_argument(
        "--seconds",
        type=_float_in("--seconds", 0.0, 1e9, low_open=True),
        default=None,
        help="stop after this long (default: until Ctrl-C)",
    )
    w.set_defaults(func=_cmd_watch)

    from service.regress import add_parser as add_regress_parser

    add_regress_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `fleetsafe` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    code: int = args.func(args)
    return code


def entry() -> int:
    """The `fleetsafe` console script (and ``python -m service.cli``): `main`, then every
    object still alive is frozen out of the garbage collector's reach (`gc.freeze`), so the
    interpreter's exit does not walk them. After `campaign run` or `regress` (the statistics'
    statsmodels, scipy and pandas loaded) the exit took ~0.4 s of CPU, ~0.05 s frozen. The
    atexit handlers (the logging's flush, the telemetry's close) run as before; what is left
    unfinalized is an object in a reference cycle still alive at the exit (the commands
    close their files and the store themselves)."""
    code = main()
    gc.freeze()
    return code


if __name__ == "__main__":
    raise SystemExit(entry())
