"""The whole bad-input corpus through `dg3dlab refine` (and the API): a broken file gives one
readable line, exit 2, no traceback and no output file; an awkward-but-valid one is refined."""

import struct
import zlib
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from dg3dlab.core import errors
from dg3dlab.core.checkpoint import load_checkpoint, save_checkpoint
from dg3dlab.cli import main
from dg3dlab.geometry.io import load_mesh, signed_volume
from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS
from dg3dlab.refiner.train import train_flow


@pytest.fixture(scope="module")
def refiner_ckpt(smoke_vae, smoke_pairs, tmp_path_factory):
    cfg = replace(FLOW_TRAIN_PRESETS["smoke"], steps=4, eval_every=4, checkpoint_every=4)
    out = tmp_path_factory.mktemp("refiner") / "refiner.pt"
    train_flow(out, smoke_vae[0], smoke_pairs, cfg, dit_preset="smoke", progress=False)
    return out


def _refine(src, out, refiner_ckpt, vae_ckpt, *extra):
    return main(["refine", str(src), "-o", str(out), "--ckpt", str(refiner_ckpt), "--vae", str(vae_ckpt),
                 "--steps", "1", "--resolution", "24", "--quiet", *map(str, extra)])


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dg3dlab: error: ") and "Traceback" not in err, err
    return lines[0]


def test_every_bad_mesh_through_refine(bad_meshes, refiner_ckpt, smoke_vae, tmp_path, capsys):
    capsys.readouterr()
    for name, (path, expected) in bad_meshes.items():
        out = tmp_path / f"{name}-refined.obj"
        assert _refine(path, out, refiner_ckpt, smoke_vae[1]) == 2, name
        _one_error_line(capsys)
        assert not out.exists(), name
        with pytest.raises(getattr(errors, expected)):   # the API raises the named error
            load_mesh(path)
    assert not list(tmp_path.iterdir())                   # no temp files left either


def test_awkward_valid_meshes_are_refined_in_their_own_frame(awkward_valid_meshes, refiner_ckpt,
                                                             smoke_vae, tmp_path, capsys):
    for name, path in awkward_valid_meshes.items():
        out = tmp_path / f"{name.replace(' ', '_')}-refined.ply"
        assert _refine(path, out, refiner_ckpt, smoke_vae[1]) == 0, (name, capsys.readouterr().err)
        src = load_mesh(path)
        if out.exists():   # a 4-step smoke refiner may decode an empty surface: no file then
            got = trimesh.load(out, process=False)
            scale = float(src.extents.max())
            assert np.abs(got.bounds.mean(0) - src.bounds.mean(0)).max() < 0.5 * scale, name
            assert got.extents.max() < 2.0 * scale, name


def test_open_and_inside_out_surfaces_are_handled(refiner_ckpt, smoke_vae, tmp_path, capsys):
    box = trimesh.creation.box()
    inside_out = trimesh.Trimesh(box.vertices, box.faces[:, ::-1])
    assert signed_volume(inside_out) < 0
    inside_out.export(tmp_path / "inside_out.obj")
    assert signed_volume(load_mesh(tmp_path / "inside_out.obj")) > 0   # turned outside-out on load
    open_box = trimesh.Trimesh(box.vertices, box.faces[2:])            # one side missing
    open_box.export(tmp_path / "open.stl")
    for src in ("inside_out.obj", "open.stl"):
        assert _refine(tmp_path / src, tmp_path / f"{src}.out.ply", refiner_ckpt, smoke_vae[1]) == 0, \
            capsys.readouterr().err


def test_bad_image_and_bad_checkpoints_through_refine(refiner_ckpt, smoke_vae, tmp_path, capsys):
    src = tmp_path / "ball.ply"
    trimesh.creation.icosphere(3).export(src)
    out = tmp_path / "out.obj"
    capsys.readouterr()
    cases = {}
    (tmp_path / "photo.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)          # truncated image
    cases["bad prompt image"] = ["--image", tmp_path / "photo.png"]
    (tmp_path / "no.png").write_text("plain text")
    cases["text as image"] = ["--image", tmp_path / "no.png"]
    ihdr = b"IHDR" + struct.pack(">IIBBBBB", 30_000, 30_000, 8, 2, 0, 0, 0)    # 9e8 pixels claimed
    (tmp_path / "bomb.png").write_bytes(b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + ihdr
                                        + struct.pack(">I", zlib.crc32(ihdr)))
    cases["a decompression bomb"] = ["--image", tmp_path / "bomb.png"]
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(refiner_ckpt.read_bytes()[:5000])
    cases["corrupt checkpoint"] = ["--ckpt-override", corrupt]
    payload = load_checkpoint(smoke_vae[1], "vae")
    other = {**payload, "model_config": {**payload["model_config"], "width": 48}}   # another size
    save_checkpoint(tmp_path / "other_preset.pt", other)
    cases["checkpoint from another preset"] = ["--vae-override", tmp_path / "other_preset.pt"]
    cases["a VAE checkpoint given as the refiner"] = ["--ckpt-override", smoke_vae[1]]
    save_checkpoint(tmp_path / "older.pt", {k: v for k, v in payload.items() if k != "model_config"})
    cases["a VAE checkpoint without its model config"] = ["--vae-override", tmp_path / "older.pt"]
    for name, extra in cases.items():
        ckpt, vae = refiner_ckpt, smoke_vae[1]
        if extra[0] == "--ckpt-override":
            ckpt, extra = extra[1], []
        elif extra[0] == "--vae-override":
            vae, extra = extra[1], []
        assert _refine(src, out, ckpt, vae, *extra) == 2, name
        line = _one_error_line(capsys)
        assert not out.exists(), (name, line)


def test_bad_input_with_json_is_one_error_line_and_no_json(bad_meshes, refiner_ckpt, smoke_vae, tmp_path, capsys):
    """`--json` changes only what a success prints: a broken file is still one line, exit 2."""
    capsys.readouterr()
    for name, (path, _expected) in list(bad_meshes.items())[:4]:
        assert _refine(path, tmp_path / "out.ply", refiner_ckpt, smoke_vae[1], "--json") == 2, name
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert captured.out == "" and len(lines) == 1 and lines[0].startswith("dg3dlab: error: "), \
            (name, captured.err)
