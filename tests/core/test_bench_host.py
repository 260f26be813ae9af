"""radiant.bench.host: the hypervisor's steal time from /proc/stat."""

from pathlib import Path

import pytest

from radiant.bench.host import CpuTimes, cpu_times, steal_share


def _stat(tmp_path: Path, name: str, fields: str) -> Path:
    p = tmp_path / name
    p.write_text(f"cpu  {fields}\ncpu0 1 2 3 4 5 6 7 8 0 0\n")
    return p


def test_steal_share_between_two_readings(tmp_path: Path) -> None:
    # user nice system idle iowait irq softirq steal guest guest_nice
    a = cpu_times(_stat(tmp_path, "a", "100 0 20 500 10 0 5 15 0 0"))
    b = cpu_times(_stat(tmp_path, "b", "160 0 30 600 10 0 5 45 0 0"))
    assert a == CpuTimes(busy=125, idle=510, steal=15)
    assert b is not None and a is not None
    assert steal_share(a, b) == pytest.approx(30 / (70 + 100 + 30))


def test_unreadable_or_foreign_stat_gives_none(tmp_path: Path) -> None:
    assert cpu_times(tmp_path / "missing") is None
    assert cpu_times(_stat(tmp_path, "short", "1 2 3")) is None
    same = CpuTimes(1, 2, 3)
    assert steal_share(same, same) is None
    assert steal_share(None, same) is None


def test_this_machine_reads_when_linux() -> None:
    t = cpu_times()
    if not Path("/proc/stat").exists():
        assert t is None
        return
    assert t is not None and t.total > 0 and t.steal >= 0
