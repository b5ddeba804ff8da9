import numpy as np
import pytest
import trimesh

from dg3dlab.metrics import compare_meshes, point_metrics, volume_iou


def brute_nn(a, b):
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    return d.min(1), d.argmin(1)


def test_point_metrics_match_brute_force():
    rng = np.random.default_rng(0)
    a, b = rng.random((300, 3)), rng.random((250, 3))
    na = rng.normal(size=(300, 3)); na /= np.linalg.norm(na, axis=1, keepdims=True)
    nb = rng.normal(size=(250, 3)); nb /= np.linalg.norm(nb, axis=1, keepdims=True)
    m = point_metrics(a, na, b, nb, tau=0.05)
    dab, iab = brute_nn(a, b)
    dba, iba = brute_nn(b, a)
    assert m["chamfer_l1"] == pytest.approx(0.5 * (dab.mean() + dba.mean()))
    assert m["chamfer_l2"] == pytest.approx(0.5 * ((dab ** 2).mean() + (dba ** 2).mean()))
    p, r = (dab < 0.05).mean(), (dba < 0.05).mean()
    assert m["fscore"] == pytest.approx(2 * p * r / (p + r))
    nc = 0.5 * (np.abs((na * nb[iab]).sum(1)).mean() + np.abs((nb * na[iba]).sum(1)).mean())
    assert m["normal_consistency"] == pytest.approx(nc)


def test_identical_shapes_score_perfectly_and_offset_spheres_closed_form():
    sphere = trimesh.creation.icosphere(5, radius=0.3)
    same = compare_meshes(sphere, sphere, n_points=20000)
    assert same.fscore > 0.99 and same.chamfer_l1 < 0.005 and same.iou > 0.99  # sampling noise only
    bigger = trimesh.creation.icosphere(5, radius=0.32)
    m = compare_meshes(bigger, sphere, n_points=20000)
    assert m.chamfer_l1 == pytest.approx(0.02, abs=0.0015)  # concentric: every distance is 0.02
    assert m.fscore < 0.05                                  # τ = 0.01 < 0.02
    assert m.iou == pytest.approx((0.3 / 0.32) ** 3, abs=0.01)


def test_volume_iou_of_half_overlapping_boxes():
    a = lambda p: (np.abs(p) < 0.25).all(1)                          # noqa: E731
    b = lambda p: (np.abs(p - [0.25, 0, 0]) < 0.25).all(1)           # noqa: E731
    assert volume_iou(a, b, n=200_000) == pytest.approx(1 / 3, abs=0.01)


def test_wide_fscore_matches_brute_force_and_orders_with_tau():
    rng = np.random.default_rng(1)
    a, b = rng.random((200, 3)) * 0.1, rng.random((180, 3)) * 0.1
    n = np.tile([0.0, 0.0, 1.0], (200, 1)); nb = np.tile([0.0, 0.0, 1.0], (180, 1))
    m = point_metrics(a, n, b, nb, tau=0.01)
    dab, _ = brute_nn(a, b)
    dba, _ = brute_nn(b, a)
    p, r = (dab < 0.02).mean(), (dba < 0.02).mean()
    assert m["fscore_02"] == pytest.approx(2 * p * r / (p + r))
    assert m["fscore_02"] >= m["fscore"]
    # concentric spheres 0.015 apart: no point within 0.01, every point within 0.02
    big, small = trimesh.creation.icosphere(5, radius=0.315), trimesh.creation.icosphere(5, radius=0.3)
    c = compare_meshes(big, small, n_points=20000)
    assert c.fscore < 0.05 and c.fscore_02 > 0.95
    assert c.chamfer_l2 == pytest.approx(0.015 ** 2, rel=0.15)


def test_a_reused_reference_gives_exactly_the_from_scratch_metrics():
    from dg3dlab.metrics import Reference, compare_meshes

    gt = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    preds = [trimesh.creation.box(extents=(0.5, 0.4, 0.6)),
             trimesh.creation.icosphere(subdivisions=2, radius=0.28)]
    ref = Reference.of(gt, n_points=4000, seed=7)
    for pred in preds:
        scratch = compare_meshes(pred, gt, n_points=4000, seed=7).as_dict()
        reused = compare_meshes(pred, reference=ref).as_dict()
        assert reused == scratch
    # an exact occupancy for the reference is used, as without a reference
    exact = lambda p: np.linalg.norm(p, axis=1) < 0.3   # noqa: E731
    assert (compare_meshes(preds[1], reference=Reference.of(gt, 4000, 7, gt_inside=exact)).as_dict()
            == compare_meshes(preds[1], gt, n_points=4000, seed=7, gt_inside=exact).as_dict())
    with pytest.raises(ValueError):
        compare_meshes(preds[0])
