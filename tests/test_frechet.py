import numpy as np
import pytest
import torch
import trimesh

from dg3dlab.core.errors import CheckpointError
from dg3dlab.experiments.frechet import (HOGFeatures, MultiViewFeatures, feature_extractor,
                                         frechet_distance, frechet_distance_of_features,
                                         gaussian_of, multiview_fd, render_views)
from dg3dlab.experiments.inception import InceptionV3Features, load_inception


def test_frechet_distance_closed_forms():
    d = 4
    eye = np.eye(d)
    # equal Gaussians → 0; shifted means → squared shift; isotropic scales → d (s_a - s_b)²
    assert frechet_distance(np.zeros(d), eye, np.zeros(d), eye) == pytest.approx(0, abs=1e-9)
    mu = np.array([1.0, 2.0, 0.0, 0.0])
    assert frechet_distance(mu, eye, np.zeros(d), eye) == pytest.approx(5.0)
    assert frechet_distance(np.zeros(d), 4 * eye, np.zeros(d), 9 * eye) == pytest.approx(d * (2 - 3) ** 2)


def test_feature_form_equals_the_covariance_form_for_few_samples():
    rng = np.random.default_rng(0)
    for na, nb, dim in ((7, 9, 50), (30, 40, 5), (2, 3, 10)):
        a, b = rng.normal(size=(na, dim)), rng.normal(size=(nb, dim)) * 1.5 + 0.3
        ref = frechet_distance(*gaussian_of(a), *gaussian_of(b))
        assert frechet_distance_of_features(a, b) == pytest.approx(ref, rel=1e-6, abs=1e-8)
    assert frechet_distance_of_features(a, a) == pytest.approx(0, abs=1e-8)


def test_render_views_and_hog_fd_orders_shapes():
    sphere = trimesh.creation.icosphere(3, radius=0.3)
    views = render_views(sphere, resolution=64, n_views=20)
    assert views.shape == (20, 64, 64) and views.min() >= 0 and views.max() <= 1
    # a sphere looks the same from every vertex of the dodecahedron
    assert np.abs(views - views[0]).mean() < 0.01
    box = trimesh.creation.box((0.5, 0.5, 0.5))
    hog = HOGFeatures(size=64)
    spheres = [trimesh.creation.icosphere(3, radius=r) for r in (0.28, 0.3, 0.32)]
    boxes = [trimesh.creation.box((s, s, s)) for s in (0.45, 0.5, 0.55)]
    f = lambda ms: MultiViewFeatures.of(ms, hog, resolution=64, n_views=4)  # noqa: E731
    near = multiview_fd(f(spheres), f([trimesh.creation.icosphere(3, radius=r) for r in (0.29, 0.31, 0.3)]))
    far = multiview_fd(f(spheres), f(boxes))
    assert near.label == "FD-HOG" and len(far.per_view) == 4
    assert far.mean > 5 * near.mean
    assert box.is_watertight


def test_inception_matches_torchvision_size_and_loads_from_a_file(tmp_path):
    # torchvision documents inception_v3 at 27,161,264 parameters, 3,326,696 of them in AuxLogits
    net = InceptionV3Features(fid_variant=False, num_classes=1000)
    assert sum(p.numel() for p in net.parameters()) == 27_161_264 - 3_326_696
    torch.manual_seed(0)
    fid_net = InceptionV3Features().eval()
    path = tmp_path / "pt_inception.pth"
    torch.save(fid_net.state_dict(), path)
    loaded = load_inception(path)
    x = torch.rand(1, 3, 128, 128)
    with torch.no_grad():
        assert torch.allclose(loaded(x), fid_net(x))
        assert loaded(x).shape == (1, 2048)
    extractor = feature_extractor("inception", path)
    assert extractor.label == "FID"
    assert extractor(np.random.default_rng(0).random((2, 64, 64))).shape == (2, 2048)


def test_inception_loading_errors(tmp_path):
    with pytest.raises(CheckpointError, match="no Inception-v3 weights"):
        load_inception(tmp_path / "missing.pth")
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_inception(junk)
    other = tmp_path / "other.pth"
    torch.save({"weight": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match="not Inception-v3"):
        load_inception(other)
    with pytest.raises(ValueError, match="--inception"):
        feature_extractor("inception")
