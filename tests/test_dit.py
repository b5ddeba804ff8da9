"""The DiT velocity network and the image-prompt encoders."""

import numpy as np
import pytest
import torch

from dg3dlab.core.errors import CheckpointError
from dg3dlab.refiner.flow import euler
from dg3dlab.refiner.dit import build_dit, timestep_features
from dg3dlab.geometry.render import Camera, front_camera
from dg3dlab.refiner.image_encoder import (DinoV2Encoder, PatchImageEncoder, load_dinov2,
                                           project_to_image)


@pytest.fixture()
def inputs():
    g = torch.Generator().manual_seed(0)
    z = torch.randn(2, 32, 8, generator=g)
    image = torch.randn(2, 64, 32, generator=g)
    return z, image


def test_untrained_dit_predicts_zero_so_sampling_returns_the_coarse_latent(inputs):
    z, image = inputs
    model = build_dit("smoke")
    v = model(z, torch.rand(2), image)
    assert v.shape == z.shape and torch.count_nonzero(v) == 0
    out = euler(lambda x, t: model(x, t, image), z, 5).final
    torch.testing.assert_close(out, z)


def _perturb(model):
    torch.manual_seed(1)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model


def test_dit_is_permutation_equivariant_without_token_positions(inputs):
    z, image = inputs
    model = _perturb(build_dit("smoke")).eval()
    perm = torch.randperm(z.shape[1])
    t = torch.tensor([0.3, 0.9])
    v = model(z, t, image)
    torch.testing.assert_close(model(z[:, perm], t, image), v[:, perm], atol=1e-5, rtol=1e-4)
    # With the learned index embedding the token order matters.
    pos = _perturb(build_dit("smoke", token_positions=True)).eval()
    assert not torch.allclose(pos(z[:, perm], t, image), pos(z, t, image)[:, perm], atol=1e-4)


def test_condition_changes_the_output_and_time_matters(inputs):
    z, image = inputs
    model = _perturb(build_dit("smoke")).eval()
    t = torch.tensor([0.5, 0.5])
    assert not torch.allclose(model(z, t, image), model(z, t, torch.zeros_like(image)))
    assert not torch.allclose(model(z, t, image), model(z, t + 0.3, image))


def test_coarse_conditioned_dit_needs_coarse_tokens(inputs):
    z, image = inputs
    model = _perturb(build_dit("smoke", coarse_condition=True, image_dim=0)).eval()
    with pytest.raises(ValueError, match="coarse_tokens"):
        model(z, torch.rand(2))
    a = model(z, torch.full((2,), 0.5), coarse_tokens=z)
    b = model(z, torch.full((2,), 0.5), coarse_tokens=z.flip(1).contiguous() * 2)
    assert not torch.allclose(a, b)


def test_zero_initialised_dit_still_learns(inputs):
    z, image = inputs
    model = build_dit("smoke")
    opt = torch.optim.Adam(model.parameters(), 1e-2)
    target = torch.ones_like(z)
    first = None
    for _ in range(30):
        loss = (model(z, torch.rand(2), image) - target).pow(2).mean()
        first = float(loss.detach()) if first is None else first
        opt.zero_grad(); loss.backward(); opt.step()
    assert float(loss.detach()) < 0.5 * first


def test_timestep_features():
    f = timestep_features(torch.tensor([0.0, 1.0]), 8)
    assert f.shape == (2, 8)
    torch.testing.assert_close(f[0], torch.tensor([1.0] * 4 + [0.0] * 4))


def test_patch_image_encoder_shapes_and_uint8_input():
    enc = PatchImageEncoder(dim=16, image_size=32)
    img = torch.randint(0, 255, (3, 128, 128, 3), dtype=torch.uint8)
    assert enc(img).shape == (3, 16, 16)


def test_dinov2_loader_round_trip(tmp_path):
    torch.manual_seed(0)
    ref = DinoV2Encoder(dim=64, depth=2, heads=1, patch=14, grid=4, registers=4, image_size=56)
    with torch.no_grad():
        for p in ref.parameters():
            p.normal_(0, 0.1)
    path = tmp_path / "dinov2_tiny.pth"
    torch.save(ref.state_dict(), path)
    model = load_dinov2(path, image_size=56)
    assert model.dim == 64 and len(model.blocks) == 2 and model.registers == 4
    img = torch.randint(0, 255, (2, 60, 60, 3), dtype=torch.uint8)
    out = model(img)
    assert out.shape == (2, 1 + 16, 64)
    torch.testing.assert_close(out, ref(img))
    assert not any(p.requires_grad for p in model.parameters())
    # A larger image resamples the position grid instead of failing.
    assert load_dinov2(path, image_size=112)(img).shape == (2, 1 + 64, 64)


def test_dinov2_loader_errors(tmp_path):
    with pytest.raises(CheckpointError, match="no DINOv2 weights"):
        load_dinov2(tmp_path / "missing.pth")
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_dinov2(bad)
    other = tmp_path / "other.pth"
    torch.save({"weight": torch.zeros(2)}, other)
    with pytest.raises(CheckpointError, match="not a DINOv2 state dict"):
        load_dinov2(other)


@pytest.mark.parametrize("camera", [
    front_camera(resolution=128),
    Camera(position=(1.0, 0.7, 1.5), resolution=77),
    Camera(position=(0.4, -1.1, 1.2), projection="orthographic", ortho_extent=1.3, resolution=50),
])
def test_project_to_image_matches_the_renderers_camera(camera):
    """Normalised grid coordinates = (2·pixel + 1) / S − 1 of Camera.project, for any camera."""
    points = np.random.default_rng(0).uniform(-0.5, 0.5, (40, 3))
    uv, _ = camera.project(points)
    expected = (2 * uv + 1) / camera.resolution - 1
    got = project_to_image(torch.from_numpy(points)[None], camera)[0].numpy()
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_points_behind_the_camera_fall_outside_the_image():
    camera = front_camera()
    uv = project_to_image(torch.tensor([[[0.1, 0.1, 3.0]]]), camera)       # camera sits at z = 2
    assert float(uv.abs().min()) > 1


def test_pixel_features_read_the_pixel_a_point_lands_on():
    """At a pixel centre, bilinear sampling returns exactly that pixel's value; outside: zeros."""
    encoder = PatchImageEncoder(dim=16, image_size=32)
    image = torch.full((1, 32, 32, 3), 255, dtype=torch.uint8)
    image[0, 5, 20] = torch.tensor([0, 51, 102], dtype=torch.uint8)       # row 5, column 20
    centre = lambda col, row: [(2 * col + 1) / 32 - 1, (2 * row + 1) / 32 - 1]  # noqa: E731
    uv = torch.tensor([[centre(20, 5), centre(3, 3), [1.5, 0.0]]])          # (1, 3, 2)
    with torch.no_grad():
        feats = encoder.pixel_features(encoder.feature_maps(image), uv)  # (1, 3, pixel_dim)
    assert feats.shape == (1, 3, encoder.pixel_dim)
    rgb = feats[0, :, :3]
    torch.testing.assert_close(rgb[0], torch.tensor([0.0, 0.2, 0.4]) * 2 - 1)
    torch.testing.assert_close(rgb[1], torch.ones(3))                     # white background
    assert float(feats[0, 2].abs().max()) == 0.0                          # outside the frame
    assert feats[0, 0, 3:].sub(feats[0, 1, 3:]).abs().max() > 0           # conv maps differ too
