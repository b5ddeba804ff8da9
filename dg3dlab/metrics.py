"""Shape-comparison metrics with the conventions of the occupancy-network literature.

Shapes live in the unit box [-0.5, 0.5]³ (docs/design.md §7):

- Chamfer-L1 = ½ (mean d(gt→pred) + mean d(pred→gt)) on 100 k surface samples each,
  Chamfer-L2 likewise with squared distances;
- F-score at τ (default 0.01, 1 % of the box side) = harmonic mean of precision (pred points
  within τ of gt) and recall (gt points within τ of pred); ``fscore_02`` is the same at τ = 0.02;
- normal consistency = ½ (mean |n·n'| both ways) with n' the normal of the nearest point;
- volumetric IoU on 100 k uniform points in the box padded by 0.05.

Nearest neighbours use scipy's cKDTree (``dg3dlab.geometry.neighbours``; ms for 100 k points).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from dg3dlab.geometry.neighbours import kdtree, nearest
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.geometry.sdf import MeshSDF

DEFAULT_METRIC_POINTS = 100_000
IOU_BOUND = 0.55
WIDE_TAU = 0.02


@dataclass
class MeshMetrics:
    """Comparison of a predicted shape against a reference (both in the unit box)."""

    chamfer_l1: float
    chamfer_l2: float
    fscore: float
    fscore_02: float
    precision: float
    recall: float
    normal_consistency: float
    iou: float
    tau: float

    def as_dict(self) -> dict[str, float]:
        """The fields as a plain {name: value} dict."""
        return asdict(self)


def fscore_at(d_pred_to_gt: np.ndarray, d_gt_to_pred: np.ndarray, tau: float) -> tuple[float, float, float]:
    """(F-score, precision, recall) at threshold τ from the two nearest-neighbour distance arrays."""
    precision = float((d_pred_to_gt < tau).mean())
    recall = float((d_gt_to_pred < tau).mean())
    fscore = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return fscore, precision, recall


def point_metrics(pred_points: np.ndarray, pred_normals: np.ndarray, gt_points: np.ndarray,
                  gt_normals: np.ndarray, tau: float = 0.01, gt_tree: cKDTree | None = None) -> dict[str, float]:
    """Chamfer-L1/L2, F-score@τ (and @0.02), precision, recall, normal consistency of two oriented clouds.

    ``gt_tree``: a k-d tree already built on ``gt_points`` (saves rebuilding it per prediction)."""
    d_pred_to_gt, i_pred_to_gt = nearest(gt_points, pred_points, tree=gt_tree)
    d_gt_to_pred, i_gt_to_pred = nearest(pred_points, gt_points)
    fscore, precision, recall = fscore_at(d_pred_to_gt, d_gt_to_pred, tau)
    nc_pred = np.abs((pred_normals * gt_normals[i_pred_to_gt]).sum(1)).mean()
    nc_gt = np.abs((gt_normals * pred_normals[i_gt_to_pred]).sum(1)).mean()
    return {
        "chamfer_l1": float(0.5 * (d_pred_to_gt.mean() + d_gt_to_pred.mean())),
        "chamfer_l2": float(0.5 * ((d_pred_to_gt ** 2).mean() + (d_gt_to_pred ** 2).mean())),
        "fscore": float(fscore),
        "fscore_02": fscore_at(d_pred_to_gt, d_gt_to_pred, WIDE_TAU)[0],
        "precision": precision,
        "recall": recall,
        "normal_consistency": float(0.5 * (nc_pred + nc_gt)),
    }


def volume_iou(inside_pred: Callable[[np.ndarray], np.ndarray],
               inside_gt: Callable[[np.ndarray], np.ndarray],
               n: int = DEFAULT_METRIC_POINTS, seed: int = 0, bound: float = IOU_BOUND) -> float:
    """IoU of two occupancy functions ((N,3) → (N,) bool) on uniform points in [-bound, bound]³."""
    pts = iou_points(n, seed, bound)
    return occupancy_iou(np.asarray(inside_pred(pts), bool), np.asarray(inside_gt(pts), bool))


def iou_points(n: int = DEFAULT_METRIC_POINTS, seed: int = 0, bound: float = IOU_BOUND) -> np.ndarray:
    """(n, 3) float32: the uniform points of :func:`volume_iou` in [-bound, bound]³."""
    return np.random.default_rng(seed).uniform(-bound, bound, (n, 3)).astype(np.float32)


def occupancy_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two boolean occupancy arrays over the same points (1 when both are empty)."""
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else 1.0


@dataclass
class Reference:
    """The reference side of :func:`compare_meshes`, computed once and reused for every prediction
    of one shape: ``n_points`` surface samples (seed + 1) with their k-d tree, and the reference's
    occupancy at the IoU points (seed + 2). The metrics equal those computed from scratch."""

    n_points: int
    seed: int
    points: np.ndarray            # (n_points, 3)
    normals: np.ndarray           # (n_points, 3)
    tree: cKDTree
    inside_at_iou_points: np.ndarray   # (n_points,) bool

    @classmethod
    def of(cls, gt: trimesh.Trimesh, n_points: int = DEFAULT_METRIC_POINTS, seed: int = 0,
           gt_inside: Callable[[np.ndarray], np.ndarray] | None = None) -> "Reference":
        """``gt_inside`` may give the exact occupancy (e.g. an analytic SDF < 0); by default the
        mesh's generalised winding number decides."""
        samples = sample_surface(gt, n_points, seed=seed + 1)
        inside = gt_inside or MeshSDF(gt).inside
        return cls(n_points, seed, samples.points, samples.normals, kdtree(samples.points),
                   np.asarray(inside(iou_points(n_points, seed + 2)), bool))


def compare_meshes(pred: trimesh.Trimesh, gt: trimesh.Trimesh | None = None,
                   n_points: int = DEFAULT_METRIC_POINTS, tau: float = 0.01, seed: int = 0,
                   gt_inside: Callable[[np.ndarray], np.ndarray] | None = None,
                   reference: Reference | None = None) -> MeshMetrics:
    """All metrics of ``pred`` against ``gt``.

    ``gt_inside`` may give the reference's exact occupancy (e.g. an analytic SDF < 0); by
    default both occupancies come from the meshes' generalised winding numbers. Several
    predictions of one shape: pass ``reference=Reference.of(gt, n_points, seed)`` instead of
    ``gt`` (its ``n_points`` and ``seed`` are used).
    """
    if reference is None:
        if gt is None:
            raise ValueError("compare_meshes needs gt or reference")
        reference = Reference.of(gt, n_points, seed, gt_inside)
    n_points, seed = reference.n_points, reference.seed
    sp = sample_surface(pred, n_points, seed=seed)
    pm = point_metrics(sp.points, sp.normals, reference.points, reference.normals, tau, reference.tree)
    inside_pred = np.asarray(MeshSDF(pred).inside(iou_points(n_points, seed + 2)), bool)
    return MeshMetrics(iou=occupancy_iou(inside_pred, reference.inside_at_iou_points), tau=tau, **pm)


# ------------------------------------------------------------------ rows and tables shared by every evaluation




KEYS = ("iou", "chamfer_l1", "chamfer_l2", "fscore", "fscore_02", "normal_consistency")
LABELS = {"iou": "IoU", "chamfer_l1": "CD-L1", "chamfer_l2": "CD-L2", "fscore": "F@0.01",
          "fscore_02": "F@0.02", "normal_consistency": "NC"}



_WORST = {"iou": 0.0, "chamfer_l1": 0.5, "chamfer_l2": 0.25, "fscore": 0.0, "fscore_02": 0.0,
          "normal_consistency": 0.0}



def metric_row(pred, reference: Reference) -> dict:
    """The KEYS of ``pred`` vs the reference shape (the worst values if ``pred`` is None: an empty
    decode)."""
    if pred is None:
        return dict(_WORST)
    m = compare_meshes(pred, reference=reference)
    return {k: getattr(m, k) for k in KEYS}



def summarise(rows: dict[str, list[dict]], families: list[str]) -> tuple[dict, dict]:
    """Per-row means over all shapes, and per family: ({row: {key: mean}}, {family: {row: …}})."""
    def mean(rs, mask):
        sel = [r for r, keep in zip(rs, mask) if keep]
        return {k: float(np.mean([r[k] for r in sel])) for k in KEYS}

    summary = {name: mean(rs, [True] * len(rs)) for name, rs in rows.items()}
    per_family = {fam: {name: mean(rs, [f == fam for f in families]) for name, rs in rows.items()}
                  for fam in sorted(set(families))}
    return summary, per_family



def metrics_table(n_shapes: int, failures: int, rows: dict[str, dict], footer: str) -> str:
    """A fixed-width table of the KEYS for each named row, with a count line and a footer."""
    lines = [f"{n_shapes} held-out shapes" + (f" ({failures} empty decodes)" if failures else ""),
             f"{'':>12s} " + " ".join(f"{LABELS[k]:>9s}" for k in KEYS)]
    for name, row in rows.items():
        lines.append(f"{name:>12s} " + " ".join(f"{row[k]:9.4f}" if k in row else f"{'-':>9s}"
                                                for k in KEYS))
    lines.append(footer)
    return "\n".join(lines)
