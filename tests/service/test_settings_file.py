"""The settings file (FLEETSAFE_CONFIG_FILE): what it takes, and what it refuses with a line
naming the key and what to do instead (nothing in it is ignored in silence)."""

from __future__ import annotations

import pytest

from service.settings import SettingsError, load_settings


def test_the_file_gives_the_services_settings(tmp_path, monkeypatch):
    f = tmp_path / "fleetsafe.toml"
    f.write_text('workers = 3\nmax_runs = 50\nlog_format = "text"\n')
    monkeypatch.setenv("FLEETSAFE_CONFIG_FILE", str(f))
    s = load_settings()
    assert (s.workers, s.max_runs, s.log_format) == (3, 50, "text")


def test_keys_it_does_not_take_stop_the_start_each_named(tmp_path, monkeypatch):
    f = tmp_path / "fleetsafe.toml"
    f.write_text('wokers = 3\nallocator = "system"\nruns_per_process = 5\ntelemetry = "off"\n')
    monkeypatch.setenv("FLEETSAFE_CONFIG_FILE", str(f))
    with pytest.raises(SettingsError) as err:
        load_settings()
    text = str(err.value)
    assert f"FLEETSAFE_CONFIG_FILE={f}: 'wokers' is not a setting (the file takes:" in text
    assert "workers" in text.split("'wokers'")[1]  # the accepted names are listed
    for key in ("allocator", "runs_per_process", "telemetry"):
        assert f"{key!r} is read from the environment only: set FLEETSAFE_{key.upper()}" in text
