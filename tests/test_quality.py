"""The shipped checkpoints still do their job: the refiner makes the shipped coarse samples
closer to their fine shapes, and the VAE reconstructs the fine samples. Each check also runs on
a deliberately broken model (zero velocity; random VAE weights) and must fail there, so a
regression that made a shipped model useless cannot pass.

Floors were measured on the default checkpoints (``vae_classroom_mix.pt``,
``refiner_classroom_mix.pt``) with these same settings (``pytest -s`` prints the figures):
refined / coarse mean CD-L1 0.768 over the 10 samples (20 k points); VAE(fine) mean IoU 0.889
(48³ grid, narrow band 0.04). The families-only checkpoints gave 0.797 and 0.88.
"""

import numpy as np
import pytest
import torch
from PIL import Image

from dg3dlab.data.samples import default_refiner_checkpoint, default_vae_checkpoint, list_samples
from dg3dlab.geometry.io import load_mesh, normalize_mesh
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.metrics import compare_meshes
from dg3dlab.pipeline import refine_mesh
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.model import build_refiner_from_checkpoint
from dg3dlab.vae.autoencoding import reconstruct
from dg3dlab.vae.model import VecSetVAE
from dg3dlab.vae.train import build_vae_from_checkpoint

REFINED_OVER_COARSE_MAX = 0.85   # the refiner's promise: at least 15 % closer on average
VAE_IOU_FLOOR = 0.85             # measured 0.889; a random VAE gives ~0.03
METRIC_POINTS = 20_000


@pytest.fixture(scope="module")
def shipped():
    vae, _ = build_vae_from_checkpoint(default_vae_checkpoint())
    refiner, _ = build_refiner_from_checkpoint(default_refiner_checkpoint(), vae)
    return vae, refiner, list_samples(None)


def refined_over_coarse(vae, refiner, samples) -> tuple[float, dict]:
    """Mean refined CD-L1 / mean coarse CD-L1 (against fine) over ``samples``, and per family."""
    coarse_cd, refined_cd, per_family = [], [], {}
    for i, s in enumerate(samples):
        coarse, fine = load_mesh(s.coarse), load_mesh(s.fine)
        image = np.asarray(Image.open(s.prompt).convert("RGB"))
        refined = refine_mesh(refiner, vae, coarse, image, RefineSettings(seed=i)).refined
        coarse_cd.append(compare_meshes(coarse, fine, n_points=METRIC_POINTS, seed=i).chamfer_l1)
        refined_cd.append(compare_meshes(refined, fine, n_points=METRIC_POINTS, seed=i).chamfer_l1)
        per_family[s.family] = round(refined_cd[-1] / coarse_cd[-1], 3)
    return float(np.mean(refined_cd) / np.mean(coarse_cd)), per_family


def vae_fine_iou(vae, samples) -> list[float]:
    """IoU of VAE(fine) against each fine sample (unit box)."""
    ious = []
    for i, s in enumerate(samples):
        fine, _ = normalize_mesh(load_mesh(s.fine))
        surface = sample_surface(fine, 20_480, seed=i)
        try:
            mesh = reconstruct(vae, surface.points, surface.normals, resolution=48, seed=i,
                               narrow_band=0.04)
        except Exception:   # an empty decode: the worst IoU
            ious.append(0.0)
            continue
        ious.append(compare_meshes(mesh, fine, n_points=METRIC_POINTS, seed=i).iou)
    return ious


def test_the_shipped_refiner_brings_the_samples_closer_to_fine(shipped):
    vae, refiner, samples = shipped
    ratio, per_family = refined_over_coarse(vae, refiner, samples)
    print(f"refined / coarse CD-L1 = {ratio:.3f}", per_family)
    assert len(samples) == 10
    assert ratio <= REFINED_OVER_COARSE_MAX, per_family
    assert sum(r < 1 for r in per_family.values()) >= 8, per_family   # not one family carrying it


def test_a_refiner_with_zero_velocity_fails_the_check(shipped, monkeypatch):
    vae, refiner, samples = shipped
    # every sampler asks predict (velocity is a thin wrapper of it): zero it, and nothing moves
    monkeypatch.setattr(refiner, "predict", lambda z, *a, **kw: torch.zeros_like(z))
    ratio, per_family = refined_over_coarse(vae, refiner, samples[::3])
    assert ratio > REFINED_OVER_COARSE_MAX, per_family


def test_the_shipped_vae_reconstructs_the_fine_samples(shipped):
    vae, _, samples = shipped
    ious = vae_fine_iou(vae, samples)
    print(f"VAE(fine) IoU mean {np.mean(ious):.3f}", np.round(ious, 3))
    assert np.mean(ious) >= VAE_IOU_FLOOR, ious


def test_a_vae_with_random_weights_fails_the_floor(shipped):
    vae, _, samples = shipped
    torch.manual_seed(0)
    broken = VecSetVAE(vae.config).eval()
    assert np.mean(vae_fine_iou(broken, samples[::3])) < VAE_IOU_FLOOR
