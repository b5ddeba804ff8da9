"""Shared fixtures: a corpus of bad (and awkward-but-valid) mesh files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh


def _write(path: Path, data: bytes | str) -> Path:
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


@pytest.fixture(scope="session")
def bad_meshes(tmp_path_factory) -> dict[str, tuple[Path, str]]:
    """name → (path, name of the expected error class in dg3dlab.core.errors)."""
    d = tmp_path_factory.mktemp("bad")
    box = trimesh.creation.box()
    ply_bytes = trimesh.exchange.ply.export_ply(box, encoding="binary")
    png = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4
    cases = {
        "missing": (d / "nope.obj", "MissingPathError"),
        "directory": ((d / "folder.obj"), "IsADirectoryMeshError"),
        "zero_byte": (_write(d / "empty.ply", b""), "EmptyFileError"),
        "unsupported": (_write(d / "mesh.xyz", "1 2 3\n"), "UnsupportedFormatError"),
        "no_extension": (_write(d / "mesh", "v 0 0 0\n"), "UnsupportedFormatError"),
        "png_renamed": (_write(d / "image.obj", png), "NotAMeshError"),
        "png_as_ply": (_write(d / "image.ply", png), "NotAMeshError"),
        "text_as_stl": (_write(d / "notes.stl", "hello, this is not a mesh\n" * 3), "NotAMeshError"),
        "random_bytes": (_write(d / "noise.glb", np.random.default_rng(0).bytes(3000)), "NotAMeshError"),
        "text_as_obj": (_write(d / "essay.obj", "Lorem ipsum dolor sit amet\n" * 20), "NotAMeshError"),
        "truncated_ply": (_write(d / "cut.ply", ply_bytes[: len(ply_bytes) * 2 // 3]), "TruncatedFileError"),
        "truncated_stl": (_write(d / "cut.stl", trimesh.exchange.stl.export_stl(box)[:300]), "TruncatedFileError"),
        "point_cloud_ply": (_write(d / "cloud.ply",
                                   "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                                   "property float y\nproperty float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n"),
                            "NoFacesError"),
        "point_cloud_obj": (_write(d / "cloud.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"), "NoFacesError"),
        "nan_vertices": (_write(d / "nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"), "NonFiniteVerticesError"),
        "inf_vertices": (_write(d / "inf.obj", "v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n"), "NonFiniteVerticesError"),
        "degenerate": (_write(d / "flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 2\n"), "DegenerateMeshError"),
        "index_out_of_range": (_write(d / "badidx.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n"), "FaceIndexError"),
        "not_off": (_write(d / "fake.off", "hello\n"), "NotAMeshError"),
        "ply_bad_count": (_write(d / "count.ply", "ply\nformat binary_little_endian 1.0\nelement vertex abc\n"
                                                  "property float x\nend_header\n"), "NotAMeshError"),
        "ply_bare_property": (_write(d / "prop.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty\n"
                                                     "end_header\n"), "NotAMeshError"),
        "coordinates_1e200": (_write(d / "far.obj", "v 1e200 0 0\nv 0 1e200 0\nv 0 0 1e200\nv 0 0 0\n"
                                                    "f 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"),
                              "NonFiniteVerticesError"),
    }
    (d / "folder.obj").mkdir()
    return cases


@pytest.fixture(scope="session")
def awkward_valid_meshes(tmp_path_factory) -> dict[str, Path]:
    """Files a robust tool must accept."""
    d = tmp_path_factory.mktemp("awkward")
    box = trimesh.creation.box()
    quads = ("# a cube made of quads\r\nv -1 -1 -1\r\nv 1 -1 -1\r\nv 1 1 -1\r\nv -1 1 -1\r\n"
             "v -1 -1 1\r\nv 1 -1 1\r\nv 1 1 1\r\nv -1 1 1\r\n# faces\r\n"
             "f 1 4 3 2\r\nf 5 6 7 8\r\nf 1 2 6 5\r\nf 2 3 7 6\r\nf 3 4 8 7\r\nf 4 1 5 8\r\n")
    two = trimesh.util.concatenate([box, box.copy().apply_translation([3, 0, 0])])
    scene = trimesh.Scene([box, trimesh.creation.icosphere().apply_translation([0, 3, 0])])
    files = {
        "quads_crlf_comments": _write(d / "quads.obj", quads),
        "upper_case_extension": _write(d / "BOX.PLY", trimesh.exchange.ply.export_ply(box)),
        "spaces in name": _write(d / "my box file.stl", trimesh.exchange.stl.export_stl(box)),
        "two_bodies": _write(d / "two.off", trimesh.exchange.off.export_off(two)),
        "scene_glb": _write(d / "scene.glb", scene.export(file_type="glb")),
        "huge_coordinates": _write(d / "huge.ply", trimesh.exchange.ply.export_ply(
            trimesh.Trimesh(box.vertices * 1e7 + 3e7, box.faces))),
        "tiny_coordinates": _write(d / "tiny.ply", trimesh.exchange.ply.export_ply(
            trimesh.Trimesh(box.vertices * 1e-7, box.faces))),
        "single_triangle": _write(d / "tri.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
        "ply_long_header": _write(d / "comments.ply", trimesh.exchange.ply.export_ply(box, encoding="ascii")
                                  .replace(b"1.0\n", b"1.0\n" + b"comment a long provenance line\n" * 200, 1)),
    }
    return files


@pytest.fixture(scope="session")
def smoke_pairs(tmp_path_factory) -> Path:
    """Six smoke-preset pairs (4 train / 2 held-out or so), made once per test session."""
    from dg3dlab.data.config import pair_preset
    from dg3dlab.data.pairs import generate_pairs

    root = tmp_path_factory.mktemp("smoke_pairs")
    generate_pairs(root, 6, seed=0, config=pair_preset("smoke"), progress=False)
    return root


@pytest.fixture(scope="session")
def smoke_vae(smoke_pairs, tmp_path_factory):
    """(model, checkpoint path) of a smoke VAE trained 12 steps on ``smoke_pairs``."""
    from dataclasses import replace

    from dg3dlab.vae.train import build_vae_from_checkpoint, train_vae
    from dg3dlab.vae.config import vae_presets

    model_cfg, train_cfg = vae_presets("smoke")
    train_cfg = replace(train_cfg, steps=12, eval_every=6, checkpoint_every=6)
    out = tmp_path_factory.mktemp("smoke_vae") / "vae.pt"
    train_vae(out, model_cfg, train_cfg, smoke_pairs, progress=False)
    return build_vae_from_checkpoint(out)[0], out
