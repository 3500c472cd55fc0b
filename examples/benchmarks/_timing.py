"""What the benchmark scripts share: the median timers and the row of point lights."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def median_seconds(run: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``run()`` over ``repeats`` calls, after one warm-up call."""
    run()  # warm-up (and, when compiled, the compilation)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


#: How many alternating rounds :func:`interleaved_medians` times (the benchmarks print it).
ROUNDS = 3


def interleaved_medians(runs: dict[str, Callable[[], object]], repeats: int, *,
                        rounds: int = ROUNDS) -> dict[str, float]:
    """Median wall time of each of ``runs``, timed in ``rounds`` alternating blocks.

    Each round gives every candidate an untimed call, then ``repeats`` timed ones; the
    result is the median of all of a candidate's timed calls. Candidates so share the
    machine's slow and fast spells (on a shared machine they last seconds), which makes
    their ratios fairer than back-to-back medians do. Alternating call by call would not:
    each library's worker threads spin for a while after a call and slow the next
    library's first call.
    """
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            run()
            for _ in range(repeats):
                start = time.perf_counter()
                run()
                times[name].append(time.perf_counter() - start)
    return {name: statistics.median(values) for name, values in times.items()}


def point_lights(count: int) -> list[dict]:
    """``count`` white point lights in rows of four in front of the unit sphere."""
    return [{"type": "point", "position": [3 * (i % 4) - 4.5, 2.0, 3.0 + i // 4], "diffuse": 0.5, "specular": 0.5,
             "attenuation": [1, 0, 0.02]} for i in range(count)]
