"""How many threads a relight job shades with: the cores it may use that other processes
leave idle, less its reader processes (``--workers``), and at least one.

torch's threads wait for each other at every operation, so one thread on a core that
another process holds slows all of them (a frame can take 5-50x as long): a job asks for
no more threads than there are idle cores.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator

import torch

#: How long the machine is watched for idle cores before a job starts.
IDLE_SAMPLE_SECONDS = 0.1


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity), or the machine's."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _cpu_times() -> tuple[int, int, int]:
    """``(cores, idle, total)`` from ``/proc/stat``: the machine's cores, and its idle and total
    time in ticks since boot."""
    with open("/proc/stat") as stat:
        lines = stat.read().splitlines()
    ticks = [int(value) for value in lines[0].split()[1:9]]  # user nice system idle iowait irq softirq steal
    cores = sum(1 for line in lines if line.startswith("cpu") and line[3:4].isdigit())
    return cores, ticks[3] + ticks[4], sum(ticks)


def idle_cores(seconds: float = IDLE_SAMPLE_SECONDS) -> float | None:
    """How many of the machine's cores were idle over the next ``seconds`` (this process
    waiting meanwhile); None where ``/proc/stat`` cannot be read."""
    try:
        cores, idle, total = _cpu_times()
        time.sleep(seconds)
        _, idle_after, total_after = _cpu_times()
    except (OSError, ValueError, IndexError):
        return None
    return cores * (idle_after - idle) / max(1, total_after - total)


def job_threads(workers: int, threads: int | None = None) -> int:
    """The shading threads of a job with ``workers`` reader processes: ``threads`` when given,
    else the usable cores that are idle, less the readers, and at least 1."""
    if threads is not None:
        return threads
    cores = usable_cores()
    free = idle_cores()
    if free is not None:
        cores = min(cores, max(1, round(free)))
    return max(1, cores - workers)


@contextlib.contextmanager
def torch_threads(count: int) -> Iterator[None]:
    """Within, torch computes with ``count`` threads; then with as many as before."""
    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)
