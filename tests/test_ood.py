"""The out-of-distribution score of `dg3dlab refine`: the shipped samples pass, shapes far from the
families warn once on stderr and are refined all the same, `--json` reports score and threshold,
the shipped calibration is the one `dg3dlab calibrate-ood` measured (and the command runs, resumes and
installs on small models), and `eval-flow` / `eval-vae` evaluate any pair folder and split."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from dg3dlab.cli import main
from dg3dlab.core.checkpoint import weights_digest
from dg3dlab.data.samples import (default_refiner_checkpoint, default_vae_checkpoint, list_samples,
                                  unseen_meshes)
from dg3dlab.experiments.out_of_family import out_of_family_builders
from dg3dlab.geometry.io import load_mesh
from dg3dlab.refiner import ood
from dg3dlab.vae.train import build_vae_from_checkpoint

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_CALIBRATION = ood.calibration_path(default_refiner_checkpoint())
FAST = ["--steps", "1", "--resolution", "24", "--quiet"]


@pytest.fixture(scope="module")
def shipped_vae():
    return build_vae_from_checkpoint(default_vae_checkpoint())[0]


def _refine_json(src, out, capsys, *extra):
    capsys.readouterr()
    rc = main(["refine", str(src), "-o", str(out), *FAST, "--json", *map(str, extra)])
    captured = capsys.readouterr()
    return rc, json.loads(captured.out), captured.err


def test_the_shipped_calibration_belongs_to_the_shipped_vae_and_its_measurement(shipped_vae):
    cal, source = ood.load_calibration(SHIPPED_CALIBRATION, shipped_vae)
    assert cal is not None, source
    assert cal.vae_sha256 == weights_digest(shipped_vae)
    measured = json.loads((ROOT / "results" / "ood" / "calibration.json").read_text())
    # every training pair has the surface scores, every 4th the vae_chamfer one
    train = [r[cal.score] for r in measured["train"].values() if cal.score in r]
    assert cal.n_shapes == len(train) >= (100 if cal.score in ood.DECODED_SCORES else 400)
    assert cal.threshold == pytest.approx(np.percentile(train, cal.percentile))
    # the chosen score, or the library's stand-in when refine cannot compute the chosen one
    assert cal.score == (measured["chosen"] if measured["chosen"] in ood.SCORE_NAMES else ood.SCORE_NAME)


def test_no_shipped_sample_is_out_of_distribution(shipped_vae):
    cal, _ = ood.find_calibration(shipped_vae)
    for sample in list_samples():
        check = ood.check_score(ood.score_mesh(shipped_vae, load_mesh(sample.coarse), name=cal.score), cal)
        assert not check.out_of_distribution, (sample.family, check)
        assert check.warning() is None


def test_a_shipped_sample_refines_without_a_warning(tmp_path, capsys):
    sample = list_samples()[0]
    rc, report, err = _refine_json(sample.coarse, tmp_path / "out.ply", capsys, "--image", sample.prompt)
    assert rc == 0 and err == ""
    assert report["ood"]["threshold"] is not None and report["ood"]["score"] <= report["ood"]["threshold"]
    assert report["ood"]["out_of_distribution"] is False
    assert (tmp_path / "out.ply").exists()


@pytest.mark.parametrize("shape", ["spiky_sphere", "box_with_holes"])
def test_a_shape_far_outside_the_families_warns_once_and_is_refined(shape, tmp_path, capsys):
    """Two out-of-family meshes (`dg3dlab.experiments.out_of_family`) the shipped calibration
    scores above its threshold as they are: a spiked sphere (about twice the threshold) and a box
    with holes through it (about 1.1 ×; refinement makes its degraded version 1.4 × worse)."""
    src = tmp_path / f"{shape}.ply"
    out_of_family_builders()[shape]().export(src)
    out = tmp_path / "out.obj"
    rc, report, err = _refine_json(src, out, capsys)
    assert rc == 0 and out.exists()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dg3dlab: warning: "), err
    assert "unlike the shapes the classroom models were trained on" in lines[0]
    assert "likely worse than the input" in lines[0] and "Traceback" not in err
    o = report["ood"]
    assert o["out_of_distribution"] is True and o["score"] > o["threshold"] > 0
    assert o["name"] == ood.find_calibration(build_vae_from_checkpoint(default_vae_checkpoint())[0])[0].score
    # the plain text output names the score too, and warns once as well
    capsys.readouterr()
    assert main(["refine", str(src), "-o", str(out), *FAST]) == 0
    captured = capsys.readouterr()
    assert len(captured.err.strip().splitlines()) == 1 and "out-of-distribution score" in captured.out


def test_without_a_calibration_the_score_is_reported_and_labelled(smoke_vae, smoke_pairs, tmp_path, capsys):
    """A refiner on another VAE (here the smoke one) has no calibration: no threshold, no warning."""
    from dataclasses import replace

    from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS
    from dg3dlab.refiner.train import train_flow

    cfg = replace(FLOW_TRAIN_PRESETS["smoke"], steps=2, eval_every=2, checkpoint_every=2)
    ckpt = train_flow(tmp_path / "refiner.pt", smoke_vae[0], smoke_pairs, cfg, dit_preset="smoke",
                      progress=False).checkpoint
    src = tmp_path / "ball.ply"
    trimesh.creation.icosphere(3).export(src)
    rc, report, err = _refine_json(src, tmp_path / "out.ply", capsys, "--refiner", ckpt, "--vae", smoke_vae[1])
    assert rc == 0 and err == ""
    assert report["ood"]["threshold"] is None and report["ood"]["out_of_distribution"] is False
    assert np.isfinite(report["ood"]["score"]) and "another VAE" in report["ood"]["calibration"]


def test_calibration_round_trip_and_refusals(smoke_vae, shipped_vae, tmp_path):
    cal = ood.calibration_of([0.001, 0.002, 0.003, 0.01], shipped_vae, percentile=50, command="x")
    assert cal.threshold == pytest.approx(0.0025) and cal.n_shapes == 4
    path = ood.save_calibration(cal, tmp_path / "r.ood.json")
    assert ood.load_calibration(path, shipped_vae)[0] == cal
    again, why = ood.load_calibration(path, smoke_vae[0])
    assert again is None and "another VAE" in why
    (tmp_path / "bad.ood.json").write_text("{not json")
    assert ood.load_calibration(tmp_path / "bad.ood.json")[0] is None
    (tmp_path / "odd.ood.json").write_text(json.dumps({**cal.as_dict(), "score": "banana"}))
    assert "unreadable" in ood.load_calibration(tmp_path / "odd.ood.json")[1]
    assert ood.check_score(0.02, cal).out_of_distribution
    assert not ood.check_score(0.02, None).out_of_distribution
    with pytest.raises(ValueError):
        ood.calibration_of([])


def test_auroc_counts_pairs():
    assert ood.auroc([3, 2, 1, 0], [True, True, False, False]) == 1.0
    assert ood.auroc([0, 1, 2, 3], [True, True, False, False]) == 0.0
    assert ood.auroc([1, 1], [True, False]) == 0.5
    assert np.isnan(ood.auroc([1, 2], [True, True]))


def test_eval_flow_and_eval_vae_take_any_folder_and_split(smoke_vae, smoke_pairs, tmp_path, capsys):
    from dataclasses import replace

    from dg3dlab.data.pairs import PairDataset
    from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS
    from dg3dlab.refiner.train import train_flow

    cfg = replace(FLOW_TRAIN_PRESETS["smoke"], steps=2, eval_every=2, checkpoint_every=2)
    ckpt = train_flow(tmp_path / "refiner.pt", smoke_vae[0], smoke_pairs, cfg, dit_preset="smoke",
                      progress=False).checkpoint
    common = ["--data", str(smoke_pairs), "--points", "1000", "--resolution", "24", "--quiet"]
    n_train = len(PairDataset(smoke_pairs, "train"))
    capsys.readouterr()
    assert main(["eval-flow", "--refiner", str(ckpt), "--vae", str(smoke_vae[1]), "--split", "train",
                 "--steps", "1", "--json", *common]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["split"] == "train" and report["n_shapes"] == n_train
    assert report["data"] == str(smoke_pairs)
    assert len(report["ood"]["per_shape"]) == n_train and report["ood"]["threshold"] is None
    assert all(np.isfinite(r["score"]) for r in report["ood"]["per_shape"])
    assert main(["eval-flow", "--refiner", str(ckpt), "--vae", str(smoke_vae[1]), "--split", "all",
                 "--max-shapes", "2", "--steps", "1", *common]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"2 shapes, split all, of {smoke_pairs}") and "out-of-distribution score" in text
    assert main(["eval-vae", "--vae", str(smoke_vae[1]), "--split", "all", "--json", *common]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["split"] == "all" and report["n_shapes"] == 6
    assert main(["eval-vae", "--vae", str(smoke_vae[1]), "--split", "heldout", *common]) == 0
    held = len(PairDataset(smoke_pairs, "heldout"))
    assert capsys.readouterr().out.startswith(f"{held} shapes, split heldout, of {smoke_pairs}")


def test_calibrate_scores_every_training_shape_along_the_users_path(smoke_vae, smoke_pairs):
    from dg3dlab.data.pairs import PairDataset

    cal, rows = ood.calibrate(smoke_vae[0], smoke_pairs, "train", percentile=50)
    train = PairDataset(smoke_pairs, "train")
    assert cal.n_shapes == len(rows) == len(train) and cal.vae_sha256 == weights_digest(smoke_vae[0])
    assert cal.threshold == pytest.approx(np.median([r["score"] for r in rows]))
    assert rows[0]["score"] == ood.score_mesh(smoke_vae[0], train[0].coarse_mesh)   # deterministic


def test_the_out_of_family_meshes_are_public_and_named():
    from dg3dlab.experiments.out_of_family import out_of_family_builders, out_of_family_meshes

    names = list(out_of_family_builders())
    assert names[:3] == ["torus", "torus_knot_2_3", "torus_knot_3_5"] and len(names) == 14 + len(unseen_meshes()) + 1
    built = out_of_family_meshes(["icosahedron", "capsule"])
    assert list(built) == ["icosahedron", "capsule"] and len(built["icosahedron"].faces) == 20
    assert built["capsule"].is_watertight
    with pytest.raises(KeyError, match="unknown out-of-family meshes banana; known: torus"):
        out_of_family_meshes(["banana"])


def test_calibrate_ood_report_only_rewrites_the_committed_page(tmp_path, capsys):
    """The committed results/ood/README.md is what the command writes from its calibration.json."""
    (tmp_path / "calibration.json").write_bytes((ROOT / "results" / "ood" / "calibration.json").read_bytes())
    assert main(["calibrate-ood", "--out", str(tmp_path), "--report-only"]) == 0
    page = (tmp_path / "README.md").read_text()
    assert page == (ROOT / "results" / "ood" / "README.md").read_text()
    assert "`dg3dlab calibrate-ood --out results/ood --report-only` rewrites this page" in page
    assert capsys.readouterr().out.startswith("# Out-of-distribution score of `dg3dlab refine`")
    assert main(["calibrate-ood", "--out", str(tmp_path / "empty"), "--report-only"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no calibration.json here" in err[0]


def test_calibrate_ood_runs_installs_and_resumes_on_small_models(smoke_vae, smoke_pairs, tmp_path,
                                                                 monkeypatch, capsys):
    """A tiny plan through the command: every candidate scored, the chosen one's calibration
    installed (its threshold the 99th percentile of its training scores, made for this VAE), and
    a rerun served from the cache with the same rows."""
    from dataclasses import replace

    from dg3dlab.cli.commands import calibrate_ood
    from dg3dlab.experiments.ood_calibration import CANDIDATES, PERCENTILE, CalibrationPlan
    from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS, RefineSettings
    from dg3dlab.refiner.train import train_flow

    cfg = replace(FLOW_TRAIN_PRESETS["smoke"], steps=2, eval_every=2, checkpoint_every=2)
    ckpt = train_flow(tmp_path / "refiner.pt", smoke_vae[0], smoke_pairs, cfg, dit_preset="smoke",
                      progress=False).checkpoint
    monkeypatch.setattr(calibrate_ood, "QUICK", CalibrationPlan(
        "tiny", n_train=4, n_heldout=1, out_of_family=("icosahedron",), n_shipped=1, metric_points=2000))
    monkeypatch.setattr(calibrate_ood, "SETTINGS", RefineSettings(steps=1, resolution=16, n_points=4096))
    install = tmp_path / "installed" / "refiner.ood.json"
    argv = ["calibrate-ood", "--quick", "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "cache"),
            "--data", str(smoke_pairs), "--refiner", str(ckpt), "--vae", str(smoke_vae[1]),
            "--install", str(install), "--quiet"]
    assert main(argv) == 0
    result = json.loads((tmp_path / "out" / "calibration.json").read_text())
    assert len(result["train"]) == 4 and len(result["heldout"]) == 1 and list(result["ood"]) == ["icosahedron"]
    assert result["chosen"] in CANDIDATES and set(result["candidates"]) == set(CANDIDATES)
    for name, stats in result["candidates"].items():
        train = [r[name] for r in result["train"].values() if name in r]
        assert stats["threshold"] == pytest.approx(np.percentile(train, PERCENTILE))
    assert result["command"].startswith("dg3dlab calibrate-ood --quick")
    cal, source = ood.load_calibration(install, smoke_vae[0])
    assert cal is not None and source == str(install) and cal.n_shapes == 4
    name = result["chosen"] if result["chosen"] in ood.SCORE_NAMES else ood.SCORE_NAME
    assert cal.score == name and cal.threshold == pytest.approx(
        np.percentile([r[name] for r in result["train"].values()], PERCENTILE))
    assert capsys.readouterr().out.count(f"wrote {install}") == 1
    assert main(argv) == 0   # from the cache: the same rows
    again = json.loads((tmp_path / "out" / "calibration.json").read_text())
    assert {k: again[k] for k in ("train", "heldout", "ood", "candidates")} == \
        {k: result[k] for k in ("train", "heldout", "ood", "candidates")}
    # --n-train / --n-heldout: a smaller plan of the same run, in a cache folder of its own
    assert main(argv[:1] + ["--n-train", "2"] + argv[1:]) == 0
    fewer = json.loads((tmp_path / "out" / "calibration.json").read_text())
    assert len(fewer["train"]) == 2 and len(fewer["heldout"]) == 1
    assert (tmp_path / "cache" / "tiny-train2-heldoutNone").is_dir()
