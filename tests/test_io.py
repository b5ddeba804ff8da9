import numpy as np
import pytest
import trimesh

from dg3dlab.core import errors
from dg3dlab.geometry.io import Normalization, load_mesh, normalize_mesh, save_mesh, validate_mesh


def test_every_bad_input_has_its_own_error(bad_meshes):
    seen = set()
    for name, (path, expected) in bad_meshes.items():
        with pytest.raises(errors.MeshError) as info:
            load_mesh(path)
        assert type(info.value).__name__ == expected, (name, type(info.value), info.value)
        msg = str(info.value)
        assert "\n" not in msg and 0 < len(msg) < 300, (name, msg)
        assert str(path) in msg, (name, msg)
        seen.add(expected)
    assert len(seen) == 10  # one class per kind of problem (TooLarge: next test)


def test_too_many_faces_is_refused(tmp_path):
    path = save_mesh(trimesh.creation.icosphere(subdivisions=3), tmp_path / "ball.ply")  # 1280 faces
    with pytest.raises(errors.TooLargeMeshError, match="1,280 faces exceeds the limit of 1,000"):
        load_mesh(path, max_faces=1000)
    assert len(load_mesh(path).faces) == 1280


def test_awkward_valid_files_load(awkward_valid_meshes):
    for name, path in awkward_valid_meshes.items():
        mesh = load_mesh(path)
        assert len(mesh.faces) > 0 and np.isfinite(mesh.vertices).all(), name
    quads = load_mesh(awkward_valid_meshes["quads_crlf_comments"])
    assert len(quads.faces) == 12 and quads.is_watertight
    scene = load_mesh(awkward_valid_meshes["scene_glb"])  # box + sphere merged into one mesh
    assert len(scene.split(only_watertight=False)) == 2


def test_validate_drops_degenerate_faces_and_keeps_good_ones():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], float)
    mesh = validate_mesh(trimesh.Trimesh(v, [[0, 1, 2], [0, 1, 3]], process=False))
    assert len(mesh.faces) == 1 and len(mesh.vertices) == 3


@pytest.mark.parametrize("scale", [1e-7, 1.0, 1e7])
def test_normalize_to_unit_box_and_back(scale):
    rng = np.random.default_rng(1)
    mesh = trimesh.Trimesh(rng.normal(size=(50, 3)) * scale * np.array([1, 3, 0.5]) + 5 * scale,
                           rng.integers(0, 50, (80, 3)), process=False)
    unit, norm = normalize_mesh(mesh)
    lo, hi = unit.bounds
    assert np.isclose((hi - lo).max(), 1.0) and np.allclose((lo + hi) / 2, 0, atol=1e-9)
    assert np.allclose(norm.inverse(unit.vertices), mesh.vertices, rtol=1e-9, atol=1e-9 * scale)
    assert np.allclose(norm.inverse_mesh(unit).vertices, mesh.vertices, atol=1e-9 * scale)


def test_normalization_apply_inverse_closed_form():
    norm = Normalization(center=(1.0, 2.0, 3.0), scale=0.5)
    assert np.allclose(norm.apply([[3.0, 2.0, 1.0]]), [[1.0, 0.0, -1.0]])
    assert np.allclose(norm.inverse([[1.0, 0.0, -1.0]]), [[3.0, 2.0, 1.0]])


@pytest.mark.parametrize("ext", [".obj", ".ply", ".stl", ".off", ".glb"])
def test_save_load_round_trip_every_format(tmp_path, ext):
    box = trimesh.creation.box(extents=(1, 2, 3))
    path = save_mesh(box, tmp_path / f"box{ext}")
    back = load_mesh(path)
    assert np.isclose(back.volume, 6.0) and np.allclose(back.bounds, box.bounds)
    assert [p.name for p in tmp_path.iterdir()] == [f"box{ext}"]  # no temp file left


def test_save_refuses_unknown_extension_and_writes_nothing(tmp_path):
    with pytest.raises(errors.UnsupportedFormatError):
        save_mesh(trimesh.creation.box(), tmp_path / "box.xyz")
    assert list(tmp_path.iterdir()) == []
