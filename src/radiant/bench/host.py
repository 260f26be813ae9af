"""What else took this machine's CPUs while a benchmark ran: the hypervisor's steal time.

On a virtual machine the host may run other guests on our virtual CPUs; Linux counts that time
as *steal* in ``/proc/stat``. A benchmark that waits on two threads is slowed by it more than one
on a single thread (a barrier waits for the slower CPU), so timings and thread ratios measured
under steal are not the kernel's; benchmarks print the share beside their figures.
"""

from __future__ import annotations

import resource
from dataclasses import dataclass
from pathlib import Path

PROC_STAT = Path("/proc/stat")


@dataclass(frozen=True)
class CpuTimes:
    """The ``cpu`` line of ``/proc/stat`` (clock ticks summed over all CPUs)."""

    busy: int
    idle: int
    steal: int

    @property
    def total(self) -> int:
        return self.busy + self.idle + self.steal


def cpu_times(path: Path = PROC_STAT) -> CpuTimes | None:
    """The machine's CPU times now, or None where ``/proc/stat`` is not there (not Linux)."""
    try:
        first = path.read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    if not first or first[0] != "cpu" or len(first) < 9:
        return None
    user, nice, system, idle, iowait, irq, softirq, steal = (int(x) for x in first[1:9])
    return CpuTimes(busy=user + nice + system + irq + softirq, idle=idle + iowait, steal=steal)


def steal_share(before: CpuTimes | None, after: CpuTimes | None) -> float | None:
    """The share of all CPU time between two readings that the hypervisor took (0..1), or None."""
    if before is None or after is None:
        return None
    total = after.total - before.total
    if total <= 0:
        return None
    return (after.steal - before.steal) / total


def peak_mib() -> float:
    """The maximum resident set size of this process so far, MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
