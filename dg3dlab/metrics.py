"""Shape-comparison metrics with the conventions of the occupancy-network literature.

Shapes live in the unit box [-0.5, 0.5]³ (DESIGN.md §7):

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
from .geometry.neighbours import nearest

from .geometry.sampling import sample_surface
from .geometry.sdf import MeshSDF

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
        return asdict(self)


def fscore_at(d_pred_to_gt: np.ndarray, d_gt_to_pred: np.ndarray, tau: float) -> tuple[float, float, float]:
    """(F-score, precision, recall) at threshold τ from the two nearest-neighbour distance arrays."""
    precision = float((d_pred_to_gt < tau).mean())
    recall = float((d_gt_to_pred < tau).mean())
    fscore = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return fscore, precision, recall


def point_metrics(pred_points: np.ndarray, pred_normals: np.ndarray, gt_points: np.ndarray,
                  gt_normals: np.ndarray, tau: float = 0.01) -> dict[str, float]:
    """Chamfer-L1/L2, F-score@τ (and @0.02), precision, recall, normal consistency of two oriented clouds."""
    d_pred_to_gt, i_pred_to_gt = nearest(gt_points, pred_points)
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
    pts = np.random.default_rng(seed).uniform(-bound, bound, (n, 3)).astype(np.float32)
    a, b = np.asarray(inside_pred(pts), bool), np.asarray(inside_gt(pts), bool)
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else 1.0


def compare_meshes(pred: trimesh.Trimesh, gt: trimesh.Trimesh, n_points: int = DEFAULT_METRIC_POINTS,
                   tau: float = 0.01, seed: int = 0,
                   gt_inside: Callable[[np.ndarray], np.ndarray] | None = None) -> MeshMetrics:
    """All metrics of ``pred`` against ``gt``.

    ``gt_inside`` may give the reference's exact occupancy (e.g. an analytic SDF < 0); by
    default both occupancies come from the meshes' generalised winding numbers.
    """
    sp = sample_surface(pred, n_points, seed=seed)
    sg = sample_surface(gt, n_points, seed=seed + 1)
    pm = point_metrics(sp.points, sp.normals, sg.points, sg.normals, tau)
    gt_inside = gt_inside or MeshSDF(gt).inside
    iou = volume_iou(MeshSDF(pred).inside, gt_inside, n_points, seed=seed + 2)
    return MeshMetrics(iou=iou, tau=tau, **pm)
