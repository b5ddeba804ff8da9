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
rows evaluated on the same shapes only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
import trimesh
from scipy import linalg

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


@dataclass
class FDResult:
    """A multi-view Fréchet distance: the mean over views, each view's value and its label
    (FD-HOG or FID)."""

    mean: float
    per_view: list[float] = field(default_factory=list)
    label: str = "FD-HOG"


def multiview_fd(a: MultiViewFeatures, b: MultiViewFeatures) -> FDResult:
    """Mean over views of the Fréchet distance between the two sets' features of that view."""
    per_view = [frechet_distance_of_features(fa, fb) for fa, fb in zip(a.features, b.features)]
    return FDResult(float(np.mean(per_view)), per_view, a.label)
