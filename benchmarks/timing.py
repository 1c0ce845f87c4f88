"""The timing helper the benchmark scripts share (imported from the scripts' own folder)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def timed(run: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(median, minimum) wall time in seconds of ``run()`` over ``repeats`` calls."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return float(np.median(times)), float(np.min(times))
