"""What the benchmark scripts share: the median timer and the row of point lights."""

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


def point_lights(count: int) -> list[dict]:
    """``count`` white point lights in rows of four in front of the unit sphere."""
    return [{"type": "point", "position": [3 * (i % 4) - 4.5, 2.0, 3.0 + i // 4], "diffuse": 0.5, "specular": 0.5,
             "attenuation": [1, 0, 0.02]} for i in range(count)]
