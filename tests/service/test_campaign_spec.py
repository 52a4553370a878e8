"""Campaign specs as the CLI reads them (TOML) and the API passes them on: what is refused,
with which field and message, and what two spellings of one value give."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.campaign import CampaignError, expand, load_campaign_file, parse_campaign

GOOD = {"name": "c", "scenario": "motorway-hazards", "penetration_rates": [0.0, 0.5],
        "mu": [0.8], "variants": ["off"], "seeds": 2, "duration_s": 65.0}  # fmt: skip


def refused(**changes) -> CampaignError:
    with pytest.raises(CampaignError) as err:
        parse_campaign({**GOOD, **changes})
    return err.value


@pytest.mark.parametrize(
    ("changes", "field", "words"),
    [
        ({"penetration_rates": [0.0, -0.0]}, "penetration_rates", "unique"),
        ({"seeds": True}, "seeds", "a seed count"),
        ({"seeds": 0}, "seeds", "an integer from 1 to 10000"),
        ({"seeds": [2**31]}, "seeds.0", "integers from 0 to 2147483647"),
        ({"mu": [float("nan")]}, "mu.0", "finite number, 0 < mu <= 1.2"),
        ({"duration_s": float("nan")}, "duration_s", "0 < duration_s <= 86400"),
        ({"duration_s": 30.0}, "duration_s", "warmup_s"),
        ({"hazard_rate_per_veh_h": 2000.0}, "hazard_rate_per_veh_h", "<= 1000"),
        ({"mu": ["0.8"]}, "mu.0", "valid number"),
    ],
)
def test_bad_values_name_their_field_and_what_is_accepted(changes, field, words):
    err = refused(**changes)
    assert err.field == field
    assert words in str(err)
    assert "constrained-int" not in str(err) and "seed_list" not in str(err)


def test_minus_zero_is_zero_in_the_grid_and_the_run_keys():
    spec = parse_campaign({**GOOD, "penetration_rates": [-0.0, 0.5], "hazard_rate_per_veh_h": -0.0})
    assert [str(p) for p in spec.penetration_rates] == ["0.0", "0.5"]
    assert str(spec.hazard_rate_per_veh_h) == "0.0"
    assert {r.key().split("/")[1] for r in expand(spec)} == {"p0", "p0.5"}


def test_a_campaign_file_that_is_not_text_or_has_true_seeds_is_refused(tmp_path: Path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b'name = "c"\n\xff\xfe\x00garbage\n')
    with pytest.raises(CampaignError, match="not UTF-8 text"):
        load_campaign_file(binary)
    lax = tmp_path / "lax.toml"
    lax.write_text(
        'name = "c"\nscenario = "motorway-hazards"\npenetration_rates = [0.5]\nmu = [0.8]\n'
        'variants = ["off"]\nseeds = true\n'
    )
    with pytest.raises(CampaignError, match="seeds: Input should be a seed count"):
        load_campaign_file(lax)
    lax.write_text(lax.read_text().replace("seeds = true", "seeds = 3\nduration_s = 65"))
    assert load_campaign_file(lax).seed_list() == [1, 2, 3]  # integers are numbers too


def test_a_run_whose_child_starts_while_the_local_executor_shuts_down_is_killed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The child of a run that starts between `shutdown`'s look at the running children and
    the pool's end would go on: it is killed as it registers."""
    import threading

    import service.campaign as campaign

    started, go_on = threading.Event(), threading.Event()

    class Handle:
        killed = False

        def kill(self) -> None:
            self.killed = True

    handle = Handle()

    def slow_start(spec, *, campaign, on_start):
        started.set()
        go_on.wait(10)
        on_start(handle)  # the child is up only now, after shutdown began
        return {}

    monkeypatch.setattr(campaign, "run_in_child", slow_start)
    monkeypatch.setattr(campaign, "close_idle", lambda: None)
    ex = campaign.LocalExecutor(1)
    fut = ex.submit({"run": 1})
    assert started.wait(10)
    ex.shutdown()
    go_on.set()
    fut.result(10)
    assert handle.killed


def test_campaign_run_takes_its_run_limit_from_the_settings(tmp_path, monkeypatch, capsys):
    # FLEETSAFE_MAX_RUNS bounds `campaign run` as it bounds the API (the file used to be read
    # with the default limit before the settings were loaded): 4 runs over a limit of 3 are
    # refused before anything starts.
    import service.campaign
    from service import cli

    def no_executor(*a, **k):
        raise AssertionError("the campaign was started")

    monkeypatch.setattr(service.campaign, "LocalExecutor", no_executor)
    monkeypatch.setenv("FLEETSAFE_MAX_RUNS", "3")
    spec = tmp_path / "c.toml"
    spec.write_text(
        'name = "c"\nscenario = "motorway-hazards"\npenetration_rates = [0.0, 0.5]\n'
        'mu = [0.8]\nvariants = ["off"]\nseeds = 2\nduration_s = 65.0\n'
    )
    code = cli.main(["campaign", "run", str(spec), "--data", str(tmp_path / "d")])
    err = capsys.readouterr().err
    assert code == cli.EXIT_BAD_INPUT, err
    assert "4 runs" in err and "limit of 3" in err, err
    assert not (tmp_path / "d").exists()  # nothing stored


@pytest.mark.parametrize(
    "argv",
    [
        ["campaign", "run", "c.toml", "--workers", "2", "--dask", "tcp://127.0.0.1:8786"],
        ["regress", "s.toml", "--workers", "2", "--url", "http://127.0.0.1:8000"],
        ["regress", "s.toml", "--workers", "2", "--dask", "tcp://127.0.0.1:8786"],
    ],
)
def test_local_workers_and_a_remote_executor_are_refused_together(argv, capsys):
    # A Dask cluster or a service brings its own workers: --workers would be ignored silently.
    from service import cli

    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    assert exit_.value.code == 2
    assert "not allowed with argument --workers" in capsys.readouterr().err


class _Chosen(RuntimeError):
    """What a stand-in executor raises once the command has picked it."""


@pytest.mark.parametrize(
    ("extra", "chosen"),
    [
        ([], ("dask", "tcp://127.0.0.1:1")),  # FLEETSAFE_DASK_ADDRESS, as the service reads it
        (["--workers", "1"], ("local", 1)),  # asking for local workers keeps the local pool
        (["--dask", ""], ("local", None)),  # an empty address: the local pool, as before
        (["--dask", "tcp://127.0.0.1:2"], ("dask", "tcp://127.0.0.1:2")),  # the option wins
    ],
)
def test_campaign_run_takes_the_dask_address_from_the_settings_unless_told(
    extra, chosen, tmp_path, monkeypatch, capsys
):
    from service import campaign, cli

    picked: list[tuple[str, object]] = []

    def dask(address: str) -> None:
        picked.append(("dask", address))
        raise _Chosen("no scheduler here")

    def local(workers: int) -> None:
        picked.append(("local", workers))
        raise _Chosen("no pool here")

    monkeypatch.setattr(campaign, "DaskExecutor", dask)
    monkeypatch.setattr(campaign, "LocalExecutor", local)
    monkeypatch.setenv("FLEETSAFE_DASK_ADDRESS", "tcp://127.0.0.1:1")
    spec = tmp_path / "c.toml"
    spec.write_text(
        'name = "c"\nscenario = "motorway-hazards"\npenetration_rates = [0.0]\nmu = [0.8]\n'
        'variants = ["off"]\nseeds = 1\nduration_s = 65.0\n'
    )
    monkeypatch.setenv("FLEETSAFE_WORKERS", "3")
    argv = ["campaign", "run", str(spec), "--data", str(tmp_path / "data"), *extra]
    if chosen[0] == "dask":
        assert cli.main(argv) == 2
        where = "--dask" if extra else "FLEETSAFE_DASK_ADDRESS"
        assert f"{where} {chosen[1]}: cannot reach the Dask scheduler" in capsys.readouterr().err
    else:  # a failure of the local pool is its own, not a scheduler's
        with pytest.raises(_Chosen, match="no pool here"):
            cli.main(argv)
    workers = chosen[1] if chosen[1] is not None else 3  # else FLEETSAFE_WORKERS
    assert picked == [chosen if chosen[0] == "dask" else ("local", workers)]


def test_a_malformed_dask_address_is_refused_naming_the_option(tmp_path, capsys):
    from service import cli

    spec = tmp_path / "c.toml"
    spec.write_text(
        'name = "c"\nscenario = "motorway-hazards"\npenetration_rates = [0.0]\nmu = [0.8]\n'
        'variants = ["off"]\nseeds = 1\nduration_s = 65.0\n'
    )
    rc = cli.main(["campaign", "run", str(spec), "--data", str(tmp_path / "d"), "--dask", "foo"])
    assert rc == 2
    assert "error: --dask: 'foo' is not a Dask scheduler address" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()  # refused before the store was opened


@pytest.mark.parametrize(
    ("extra", "address"),
    [([], "tcp://127.0.0.1:1"), (["--workers", "2"], ""), (["--dask", "tcp://h:2"], "tcp://h:2")],
)
def test_serve_takes_workers_and_the_dask_address_as_campaign_run_does(
    extra, address, monkeypatch, capsys
):
    from service import cli, settings

    seen: dict[str, object] = {}

    def load(**overrides: object) -> None:
        seen.update(overrides)
        raise settings.SettingsError("stop here")

    monkeypatch.setattr(settings, "load_settings", load)
    monkeypatch.setenv("FLEETSAFE_DASK_ADDRESS", "tcp://127.0.0.1:1")
    assert cli.main(["serve", *extra]) == 2
    # None: FLEETSAFE_DASK_ADDRESS from the environment; "": the local pool.
    assert seen["dask_address"] == (None if not extra else address)
