"""The ablation suite end to end on the smoke preset: every row, field and finite value; resume."""

import json
import math

import numpy as np
import pytest
import torch

from dg3dlab.ablation import ABLATION_PRESETS, PAPER_FID, ROWS, run_ablation
from dg3dlab.autoencoding import decode_mesh, encode_surface
from dg3dlab.cli import main
from dg3dlab.data.pairs import PairDataset
from dg3dlab.evaluate import KEYS
from dg3dlab.metrics import compare_meshes
from dg3dlab.refine import RefineSettings

CFG = ABLATION_PRESETS["smoke"]


@pytest.fixture(scope="module")
def smoke_suite(tmp_path_factory):
    out = tmp_path_factory.mktemp("ablate")
    assert main(["ablate", "--preset", "smoke", "--seeds", "2", "--out", str(out), "--quiet"]) == 0
    return out


def test_every_row_field_and_value(smoke_suite):
    summary = json.loads((smoke_suite / "ablation.json").read_text())
    assert [r["name"] for r in summary["rows"]] == list(ROWS)
    assert summary["preset"] == "smoke" and summary["seeds"] == [0, 1] and summary["fd_label"] == "FD-HOG"
    for row in summary["rows"]:
        for key in KEYS + ("fd",):
            stat = row["metrics"][key]
            assert len(stat["per_seed"]) == 2
            assert all(math.isfinite(v) for v in stat["per_seed"] + [stat["mean"], stat["std"]])
            assert stat["mean"] == pytest.approx(np.mean(stat["per_seed"]))
        trained = row["name"] not in ("coarse", "no-train")
        assert bool(row["curve"]) == trained and (row["train_seconds"] > 0) == trained
        if trained:
            assert [p["step"] for p in row["curve"]] == [0, 6, 12]
            assert len(row["steps_to_target"]) == 2
        assert row["paper_fid"] == PAPER_FID.get(row["name"])
    eff = summary["efficiency"]
    assert set(eff["ratios"]) == {"cross-attn/full", "no-tm/full"}
    assert eff["target_chamfer_l1"] == pytest.approx((1 - CFG.improvement) * eff["curve_coarse_chamfer_l1"])
    for name in ("ablation.csv", "ablation.md", "bars.png", "curves.png", "manifest.json"):
        assert (smoke_suite / name).stat().st_size > 100
    md = (smoke_suite / "ablation.md").read_text()
    assert "paper FID" in md and "19.32" in md and "FD-HOG" in md and "| `ot` |" in md
    csv_lines = (smoke_suite / "ablation.csv").read_text().strip().splitlines()
    assert len(csv_lines) == 1 + len(ROWS)


def test_coarse_and_untrained_rows_match_direct_computation(smoke_suite):
    """coarse = the coarse meshes' own metrics; no-train = VAE(coarse), since the untrained
    DiT's zero-initialised output makes the flow the identity."""
    from dg3dlab.train import build_vae_from_checkpoint

    vae, _ = build_vae_from_checkpoint(smoke_suite / "setup" / "vae.pt")
    pair = PairDataset(smoke_suite / "setup" / "pairs", "heldout")[0]
    coarse = json.loads((smoke_suite / "runs" / "coarse-s0" / "result.json").read_text())

    def direct_metrics(mesh):   # from scratch: no reference reused across rows
        m = compare_meshes(mesh, pair.fine_mesh, n_points=CFG.n_points, seed=0)
        return {k: getattr(m, k) for k in KEYS}

    direct = direct_metrics(pair.coarse_mesh)
    assert coarse["metrics"]["per_shape"][0] == pytest.approx(direct)
    enc = encode_surface(vae, pair.coarse_points, pair.coarse_normals, seed=pair.index)
    with torch.no_grad():
        mesh = decode_mesh(vae, enc.z, CFG.resolution, enc.query_points,
                           RefineSettings().narrow_band)   # decoded as the ablation decodes
    untrained = json.loads((smoke_suite / "runs" / "no-train-s1" / "result.json").read_text())
    # The flow scales the latent by latent_scale and back (z·s/s is z only to the last bit), so a
    # marching-cubes vertex can move: 2.3e-4 in normal consistency on one machine; a wrong path
    # (not the identity, another shape, another decode) moves every metric by percent.
    assert untrained["metrics"]["per_shape"][0] == pytest.approx(
        direct_metrics(mesh), rel=2e-3)


def test_bad_rows_give_one_line_error(smoke_suite, capsys):
    assert main(["ablate", "--preset", "smoke", "--out", str(smoke_suite), "--rows", "full,nope"]) == 2
    assert "unknown rows nope" in capsys.readouterr().err


def test_interrupted_suite_resumes_to_the_same_table(smoke_pairs, smoke_vae, tmp_path):
    vae, _ = smoke_vae
    rows = ["coarse", "full", "no-tm"]
    whole = run_ablation(tmp_path / "whole", vae, smoke_pairs, CFG, [0], rows, progress=False)

    class Stop(Exception):
        pass

    def stop_after_two(row, seed):
        if row == "full":
            raise Stop

    with pytest.raises(Stop):
        run_ablation(tmp_path / "cut", vae, smoke_pairs, CFG, [0], rows, progress=False,
                     on_result=stop_after_two)
    done = tmp_path / "cut" / "runs" / "full-s0" / "result.json"
    stamp = done.stat().st_mtime_ns
    assert not (tmp_path / "cut" / "runs" / "no-tm-s0" / "result.json").exists()
    resumed = run_ablation(tmp_path / "cut", vae, smoke_pairs, CFG, [0], rows, progress=False)
    assert done.stat().st_mtime_ns == stamp                       # reused, not recomputed
    for a, b in zip(whole["rows"], resumed["rows"]):
        assert a["name"] == b["name"]
        for key in KEYS + ("fd",):
            assert a["metrics"][key]["mean"] == pytest.approx(b["metrics"][key]["mean"], rel=1e-6)
        assert [p["chamfer_l1"] for p in a["curve"]] == pytest.approx([p["chamfer_l1"] for p in b["curve"]])
