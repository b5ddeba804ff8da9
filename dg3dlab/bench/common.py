"""What every benchmark shares: a result row against its baseline (:class:`BenchRow`) and the
best-of-n timer (:func:`best_of`).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Callable


@dataclass
class BenchRow:
    """One timing against its baseline measured in the same run: names and best-of seconds of both,
    and the work items per run (for throughput)."""

    name: str
    seconds: float
    baseline: str
    baseline_seconds: float
    unit_count: int            # work items (queries, points…) per run, for throughput

    @property
    def speedup(self) -> float:
        """Baseline seconds / seconds (> 1: faster than the baseline); NaN for a zero time."""
        return self.baseline_seconds / self.seconds if self.seconds > 0 else float("nan")

    def as_dict(self) -> dict:
        """The row as a JSON-ready dict, plus ``speedup`` and ``per_second`` (work items per second)."""
        return {**asdict(self), "speedup": self.speedup,
                "per_second": self.unit_count / self.seconds if self.seconds else None}


def best_of(fn: Callable[[], object], repeat: int = 3) -> float:
    """Minimum wall time of ``repeat`` calls (the least disturbed one)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def format_rows(rows: list[BenchRow]) -> str:
    """A fixed-width text table of ``rows``: each time and its baseline's in ms, and the ratio."""
    lines = [f"{'benchmark':<48s} {'time':>9s} {'baseline':<42s} {'time':>9s} {'ratio':>7s}"]
    for r in rows:
        lines.append(f"{r.name:<48s} {r.seconds * 1e3:7.1f}ms {r.baseline:<42s} "
                     f"{r.baseline_seconds * 1e3:7.1f}ms {r.speedup:6.1f}x")
    return "\n".join(lines)
