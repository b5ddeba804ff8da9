"""refine_mesh encodes its input once and scores the same encoding; the calibration lookup that
it and the held-out evaluation share."""

from pathlib import Path

import pytest
import trimesh

from dg3dlab import pipeline
from dg3dlab.geometry.io import normalize_mesh
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.refiner import ood
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.model import build_refiner_from_checkpoint
from dg3dlab.refiner.sampling import refine_latent
from dg3dlab.vae.train import build_vae_from_checkpoint

CHECKPOINTS = Path(__file__).resolve().parents[1] / "data_samples/checkpoints"
SETTINGS = RefineSettings(steps=2, resolution=24, n_points=3000)


@pytest.fixture(scope="module")
def shipped():
    vae, _ = build_vae_from_checkpoint(CHECKPOINTS / "vae_classroom.pt")
    refiner, _ = build_refiner_from_checkpoint(CHECKPOINTS / "refiner_classroom.pt", vae)
    return refiner, vae


def test_refine_mesh_encodes_once_and_gives_the_separate_paths_numbers(shipped, monkeypatch):
    """One VAE encoding per refinement; its OOD score is score_points' and its trajectory
    refine_latent's, each of which encodes the same samples on its own."""
    refiner, vae = shipped
    mesh = trimesh.creation.icosphere(3, radius=0.4)
    unit, _ = normalize_mesh(mesh)
    surface = sample_surface(unit, SETTINGS.n_points, seed=SETTINGS.seed)
    image, _ = pipeline.prompt_image(refiner, unit, None, SETTINGS.prompt_size)
    separate_score = ood.score_points(vae, surface.points, surface.normals, SETTINGS)
    separate_traj, _ = refine_latent(refiner, vae, surface.points, surface.normals, image, SETTINGS)
    calls = []
    encode = vae.encode
    monkeypatch.setattr(vae, "encode", lambda *a, **k: calls.append(1) or encode(*a, **k))
    result = pipeline.refine_mesh(refiner, vae, mesh, settings=SETTINGS)
    assert len(calls) == 1
    assert result.ood.score == separate_score
    assert (result.trajectory.states == separate_traj.states).all()
    assert result.image.shape == (SETTINGS.prompt_size,) * 2 + (3,)


def test_resolve_calibration_reads_every_form(shipped, tmp_path):
    _, vae = shipped
    assert pipeline.resolve_calibration is ood.resolve_calibration
    shipped_cal, where = ood.resolve_calibration(vae)
    assert shipped_cal is not None and where.endswith(ood.CALIBRATION_SUFFIX)
    assert ood.resolve_calibration(vae, None) == (None, "none given")
    assert ood.resolve_calibration(vae, shipped_cal) == (shipped_cal, "given")
    assert ood.resolve_calibration(vae, where)[0] == shipped_cal                     # a .ood.json
    assert ood.resolve_calibration(vae, CHECKPOINTS / "refiner_classroom.pt")[0] == shipped_cal
    # "auto" prefers the calibration beside the given refiner checkpoint
    other = ood.calibration_of([1.0, 2.0, 3.0], vae)
    ckpt = tmp_path / "refiner.pt"
    ood.save_calibration(other, ood.calibration_path(ckpt))
    assert ood.resolve_calibration(vae, "auto", ckpt)[0] == other
    assert ood.resolve_calibration(vae, ckpt)[0] == other


def test_a_calibration_naming_vae_chamfer_makes_refine_march_the_vae_reconstruction(shipped):
    """``vae_chamfer``: Chamfer-L1 of the marched VAE(input) against the unit-box input, computed
    from the encoding the flow starts from; refine_mesh reports it against the calibration's
    threshold."""
    from dg3dlab.metrics import compare_meshes
    from dg3dlab.vae.autoencoding import decode_mesh, encode_surface

    refiner, vae = shipped
    mesh = trimesh.creation.cylinder(radius=0.3, height=0.5)
    unit, _ = normalize_mesh(mesh)
    surface = sample_surface(unit, SETTINGS.n_points, seed=SETTINGS.seed)
    enc = encode_surface(vae, surface.points, surface.normals, seed=SETTINGS.seed)
    # at the calibration's 64³, whatever the refinement's resolution (SETTINGS: 24³)
    recon = decode_mesh(vae, enc.z, 64, enc.query_points, SETTINGS.narrow_band)
    by_hand = compare_meshes(recon, unit, n_points=ood.CHAMFER_POINTS, seed=0).chamfer_l1
    assert ood.score_mesh(vae, mesh, SETTINGS, "vae_chamfer") == pytest.approx(by_hand, rel=1e-9)
    assert 0 < by_hand < 0.1
    cal = ood.calibration_of([by_hand / 2, by_hand / 2], vae, percentile=50, name="vae_chamfer")
    result = pipeline.refine_mesh(refiner, vae, mesh, settings=SETTINGS, calibration=cal)
    assert result.ood.name == "vae_chamfer" and result.ood.score == pytest.approx(by_hand, rel=1e-9)
    assert result.ood.out_of_distribution
    with pytest.raises(ValueError, match="input mesh"):
        ood.score_points(vae, surface.points, surface.normals, SETTINGS, "vae_chamfer")
    with pytest.raises(ValueError, match="unknown score"):
        ood.input_score(vae, enc.z, enc.query_points, unit, surface.points, SETTINGS, "banana")
