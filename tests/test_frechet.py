import numpy as np
import pytest
import torch
import trimesh

from dg3dlab.core.errors import CheckpointError
from dg3dlab.experiments.frechet import (FDResult, HOGFeatures, MultiViewFeatures,
                                         feature_extractor, frechet_distance,
                                         frechet_distance_of_features, gaussian_of,
                                         kernel_inception_distance, kid_label_of, load_features,
                                         multiview_fd, multiview_kid, render_views, save_features)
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


def _brute_force_kid(x, y, degree, gamma, coef0):
    """The unbiased MMD² written out term by term with the polynomial kernel."""
    k = lambda a, b: (gamma * sum(ai * bi for ai, bi in zip(a, b)) + coef0) ** degree  # noqa: E731
    m, n = len(x), len(y)
    xx = sum(k(x[i], x[j]) for i in range(m) for j in range(m) if i != j) / (m * (m - 1))
    yy = sum(k(y[i], y[j]) for i in range(n) for j in range(n) if i != j) / (n * (n - 1))
    xy = sum(k(x[i], y[j]) for i in range(m) for j in range(n)) / (m * n)
    return xx + yy - 2 * xy


def test_kid_equals_the_brute_force_unbiased_mmd():
    rng = np.random.default_rng(0)
    for m, n, dim, degree, gamma, coef0 in ((5, 7, 3, 3, None, 1.0), (4, 4, 6, 2, 0.5, 0.0),
                                            (2, 9, 4, 3, None, 2.0)):
        x, y = rng.normal(size=(m, dim)), rng.normal(0.5, 1.3, size=(n, dim))
        ref = _brute_force_kid(x.tolist(), y.tolist(), degree, 1 / dim if gamma is None else gamma, coef0)
        got = kernel_inception_distance(x, y, degree, gamma, coef0)
        assert got == pytest.approx(ref, rel=1e-10, abs=1e-10)
    # the diagonal is left out: keeping it (the biased V-statistic) is a different number
    x = rng.normal(size=(6, 3))
    assert kernel_inception_distance(x, x) != pytest.approx(0, abs=1e-3)
    with pytest.raises(ValueError, match="at least 2"):
        kernel_inception_distance(x[:1], x)
    with pytest.raises(ValueError, match="features"):
        kernel_inception_distance(x, x[:, :2])


def _repeat(metric, repeats, n, dim, shift, seed):
    rng = np.random.default_rng(seed)
    v = np.array([metric(rng.normal(size=(n, dim)), rng.normal(shift, 1.0, size=(n, dim)))
                  for _ in range(repeats)])
    return v.mean(), v.std(ddof=1) / np.sqrt(repeats)


def test_kid_is_zero_in_expectation_for_one_distribution_and_positive_for_two():
    mean, sem = _repeat(kernel_inception_distance, 300, 20, 8, 0.0, seed=1)
    assert abs(mean) < 3 * sem
    shifted, shifted_sem = _repeat(kernel_inception_distance, 100, 20, 8, 0.5, seed=2)
    assert shifted > 10 * shifted_sem and shifted > 20 * abs(mean)


def test_kid_is_unbiased_where_fd_is_biased_at_12_samples_in_64_dims():
    # two samples of one Gaussian, N = 12 ≪ D = 64: the population value of both metrics is 0
    fd, fd_sem = _repeat(frechet_distance_of_features, 400, 12, 64, 0.0, seed=3)
    kid, kid_sem = _repeat(kernel_inception_distance, 400, 12, 64, 0.0, seed=3)
    # FD: mean far above 0 — about as large as its value for means a whole σ apart in each dim
    assert fd > 50 * fd_sem
    fd_shift, _ = _repeat(frechet_distance_of_features, 50, 12, 64, 1.0, seed=4)
    assert fd > 0.5 * fd_shift
    # KID: the mean over repeats is within its standard error of 0, and small next to the
    # value for a real difference
    assert abs(kid) < 3 * kid_sem
    kid_shift, _ = _repeat(kernel_inception_distance, 50, 12, 64, 1.0, seed=4)
    assert abs(kid) < 0.02 * kid_shift


def test_multiview_kid_beside_the_multiview_fd():
    rng = np.random.default_rng(5)
    a = MultiViewFeatures(rng.normal(size=(4, 10, 16)), "FD-HOG")
    b = MultiViewFeatures(rng.normal(0.4, 1.0, size=(4, 10, 16)), "FD-HOG")
    res = multiview_fd(a, b)
    # the FD fields are unchanged by KID's presence
    plain = [frechet_distance_of_features(fa, fb) for fa, fb in zip(a.features, b.features)]
    assert res.per_view == plain and res.mean == float(np.mean(plain)) and res.label == "FD-HOG"
    per_view = [kernel_inception_distance(fa, fb) for fa, fb in zip(a.features, b.features)]
    assert res.kid_per_view == per_view and res.kid == pytest.approx(np.mean(per_view), abs=1e-15)
    assert multiview_kid(a, b) == (res.kid, res.kid_per_view)
    assert res.kid_label == "KID-HOG" and FDResult(0.0, label="FID").kid_label == "KID"
    assert kid_label_of("FD-HOG") == "KID-HOG"
    without = multiview_fd(a, b, kid=False)
    assert without.kid is None and without.kid_per_view == [] and without.mean == res.mean
    one = multiview_fd(a.subset([0]), b)
    assert one.kid is None and one.per_view
    assert a.subset([2, 2]).features.shape == (4, 2, 16) and a.n_shapes == 10


def test_saved_features_load_back_as_float32_with_their_label(tmp_path):
    features = MultiViewFeatures(np.random.default_rng(0).normal(size=(3, 5, 7)), "FD-HOG")
    save_features(tmp_path / "f.npz", features)
    back = load_features(tmp_path / "f.npz")
    assert back.label == "FD-HOG" and back.features.dtype == np.float32
    assert np.array_equal(back.features, features.features.astype(np.float32))
    assert load_features(tmp_path / "absent.npz") is None
