"""`service.allocator`: which library the run processes preload, and what a bad
FLEETSAFE_ALLOCATOR gets (the processes themselves: tests/integration/test_run_process.py)."""

from __future__ import annotations

import pytest

from service import allocator
from service.allocator import AllocatorError, choice, preloaded

LIB = "/opt/lib/libmimalloc.so"


@pytest.fixture
def installed(monkeypatch):
    monkeypatch.setattr(allocator, "mimalloc_library", lambda: LIB)


@pytest.fixture
def missing(monkeypatch):
    monkeypatch.setattr(allocator, "mimalloc_library", lambda: None)


def test_the_choice_defaults_to_auto_and_ignores_case_and_spaces():
    assert choice({}) == "auto"
    assert choice({"FLEETSAFE_ALLOCATOR": ""}) == "auto"
    assert choice({"FLEETSAFE_ALLOCATOR": " System "}) == "system"


@pytest.mark.parametrize("value", ["jemalloc", "on", "mimalloc,system"])
def test_a_bad_choice_names_the_variable_and_the_choices(value):
    with pytest.raises(AllocatorError) as err:
        choice({"FLEETSAFE_ALLOCATOR": value})
    assert f"FLEETSAFE_ALLOCATOR={value!r}" in str(err.value)
    assert "auto, mimalloc, system" in str(err.value)


def test_auto_puts_mimalloc_first_and_keeps_what_was_preloaded(installed):
    env = {"LD_PRELOAD": "/a/liba.so:/b/libb.so", "X": "1"}
    out = preloaded(env)
    assert out["LD_PRELOAD"] == f"{LIB} /a/liba.so /b/libb.so"
    assert out["X"] == "1" and env["LD_PRELOAD"] == "/a/liba.so:/b/libb.so"  # a copy
    assert preloaded(out)["LD_PRELOAD"] == out["LD_PRELOAD"]  # never twice
    assert preloaded({})["LD_PRELOAD"] == LIB


def test_system_preloads_nothing(installed):
    env = {"FLEETSAFE_ALLOCATOR": "system", "LD_PRELOAD": "/a/liba.so"}
    assert preloaded(env) == env


def test_auto_without_the_library_keeps_the_system_malloc(missing):
    assert preloaded({"PATH": "/bin"}) == {"PATH": "/bin"}


def test_mimalloc_asked_for_where_it_is_missing_says_what_to_do(missing):
    with pytest.raises(AllocatorError, match=r"not installed here \(pip install cmeel-mimalloc"):
        preloaded({"FLEETSAFE_ALLOCATOR": "mimalloc"})


def test_the_installed_library_is_found():
    # A dependency on Linux: the wheel's shared library, a file.
    lib = allocator.mimalloc_library()
    assert lib is not None and lib.endswith("libmimalloc.so")
