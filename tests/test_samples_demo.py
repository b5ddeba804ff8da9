import json

import numpy as np
import pytest

from dg3dlab.cli import main
from dg3dlab.data.samples import SAMPLES_ENV, export_samples, list_samples, samples_dir
from dg3dlab.core.errors import DataError
from dg3dlab.geometry.io import load_mesh


@pytest.fixture(scope="module")
def tiny_samples(tmp_path_factory):
    out = tmp_path_factory.mktemp("samples")
    export_samples(out, seed=3, preset="smoke", families=("gear", "vase"))
    return out


def test_export_writes_triples_readme_and_manifest(tiny_samples):
    items = list_samples(tiny_samples)
    assert [s.family for s in items] == ["gear", "vase"]
    for s in items:
        fine, coarse = load_mesh(s.fine), load_mesh(s.coarse)
        assert np.isclose(np.ptp(fine.vertices, axis=0).max(), 1.0, atol=1e-3)
        assert np.abs(coarse.bounds - fine.bounds).max() < 0.1     # same frame
    manifest = json.loads((tiny_samples / "manifest.json").read_text())
    assert manifest["seed"] == 3 and len(manifest["samples"]) == 2
    readme = (tiny_samples / "README.md").read_text()
    assert "| gear |" in readme and manifest["command"] in readme


def test_demo_runs_on_a_samples_folder(tiny_samples, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(SAMPLES_ENV, str(tiny_samples))
    assert samples_dir() == tiny_samples
    assert main(["demo", "--out", str(tmp_path / "demo")]) == 0
    assert "picture:" in capsys.readouterr().out
    result = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert [r["family"] for r in result["rows"]] == ["gear", "vase"]
    # Each row is the coarse sample against its fine one: recomputed here from the files with
    # trimesh's own sampler and scipy's k-d tree (another sampling, so a tolerance).
    from scipy.spatial import cKDTree

    for row, s in zip(result["rows"], list_samples(tiny_samples)):
        coarse, fine = load_mesh(s.coarse), load_mesh(s.fine)
        a, b = (np.asarray(m.sample(50_000, seed=7), float) for m in (coarse, fine))
        ab, ba = cKDTree(b).query(a)[0], cKDTree(a).query(b)[0]
        assert row["chamfer_l1"] == pytest.approx(0.5 * (ab.mean() + ba.mean()), rel=0.05), row["family"]
        fscore = 2 / (1 / (ab < 0.01).mean() + 1 / (ba < 0.01).mean())
        assert row["fscore"] == pytest.approx(fscore, abs=0.03), row["family"]
        assert 0.3 < row["iou"] < 1.0          # a degraded partner: overlapping, never identical
    from PIL import Image

    img = np.asarray(Image.open(tmp_path / "demo" / "demo.png"))
    assert img.ndim == 3 and img.std() > 10                          # a real picture


def test_shipped_samples_are_complete():
    items = list_samples()                                           # data_samples/ in the repo
    from dg3dlab.data.shapes import FAMILIES

    assert sorted(s.family for s in items) == sorted(FAMILIES)
    assert all(s.fine.stat().st_size < 4_000_000 for s in items)


def test_missing_samples_folder_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(DataError, match="not found"):
        list_samples(tmp_path / "nothing")
    assert main(["demo", "--samples", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
