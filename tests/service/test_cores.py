"""`service.cores`: the cores a process may keep busy, from its affinity and cgroup CPU quota
(fake cgroup trees for the quotas; the real call on this machine for the bounds)."""

from __future__ import annotations

from pathlib import Path

import pytest

from service import cores


def _tree(tmp_path: Path, self_cgroup: str, files: dict[str, str]) -> tuple[Path, Path]:
    root = tmp_path / "cgroup"
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    root.mkdir(exist_ok=True)
    proc = tmp_path / "self_cgroup"
    proc.write_text(self_cgroup)
    return root, proc


def test_v2_quota_of_the_group_or_an_ancestor_counts_the_smallest(tmp_path: Path) -> None:
    root, proc = _tree(tmp_path, "0::/docker/abc\n", {
        "docker/abc/cpu.max": "250000 100000\n",
        "docker/cpu.max": "150000 100000\n",
        "cpu.max": "max 100000\n",
    })  # fmt: skip
    assert cores.cgroup_cpu_quota(root, proc) == pytest.approx(1.5)


def test_v2_without_a_quota_and_an_unreadable_tree_give_none(tmp_path: Path) -> None:
    root, proc = _tree(tmp_path, "0::/\n", {"cpu.max": "max 100000\n"})
    assert cores.cgroup_cpu_quota(root, proc) is None
    assert cores.cgroup_cpu_quota(root, tmp_path / "missing") is None
    root, proc = _tree(tmp_path / "b", "0::/x\n", {"x/cpu.max": "garbled\n"})
    assert cores.cgroup_cpu_quota(root, proc) is None


def test_v1_cfs_quota_and_no_quota(tmp_path: Path) -> None:
    text = "12:name=systemd:/\n4:cpu,cpuacct:/kubepods/pod1\n0::/\n"
    root, proc = _tree(tmp_path, text, {
        "cpu,cpuacct/kubepods/pod1/cpu.cfs_quota_us": "300000\n",
        "cpu,cpuacct/kubepods/pod1/cpu.cfs_period_us": "100000\n",
        "cpu,cpuacct/cpu.cfs_quota_us": "-1\n",
        "cpu,cpuacct/cpu.cfs_period_us": "100000\n",
    })  # fmt: skip
    assert cores.cgroup_cpu_quota(root, proc) == pytest.approx(3.0)
    root, proc = _tree(tmp_path / "b", "1:cpu:/\n", {
        "cpu/cpu.cfs_quota_us": "-1\n", "cpu/cpu.cfs_period_us": "100000\n",
    })  # fmt: skip
    assert cores.cgroup_cpu_quota(root, proc) is None


@pytest.mark.parametrize(("quota", "affinity", "want"), [
    (None, 16, 16), (2.0, 16, 2), (1.5, 16, 2), (0.2, 16, 1), (8.0, 4, 4),
])  # fmt: skip
def test_usable_cores_is_the_affinity_at_most_the_quota_rounded_up(
    monkeypatch: pytest.MonkeyPatch, quota: float | None, affinity: int, want: int
) -> None:
    monkeypatch.setattr(cores, "cgroup_cpu_quota", lambda: quota)
    monkeypatch.setattr(cores, "affinity_cores", lambda: affinity)
    assert cores.usable_cores() == want


def test_on_this_machine_the_bounds_hold() -> None:
    assert 1 <= cores.usable_cores() <= cores.affinity_cores()


def test_the_defaults_follow_a_cpu_quota(monkeypatch: pytest.MonkeyPatch) -> None:
    # A container given one core's time on a larger machine: one local worker by default, no
    # spare core for the campaign's end imports, one `fleetsafe threat` thread.
    from service.campaign import LocalExecutor
    from service.cli import EndPreload
    from service.settings import Settings
    from service.threat_io import _threads

    monkeypatch.delenv("FLEETSAFE_WORKERS", raising=False)
    monkeypatch.setattr(cores, "cgroup_cpu_quota", lambda: 1.0)
    monkeypatch.setattr(cores, "affinity_cores", lambda: 16)
    assert Settings().workers == 1
    ex = LocalExecutor()
    try:
        assert ex.workers == 1
    finally:
        ex.shutdown()
    assert not EndPreload(1, modules=())._spare_core
    assert _threads() == 1
