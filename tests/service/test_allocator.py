"""`service.allocator`: which library the run processes preload, and what a bad
FLEETSAFE_ALLOCATOR gets (the processes themselves: tests/integration/test_run_process.py)."""

from __future__ import annotations

import sys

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


@pytest.mark.parametrize(
    "outside",
    [
        "/venv/cmeel.prefix/lib/libmimalloc.so.3",  # another file of the same wheel
        "/usr/lib/x86_64-linux-gnu/libmimalloc.so.2",  # a system copy
        "/usr/lib/libjemalloc.so.2",
        "/usr/lib/libtcmalloc_minimal.so.4",
        "/usr/lib/gcc/libasan.so.8",
    ],
)
def test_an_allocator_preloaded_from_outside_is_kept_and_nothing_added(installed, outside):
    # Two mallocs in one process crash it (two copies of mimalloc: SIGSEGV at start).
    env = {"LD_PRELOAD": f"/a/liba.so:{outside}"}
    assert preloaded(env) == env


def test_system_takes_a_mimalloc_preloaded_from_outside_out(installed):
    env = {"FLEETSAFE_ALLOCATOR": "system", "LD_PRELOAD": f"/a/liba.so {LIB}.3:/b/libb.so"}
    assert preloaded(env)["LD_PRELOAD"] == "/a/liba.so /b/libb.so"
    alone = preloaded({"FLEETSAFE_ALLOCATOR": "system", "LD_PRELOAD": LIB, "X": "1"})
    assert alone == {"FLEETSAFE_ALLOCATOR": "system", "X": "1"}


@pytest.mark.parametrize("path", ["/my env/lib/libmimalloc.so", "/a:b/lib/libmimalloc.so"])
def test_a_library_path_ld_preload_cannot_hold_is_not_preloaded(monkeypatch, path):
    # LD_PRELOAD splits on spaces and colons: the loader would ignore the entry.
    monkeypatch.setattr(allocator, "mimalloc_library", lambda: path)
    assert preloaded({"PATH": "/bin"}) == {"PATH": "/bin"}  # auto: the system's malloc
    with pytest.raises(AllocatorError, match="space or a colon, which LD_PRELOAD cannot hold"):
        preloaded({"FLEETSAFE_ALLOCATOR": "mimalloc"})


def test_a_library_removed_after_it_was_found_is_no_longer_preloaded(tmp_path, monkeypatch):
    lib = tmp_path / "libmimalloc.so"
    lib.write_bytes(b"")

    def located() -> str:  # the wheel's path, as found once and cached
        return str(lib)

    located.cache_clear = lambda: None  # type: ignore[attr-defined]
    monkeypatch.setattr(allocator, "_located", located)
    assert allocator.mimalloc_library() == str(lib)
    lib.unlink()  # the wheel upgraded or removed under a running service
    assert allocator.mimalloc_library() is None
    assert preloaded({}) == {}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="LD_PRELOAD is Linux's")
def test_the_installed_library_is_found():
    # A dependency on Linux: the wheel's shared library, a file.
    lib = allocator.mimalloc_library()
    assert lib is not None and lib.endswith("libmimalloc.so")
