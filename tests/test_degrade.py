import numpy as np
import pytest

from dg3dlab.data.config import pair_preset
from dg3dlab.data.degrade import (DEGRADATIONS, SparseViewParams, carve, degrade,
                                  degradation_params, depth_map, sdf_on_cells)
from dg3dlab.data.pairs import make_fine, pair_seed
from dg3dlab.metrics import compare_meshes


def sphere_sdf(p):
    return np.linalg.norm(p, axis=1) - 0.3


def test_depth_map_of_a_sphere_closed_form():
    res, extent = 40, 1.0
    grid = sdf_on_cells(sphere_sdf, res, extent)
    d = depth_map(grid, axis=0, positive_side=True)          # camera on +x, looking at −x
    h = extent / res
    c = -extent / 2 + (np.arange(res) + 0.5) * h
    y, z = np.meshgrid(c, c, indexing="ij")
    r2 = 0.09 - y ** 2 - z ** 2
    hit = r2 > (0.01 ** 2)
    # index along the ray t ↔ x = c[res-1-t]; first surface at x = sqrt(r2)
    expected = (c[-1] - np.sqrt(np.maximum(r2, 0))) / h
    assert np.isinf(d[~(r2 > 0)]).all()
    assert np.abs(d[hit] - expected[hit]).max() < 0.35       # sub-cell accurate (linear interp)


def test_carving_with_exact_depths_recovers_a_convex_shape():
    res = 40
    grid = sdf_on_cells(sphere_sdf, res, 1.0)
    views = SparseViewParams().views
    occupied = carve([depth_map(grid, a, s) for a, s in views], views, res)
    truth = grid < 0
    iou = (occupied & truth).sum() / (occupied | truth).sum()
    assert iou > 0.9 and (truth & ~occupied).sum() < 0.02 * truth.sum()  # a hull never cuts in


@pytest.fixture(scope="module")
def gear():
    rng = pair_seed(0, 2)
    _shape, fine, _norm, sdf = make_fine("gear", rng, pair_preset("classroom"))
    return fine, sdf


@pytest.mark.parametrize("name", sorted(DEGRADATIONS))
def test_degradations_stay_in_frame_and_are_deterministic(name, gear):
    fine, sdf = gear
    a = degrade(name, fine, sdf, seed=3)
    b = degrade(name, fine, sdf, seed=3)
    assert np.array_equal(a.vertices, b.vertices)
    assert np.abs(a.bounds - fine.bounds).max() < 0.08   # same frame, same place, same size
    assert degradation_params(name)  # documented defaults for the manifest


def test_sparse_view_default_removes_detail_but_keeps_the_shape():
    """The foundation's severity bar, on four families: F@0.01 in [0.3, 0.6], IoU ≥ 0.8 on average."""
    config = pair_preset("classroom")
    f_scores, ious = [], []
    for index, family in enumerate(("gear", "vase", "barrel", "heat_sink")):
        _shape, fine, _norm, sdf = make_fine(family, pair_seed(0, index), config)
        coarse = degrade("sparse_view", fine, sdf, seed=index)
        m = compare_meshes(coarse, fine, n_points=30000, gt_inside=lambda p: sdf(p) < 0)
        f_scores.append(m.fscore)
        ious.append(m.iou)
    assert 0.3 <= np.mean(f_scores) <= 0.6, f_scores
    assert np.mean(ious) >= 0.8 and min(ious) > 0.65, ious


def test_noise_changes_with_seed(gear):
    fine, sdf = gear
    a, b = (degrade("sparse_view", fine, sdf, seed=s) for s in (0, 1))
    assert len(a.vertices) != len(b.vertices) or not np.array_equal(a.vertices, b.vertices)


def test_unknown_degradation():
    with pytest.raises(ValueError, match="sparse_view"):
        degrade("blur", None)


# ---------------------------------------------------------------------------- thin or open input
def _thin_tube(radius: float = 0.005):
    """A tube of length 1, by default of radius 0.005: thinner than every degradation grid."""
    import trimesh
    return trimesh.creation.cylinder(radius=radius, height=1.0, sections=16)


@pytest.mark.parametrize("name", ["sparse_view", "lowres"])
def test_a_part_thinner_than_the_grid_gets_a_message_that_says_so(name):
    from dg3dlab.data.degrade import NothingLeftError
    from dg3dlab.geometry.grid import EmptySurfaceError

    with pytest.raises(NothingLeftError) as err:
        degrade(name, _thin_tube())
    msg = str(err.value)
    assert isinstance(err.value, EmptySurfaceError)      # callers that skip empty surfaces still do
    assert "thinner than" in msg and "of the unit box" in msg and "--method taubin" in msg
    assert "field spans" not in msg and "\n" not in msg


@pytest.mark.parametrize("radius, grid", [(0.005, "carving grid"), (0.012, "reconstruction grid")])
def test_sparse_view_says_which_grid_lost_the_part(radius, grid):
    # 0.005: between the carving samples; 0.012: carved, then averaged and blurred away
    with pytest.raises(ValueError, match=f"thinner than the {grid}"):
        degrade("sparse_view", _thin_tube(radius))


def test_an_open_sheet_is_called_open():
    import trimesh

    box = trimesh.creation.box()
    box.update_faces(box.face_normals[:, 2] < 0.5)        # no top face: a hole in the surface
    box.apply_scale([1.0, 1.0, 0.02])
    with pytest.raises(ValueError, match="the mesh is open"):
        degrade("sparse_view", box)


def test_cli_degrade_of_a_thin_tube_exits_2_with_one_line(tmp_path, capsys):
    from dg3dlab.cli import main

    path = tmp_path / "tube.stl"
    _thin_tube().export(path)
    assert main(["degrade", str(path), "-o", str(tmp_path / "out.obj")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dg3dlab: error: sparse_view left nothing to mesh")
    assert "thinner than the carving grid" in err[0] and "field spans" not in err[0]
    assert not (tmp_path / "out.obj").exists()
