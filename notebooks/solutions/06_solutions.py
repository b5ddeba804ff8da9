"""Solutions for instructors, kept apart from the notebooks: 06 · The ablation study, "Try it" 1.

``setup()`` names the committed classroom ablation summary and the two rows compared; each
``solve_*`` computes with scipy the answer its check in :mod:`dg3dlab.course` expects; no model is
needed. ``CHECKS`` maps every check to its solution and the inputs it is checked against.
``python notebooks/solutions/06_solutions.py`` prints every check's result.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy import optimize, stats

from dg3dlab import course

REPO = Path(__file__).resolve().parents[2]


def setup(summary: str | Path = REPO / "results" / "ablation-paper" / "ablation.json",
          metric: str = "fd", rows: tuple[str, str] = ("full", "no-tm")) -> dict:
    """Notebook 06's inputs: the committed summary ``ablation.json``, the metric, the two rows."""
    return {"summary": Path(summary), "metric": metric, "rows": rows}


def _per_seed(inp: dict) -> list[np.ndarray]:
    summary = json.loads(Path(inp["summary"]).read_text())
    by_name = {r["name"]: r for r in summary["rows"]}
    return [np.array(by_name[r]["metrics"][inp["metric"]]["per_seed"], float) for r in inp["rows"]]


def solve_ttest(inp: dict) -> float:
    """1 · The p-value of Student's two-sample t-test on the per-seed FD of ``full`` and ``no-tm``."""
    a, b = _per_seed(inp)
    return float(stats.ttest_ind(a, b).pvalue)


def solve_min_difference(inp: dict, alpha: float = 0.05) -> float:
    """1 · The smallest difference of means the t-test calls significant at these seeds' spread:
    shift the second row's values (spread kept) until the p-value falls to ``alpha``."""
    a, b = _per_seed(inp)
    centred = b - b.mean() + a.mean()

    def excess(shift: float) -> float:
        return float(stats.ttest_ind(a, centred + shift).pvalue) - alpha

    return float(optimize.brentq(excess, 1e-9, 100 * (a.std() + b.std() + 1e-9)))


CHECKS = {   # check in dg3dlab.course → (solution, the inputs it is checked against)
    "check_06_ttest": (solve_ttest, ("summary", "metric", "rows")),
    "check_06_min_difference": (solve_min_difference, ("summary", "metric", "rows")),
}

if __name__ == "__main__":
    course.print_checks(CHECKS, setup())
