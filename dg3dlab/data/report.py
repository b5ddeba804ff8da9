"""How severe is each degradation? Coarse-vs-fine metrics per degradation × family.

The paper's premise (§3.3): the coarse input must have lost the detail (so a refiner has
something to add) while keeping the global shape. This table measures both on procedural
shapes, with the metric conventions of :mod:`dg3dlab.metrics`.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.data.config import pair_preset
from dg3dlab.metrics import compare_meshes
from dg3dlab.data.degrade import DEGRADATIONS, degrade
from dg3dlab.data.pairs import make_fine, pair_seed
from dg3dlab.data.shapes import FAMILIES


@dataclass
class TableRow:
    """One row of the curation table: mean coarse-vs-fine metrics of ``n`` shapes of one family
    (or ``"mean"`` over families) under one degradation; ``seconds`` per shape to degrade."""

    degradation: str
    family: str
    n: int
    chamfer_l1: float
    fscore: float
    iou: float
    normal_consistency: float
    seconds: float


def degradation_table(per_family: int = 3, seed: int = 0, preset: str = "classroom",
                      degradations=tuple(DEGRADATIONS), families=FAMILIES,
                      n_points: int = 100_000, progress: bool = True) -> list[TableRow]:
    """Mean coarse-vs-fine metrics of ``per_family`` shapes of each family, per degradation."""
    config = pair_preset(preset)
    jobs = [(f, k) for f in families for k in range(per_family)]
    if progress:
        from tqdm.auto import tqdm
        jobs = tqdm(jobs, desc="curation table", unit="shape")
    acc: dict[tuple[str, str], list] = {}
    for family, k in jobs:
        index = k * len(FAMILIES) + FAMILIES.index(family)
        rng = pair_seed(seed, index)
        _shape, fine, _norm, sdf = make_fine(family, rng, config)
        for name in degradations:
            t0 = time.perf_counter()
            coarse = degrade(name, fine, sdf, seed=index)
            dt = time.perf_counter() - t0
            m = compare_meshes(coarse, fine, n_points=n_points, seed=index,
                               gt_inside=lambda p: sdf(p) < 0)
            acc.setdefault((name, family), []).append(
                (m.chamfer_l1, m.fscore, m.iou, m.normal_consistency, dt))
    rows = []
    for (name, family), vals in acc.items():
        v = np.mean(np.asarray(vals), axis=0)
        rows.append(TableRow(name, family, len(vals), *map(float, v)))
    for name in degradations:
        vals = [r for r in rows if r.degradation == name]
        rows.append(TableRow(name, "mean", sum(r.n for r in vals),
                             *[float(np.mean([getattr(r, f) for r in vals])) for f in
                               ("chamfer_l1", "fscore", "iou", "normal_consistency", "seconds")]))
    return rows


def write_table(rows: list[TableRow], out_dir: str | Path) -> dict[str, str]:
    """Write ``curation_table.json`` and ``curation_table.md``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "curation_table.json", json.dumps([asdict(r) for r in rows], indent=1))
    lines = ["| degradation | family | n | CD-L1 ↓ | F@0.01 | IoU | NC | s/shape |",
             "|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r.degradation, r.family == "mean", r.family)):
        bold = "**" if r.family == "mean" else ""
        lines.append(f"| {r.degradation} | {bold}{r.family}{bold} | {r.n} | {r.chamfer_l1:.4f} | "
                     f"{r.fscore:.3f} | {r.iou:.3f} | {r.normal_consistency:.3f} | {r.seconds:.2f} |")
    atomic_write_text(out / "curation_table.md", "\n".join(lines) + "\n")
    return {"json": str(out / "curation_table.json"), "md": str(out / "curation_table.md")}
