"""The paper's image metric: Fréchet distance between multi-view renders of two sets of shapes.

Protocol (SDF-StyleGAN, used by DetailGen3D's Table 2): render every shape from the 20 vertices
of a dodecahedron (299², flat grey shading, camera 2.14 from a unit-sphere-normalised shape),
embed each image with a feature network, and per view compute

    FD = ‖μ_a − μ_b‖² + Tr(Σ_a + Σ_b − 2 (Σ_a Σ_b)^{1/2})

between the two sets' feature Gaussians; the metric is the mean over the 20 views.

Two feature extractors:

- ``inception`` — Inception-v3 pool3 features from a weights file the user already has
  (:func:`dg3dlab.experiments.inception.load_inception`): this is FID, comparable in kind with the
  paper's numbers (not in value: other shapes, fewer of them).
- ``hog`` (default, needs no download) — histograms of oriented gradients of the grey render
  (scikit-image), 128² image, 16-px cells, 9 orientations, 2×2-cell blocks: 1764 numbers that
  react to shading edges, i.e. to geometric detail. Its Fréchet distance is called **FD-HOG**
  and is never labelled FID; values are on another scale.

With few shapes per set the covariances are rank-deficient and FD is biased upward; compare
rows evaluated on the same shapes only. Beside it, per view and averaged the same way, the
kernel distance KID (Bińkowski et al. 2018): the unbiased estimate of the squared MMD with the
cubic polynomial kernel k(a, b) = (a·b / D + 1)³. Its expectation is 0 for two sets drawn from
one distribution at any set size, which FD's is not; on HOG features it is labelled **KID-HOG**,
on Inception features KID. Intervals over shapes for either come from
:func:`dg3dlab.experiments.stats.bootstrap_set_difference` with :func:`multiview_difference_fn`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy import linalg

from dg3dlab.core.atomic import atomic_path
from dg3dlab.geometry.render import dodecahedron_cameras, render_mesh_views, resize_image

PAPER_DISTANCE = 2.14        # camera distance for a shape inside the unit sphere
UNIT_BOX_RADIUS = math.sqrt(3) / 2


def frechet_distance(mu_a: np.ndarray, sigma_a: np.ndarray, mu_b: np.ndarray,
                     sigma_b: np.ndarray, eps: float = 1e-6) -> float:
    """Fréchet distance of N(μ_a, Σ_a) and N(μ_b, Σ_b) (D,), (D, D) each."""
    diff = mu_a - mu_b
    covmean = linalg.sqrtm(sigma_a @ sigma_b)
    if not np.isfinite(covmean).all():
        # Near-singular product (few samples): regularise both covariances slightly.
        offset = eps * np.eye(len(mu_a))
        covmean = linalg.sqrtm((sigma_a + offset) @ (sigma_b + offset))
    covmean = covmean.real
    return float(max(diff @ diff + np.trace(sigma_a) + np.trace(sigma_b) - 2 * np.trace(covmean), 0.0))


def gaussian_of(features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(μ, Σ) of (N, D) features (Σ unbiased; zeros for N = 1)."""
    f = np.asarray(features, np.float64)
    sigma = np.cov(f, rowvar=False) if len(f) > 1 else np.zeros((f.shape[1], f.shape[1]))
    return f.mean(0), np.atleast_2d(sigma)


def frechet_distance_of_features(fa: np.ndarray, fb: np.ndarray) -> float:
    """The Fréchet distance of the Gaussians of (Na, D) and (Nb, D) features, exact, in O(N² D).

    With A = (Fa − μa)/√(Na−1) and B likewise, Σa = AᵀA and Σb = BᵀB, and the non-zero
    eigenvalues of ΣaΣb are those of (ABᵀ)(ABᵀ)ᵀ, so Tr (ΣaΣb)^{1/2} = ‖ABᵀ‖_* (the sum of the
    singular values of an Na × Nb matrix): no D × D square root, whatever the feature size.
    """
    fa, fb = np.asarray(fa, np.float64), np.asarray(fb, np.float64)
    mu_a, mu_b = fa.mean(0), fb.mean(0)
    a = (fa - mu_a) / math.sqrt(max(len(fa) - 1, 1))
    b = (fb - mu_b) / math.sqrt(max(len(fb) - 1, 1))
    cross = np.linalg.svd(a @ b.T, compute_uv=False).sum()
    diff = mu_a - mu_b
    return float(max(diff @ diff + (a * a).sum() + (b * b).sum() - 2 * cross, 0.0))


def polynomial_kernel(x: np.ndarray, y: np.ndarray, degree: int = 3, gamma: float | None = None,
                      coef0: float = 1.0) -> np.ndarray:
    """(γ x·yᵀ + coef0)^degree for (M, D) and (N, D) features → (M, N); γ = 1/D by default."""
    if gamma is None:
        gamma = 1.0 / x.shape[1]
    return (gamma * (x @ y.T) + coef0) ** degree


def kernel_inception_distance(x: np.ndarray, y: np.ndarray, degree: int = 3,
                              gamma: float | None = None, coef0: float = 1.0) -> float:
    """KID: the unbiased estimate of MMD² between (M, D) and (N, D) features (Bińkowski et al.
    2018) with the polynomial kernel k(a, b) = (γ a·b + coef0)^degree, γ = 1/D by default::

        Σ_{i≠j} k(x_i, x_j) / M(M−1) + Σ_{i≠j} k(y_i, y_j) / N(N−1) − 2 Σ_{i,j} k(x_i, y_j) / MN

    The diagonal terms k(x_i, x_i) are left out, which is what makes it unbiased: its
    expectation is the population MMD² (0 for one distribution) at any M, N ≥ 2, so a value may
    come out slightly negative and is returned as it is, not clipped. The whole sets are used
    (the reference implementation averages over subsets of 1000, which small sets do not have).
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
        raise ValueError(f"KID needs (M, D) and (N, D) features, got {x.shape} and {y.shape}")
    m, n = len(x), len(y)
    if m < 2 or n < 2:
        raise ValueError(f"KID needs at least 2 samples per set, got {m} and {n}")
    if gamma is None:
        gamma = 1.0 / x.shape[1]
    kxx = polynomial_kernel(x, x, degree, gamma, coef0)
    kyy = polynomial_kernel(y, y, degree, gamma, coef0)
    kxy = polynomial_kernel(x, y, degree, gamma, coef0)
    within_x = (kxx.sum() - np.trace(kxx)) / (m * (m - 1))
    within_y = (kyy.sum() - np.trace(kyy)) / (n * (n - 1))
    return float(within_x + within_y - 2 * kxy.mean())


# ------------------------------------------------------------------ rendering

def render_views(mesh: trimesh.Trimesh, resolution: int = 299, n_views: int = 20) -> np.ndarray:
    """Grey flat-shaded renders of a unit-box mesh from the dodecahedron views → (V, H, W) in [0, 1].

    The unit box's corner sphere (radius √3/2) plays the unit sphere: the camera distance is
    scaled by it, so every shape of a comparison is seen from the same place."""
    cams = dodecahedron_cameras(resolution, PAPER_DISTANCE * UNIT_BOX_RADIUS)[:n_views]
    return np.stack([view.shaded for view in render_mesh_views(mesh, cams)])


# ------------------------------------------------------------------ feature extractors

class HOGFeatures:
    """Offline default: HOG of the grey render (see the module docstring). Name: FD-HOG."""

    name = "hog"
    label = "FD-HOG"

    def __init__(self, size: int = 128, cell: int = 16, orientations: int = 9):
        self.size, self.cell, self.orientations = size, cell, orientations

    def __call__(self, images: np.ndarray) -> np.ndarray:
        """(N, H, W) grey in [0, 1] → (N, D)."""
        from skimage.feature import hog
        return np.stack([hog(resize_image(img, self.size), orientations=self.orientations,
                             pixels_per_cell=(self.cell, self.cell), cells_per_block=(2, 2),
                             feature_vector=True)
                         for img in images]).astype(np.float64)


class InceptionFeatures:
    """Inception-v3 pool3 features (FID) from a local weights file."""

    name = "inception"
    label = "FID"

    def __init__(self, weights_path, device: str = "cpu", batch_size: int = 20):
        from dg3dlab.experiments.inception import load_inception
        self.model = load_inception(weights_path).to(device)
        self.device, self.batch_size = device, batch_size

    @torch.no_grad()
    def __call__(self, images: np.ndarray) -> np.ndarray:
        out = []
        for i in range(0, len(images), self.batch_size):
            x = torch.from_numpy(np.asarray(images[i:i + self.batch_size], np.float32))
            x = x[:, None].expand(-1, 3, -1, -1).to(self.device)        # grey → RGB (B, 3, H, W)
            out.append(self.model(x).double().cpu().numpy())             # (B, 2048)
        return np.concatenate(out)


def feature_extractor(kind: str = "hog", weights_path=None, device: str = "cpu"):
    """``hog`` (default) or ``inception`` (needs ``weights_path``)."""
    if kind == "hog":
        return HOGFeatures()
    if kind == "inception":
        if weights_path is None:
            raise ValueError("FID needs --inception PATH (a local Inception-v3 weights file)")
        return InceptionFeatures(weights_path, device)
    raise ValueError(f"unknown feature extractor {kind!r} (hog or inception)")


# ------------------------------------------------------------------ the metric

@dataclass
class MultiViewFeatures:
    """Per-view features of a set of shapes: (V, N, D)."""

    features: np.ndarray
    label: str

    @classmethod
    def of(cls, meshes: list[trimesh.Trimesh], extractor, resolution: int = 299,
           n_views: int = 20) -> "MultiViewFeatures":
        """Render each unit-box mesh from ``n_views`` dodecahedron views at ``resolution``² and
        embed the renders with ``extractor`` → features (V, N, D), labelled as the extractor."""
        per_shape = [extractor(render_views(m, resolution, n_views)) for m in meshes]  # N × (V, D)
        return cls(np.stack(per_shape, axis=1), extractor.label)

    @property
    def n_shapes(self) -> int:
        """N, the number of shapes (the features' second axis)."""
        return self.features.shape[1]

    def subset(self, idx) -> "MultiViewFeatures":
        """The features of shapes ``idx`` (repeats allowed, as a bootstrap resample draws them)."""
        return MultiViewFeatures(self.features[:, np.asarray(idx)], self.label)


def save_features(path: Path, features: MultiViewFeatures) -> None:
    """``features`` (V, N, D, stored as float32) and their label as an .npz at ``path``, atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, features=np.asarray(features.features, np.float32),
                                label=np.array(features.label))


def load_features(path: Path) -> MultiViewFeatures | None:
    """The :class:`MultiViewFeatures` (V, N, D) that :func:`save_features` wrote at ``path``, or
    None when there is no such file."""
    if not Path(path).exists():
        return None
    with np.load(path) as data:
        return MultiViewFeatures(data["features"], str(data["label"]))


def kid_label_of(fd_label: str) -> str:
    """The KID's name on the same features: FD-HOG → KID-HOG, FID → KID."""
    return {"FID": "KID"}.get(fd_label, fd_label.replace("FD", "KID"))


@dataclass
class FDResult:
    """A multi-view Fréchet distance: the mean over views, each view's value and its label
    (FD-HOG or FID); beside it the multi-view KID on the same features (``kid`` the mean over
    views, ``kid_per_view``; None and empty when a set has fewer than 2 shapes or KID was not
    asked for), named by :attr:`kid_label`."""

    mean: float
    per_view: list[float] = field(default_factory=list)
    label: str = "FD-HOG"
    kid: float | None = None
    kid_per_view: list[float] = field(default_factory=list)

    @property
    def kid_label(self) -> str:
        """KID-HOG on HOG features, KID on Inception features."""
        return kid_label_of(self.label)


def multiview_kid(a: MultiViewFeatures, b: MultiViewFeatures) -> tuple[float, list[float]]:
    """Mean over views of the KID between the two sets' features of that view, and each view's
    value (at least 2 shapes per set)."""
    per_view = [kernel_inception_distance(fa, fb) for fa, fb in zip(a.features, b.features)]
    return float(np.mean(per_view)), per_view


def multiview_fd(a: MultiViewFeatures, b: MultiViewFeatures, kid: bool = True) -> FDResult:
    """Mean over views of the Fréchet distance between the two sets' features of that view, and
    (``kid``, when both sets have at least 2 shapes) the mean over views of their KID."""
    per_view = [frechet_distance_of_features(fa, fb) for fa, fb in zip(a.features, b.features)]
    result = FDResult(float(np.mean(per_view)), per_view, a.label)
    if kid and a.n_shapes >= 2 and b.n_shapes >= 2:
        result.kid, result.kid_per_view = multiview_kid(a, b)
    return result


def _centred(g: np.ndarray) -> np.ndarray:
    """H G H for a batch of (n, n) Gram matrices, H = I − 11ᵀ/n: the Gram of centred features."""
    return g - g.mean(-1, keepdims=True) - g.mean(-2, keepdims=True) + g.mean((-2, -1), keepdims=True)


def multiview_difference_fn(row: MultiViewFeatures, ref: MultiViewFeatures,
                            target: MultiViewFeatures, metric: str = "fd"):
    """``fn(idx) -> (row_value, ref_value)`` for
    :func:`dg3dlab.experiments.stats.bootstrap_set_difference`: the multi-view ``metric``
    (``fd`` or ``kid``) of the row's and of the reference row's shapes ``idx`` against the
    target's (the fine shapes') same shapes ``idx``. All three hold the same N shapes in the
    same order.

    Both metrics depend on the features only through dot products, so the per-view Gram
    matrices of the 3N feature vectors (for FD after subtracting the target's mean, which FD
    does not see and which keeps the sums well conditioned; for KID the kernel matrix itself)
    are formed once, and a resample costs O(V n³) whatever the feature size: the same values as
    :func:`multiview_fd` / :func:`multiview_kid` on ``subset(idx)``, to rounding.
    """
    if not row.n_shapes == ref.n_shapes == target.n_shapes:
        raise ValueError(f"row, reference and target hold {row.n_shapes}, {ref.n_shapes} and "
                         f"{target.n_shapes} shapes: they must be the same shapes")
    if metric not in ("fd", "kid"):
        raise ValueError(f"unknown metric {metric!r} (fd or kid)")
    n = target.n_shapes
    stacked = np.concatenate([row.features, ref.features, target.features], axis=1).astype(np.float64)
    if metric == "fd":
        stacked -= target.features.mean(1, keepdims=True)
    gram = np.stack([f @ f.T for f in stacked])                          # (V, 3N, 3N)
    if metric == "kid":
        gram = (gram / stacked.shape[2] + 1.0) ** 3       # the polynomial kernel at KID's defaults
    t_off = 2 * n

    def block(idx_a, idx_b):
        return gram[:, idx_a[:, None], idx_b[None, :]]                    # (V, k, k)

    def value(p_idx, t_idx):
        k = len(p_idx)
        if metric == "kid":
            if k < 2:
                raise ValueError("KID needs at least 2 shapes")
            kpp, ktt, kpt = block(p_idx, p_idx), block(t_idx, t_idx), block(p_idx, t_idx)
            within = lambda m: (m.sum((1, 2)) - np.trace(m, axis1=1, axis2=2)) / (k * (k - 1))  # noqa: E731
            return float(np.mean(within(kpp) + within(ktt) - 2 * kpt.mean((1, 2))))
        gpp, gtt, gpt = block(p_idx, p_idx), block(t_idx, t_idx), block(p_idx, t_idx)
        mean_gap = gpp.mean((1, 2)) - 2 * gpt.mean((1, 2)) + gtt.mean((1, 2))
        scale = max(k - 1, 1)
        spread = (np.trace(_centred(gpp), axis1=1, axis2=2) + np.trace(_centred(gtt), axis1=1, axis2=2)) / scale
        cross = np.linalg.svd(_centred(gpt), compute_uv=False).sum(1) / scale
        return float(np.mean(np.maximum(mean_gap + spread - 2 * cross, 0.0)))

    def fn(idx) -> tuple[float, float]:
        idx = np.asarray(idx, np.intp)
        return value(idx, idx + t_off), value(idx + n, idx + t_off)
    return fn
