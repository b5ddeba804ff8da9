"""eval-shapes: the simple shapes, the per-shape rows (against hand-computed ratios), the cache that
resumes, the set summary and the command, on smoke models."""

import json
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from dg3dlab.cli import main
from dg3dlab.core.errors import DataError
from dg3dlab.experiments import generalisation as gen
from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS, RefineSettings

FAST = RefineSettings(steps=2, resolution=24, n_points=2000)
POINTS = 3000


def _refine_with(refiner, vae):
    from dg3dlab.pipeline import refine_mesh

    def refine(coarse, image):
        result = refine_mesh(refiner, vae, coarse, image, FAST, calibration=None)
        return result.refined, result.ood
    return refine, {"refiner": "smoke"}


@pytest.fixture(scope="module")
def smoke_refiner(smoke_vae, smoke_pairs, tmp_path_factory):
    from dg3dlab.refiner.model import build_refiner_from_checkpoint
    from dg3dlab.refiner.train import train_flow

    cfg = replace(FLOW_TRAIN_PRESETS["smoke"], steps=2, eval_every=2, checkpoint_every=2)
    ckpt = train_flow(tmp_path_factory.mktemp("gen") / "refiner.pt", smoke_vae[0], smoke_pairs, cfg,
                      dit_preset="smoke", progress=False).checkpoint
    return build_refiner_from_checkpoint(ckpt, smoke_vae[0])[0], ckpt


def test_the_simple_shapes_are_twelve_closed_distinct_solids():
    shapes = {name: build() for name, build in gen.simple_shapes().items()}
    assert len(shapes) == 12
    for name, mesh in shapes.items():
        assert mesh.is_watertight, name
        assert mesh.volume > 0.005, name
    extents = {name: tuple(np.round(m.extents / m.extents.max(), 2)) for name, m in shapes.items()}
    assert extents["ellipsoid"] == (1.0, 0.6, 0.4)
    assert np.isclose(shapes["sphere"].volume, 4 / 3 * np.pi * 0.5 ** 3, rtol=0.01)


def test_rows_hold_each_measure_and_the_hand_computed_ratios(smoke_vae, smoke_refiner, smoke_pairs,
                                                             tmp_path):
    from dg3dlab.metrics import Reference, metric_row

    vae, refiner = smoke_vae[0], smoke_refiner[0]
    cases = list(gen.mesh_cases({"sphere": gen.simple_shapes()["sphere"]}, "simple"))
    cases += list(gen.pair_cases(smoke_pairs, "heldout"))[:1]
    from dg3dlab.viz.preview import render_shape_panels, save_shape_sheet

    refine, key = _refine_with(refiner, vae)
    rows = gen.evaluate_cases(cases, vae, refine, tmp_path / "set", key, FAST, POINTS,
                              on_meshes=lambda name, m: render_shape_panels(m, tmp_path / "set" / "panels" / name),
                              progress=False)
    assert [r["name"] for r in rows] == [c.name for c in cases]
    sphere = rows[0]
    assert sphere["prompt"] == "rendered from the input" and rows[1]["prompt"] == "clean shape"
    coarse_cd = metric_row(cases[0].coarse, Reference.of(cases[0].fine, POINTS))["chamfer_l1"]
    assert sphere["coarse"]["chamfer_l1"] == pytest.approx(coarse_cd)
    for r in rows:
        assert r["ratio"] == pytest.approx(r["refined"]["chamfer_l1"] / r["coarse"]["chamfer_l1"])
        assert r["vae_ratio"] == pytest.approx(r["vae_clean"]["chamfer_l1"] / r["coarse"]["chamfer_l1"])
        assert r["hurt"] == (r["ratio"] > gen.HURT_RATIO)
    assert (tmp_path / "set" / "panels" / "sphere" / "vae_clean.png").is_file()
    sheets = save_shape_sheet(rows, tmp_path / "set", tmp_path / "set" / "sheet.png", "t", columns=1)
    assert [p.name for p in sheets] == ["sheet.png", "sheet-2.png"]


def test_the_cache_resumes_and_other_models_or_settings_start_again(smoke_vae, smoke_refiner,
                                                                     tmp_path, monkeypatch):
    vae, refiner = smoke_vae[0], smoke_refiner[0]
    cases = list(gen.mesh_cases({k: gen.simple_shapes()[k] for k in ("cube", "cone")}, "simple"))
    refine, key = _refine_with(refiner, vae)
    first = gen.evaluate_cases(cases, vae, refine, tmp_path, key, FAST, POINTS, progress=False)

    def refuse(*a, **k):
        raise AssertionError("a cached row was measured again")

    monkeypatch.setattr(gen, "measure_case", refuse)
    assert gen.evaluate_cases(cases, vae, refine, tmp_path, key, FAST, POINTS, progress=False) == first
    with pytest.raises(AssertionError, match="measured again"):
        gen.evaluate_cases(cases, vae, refine, tmp_path, key, replace(FAST, steps=3), POINTS,
                           progress=False)
    with pytest.raises(AssertionError, match="measured again"):
        gen.evaluate_cases(cases, vae, refine, tmp_path, {"refiner": "another"}, FAST, POINTS,
                           progress=False)


def _row(name, coarse, refined, vae, warned=False):
    return {"name": name, "group": "g", "coarse": {"chamfer_l1": coarse, "fscore": 0.5},
            "refined": {"chamfer_l1": refined, "fscore": 0.5}, "vae_clean": {"chamfer_l1": vae, "fscore": 0.5},
            "ratio": refined / coarse, "hurt": refined / coarse > 1.2,
            "ood": {"out_of_distribution": warned}}


def test_the_summary_against_hand_counts():
    rows = [_row("a", 0.010, 0.008, 0.007), _row("b", 0.010, 0.013, 0.011, warned=True),
            _row("c", 0.020, 0.020, 0.030), {"name": "d", "group": "g", "error": "nothing left"}]
    s = gen.summarise("set", rows)
    assert (s.n, s.failed) == (3, 1)
    assert s.refined_ratio.estimate == pytest.approx(0.041 / 0.040)
    assert s.vae_ratio.estimate == pytest.approx(0.048 / 0.040)
    assert s.improved == pytest.approx(2 / 3) and s.hurt == pytest.approx(1 / 3)
    assert s.vae_within_coarse == pytest.approx(1 / 3)
    assert s.worst == ("b", pytest.approx(1.3)) and (s.warned, s.warned_hurt, s.n_hurt) == (1, 1, 1)
    table = gen.summary_table([s])
    assert "3 (+1 not measured)" in table and "b 1.30×" in table and "1/1" in table
    assert "not measured: nothing left" in gen.rows_table(rows)
    with pytest.raises(ValueError, match="no shape"):
        gen.summarise("empty", rows[3:])


def test_a_mesh_the_degradation_cannot_keep_is_a_row_with_its_reason():
    slab = lambda: trimesh.creation.box((1.0, 0.002, 1.0))   # noqa: E731 — thinner than the carving grid
    case, = gen.mesh_cases({"slab": slab}, "thin")
    assert case.error and "thinner" in case.error and case.fine is None


def test_sets_resolve_from_names_folders_and_files(tmp_path, smoke_pairs):
    trimesh.creation.box().export(tmp_path / "b.ply")
    (tmp_path / "notes.txt").write_text("not a mesh")
    name, cases = gen.resolve_set(str(tmp_path))
    assert name == tmp_path.name and [c.name for c in cases()] == ["b"]
    name, cases = gen.resolve_set(str(tmp_path / "b.ply"))
    assert name == "b"
    name, cases = gen.resolve_set(str(smoke_pairs))
    assert {c.group for c in cases()} <= set(gen.FAMILIES_AND_COMPOSED)
    with pytest.raises(DataError, match="not a set"):
        gen.resolve_set(str(tmp_path / "nowhere"))
    assert gen.resolve_set("simple")[0] == "simple"


def test_the_command_writes_tables_sheets_and_a_summary(smoke_vae, smoke_refiner, tmp_path, capsys):
    src = tmp_path / "meshes"
    src.mkdir()
    trimesh.creation.icosphere(3, 0.4).export(src / "ball.ply")
    out = tmp_path / "out"
    rc = main(["eval-shapes", str(src), "--out", str(out), "--refiner", str(smoke_refiner[1]),
               "--vae", str(smoke_vae[1]), "--steps", "2", "--resolution", "24", "--points", "3000",
               "--quiet"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sets"]["meshes"]["n"] == 1
    assert "| meshes | 1 |" in (out / "README.md").read_text()
    assert (out / "meshes" / "sheet.jpg").is_file() and "ball" in (out / "meshes" / "table.md").read_text()
    assert "| meshes | 1 |" in capsys.readouterr().out
    assert main(["eval-shapes", "no-such-set", "--out", str(tmp_path / "o2"), "--refiner",
                 str(smoke_refiner[1]), "--vae", str(smoke_vae[1])]) != 0
    again = tmp_path / "again"
    assert main(["eval-shapes", str(src), "--out", str(again), "--refiner", str(smoke_refiner[1]),
                 "--vae", str(smoke_vae[1]), "--steps", "2", "--resolution", "24", "--points", "3000",
                 "--quiet", "--no-sheet", "--label", "now", "--beside", f"before={out}"]) == 0
    text = (again / "README.md").read_text()
    assert "refined / coarse: now | refined / coarse: before" in text and f"`{out}`" in text
    assert not (again / "meshes" / "sheet.jpg").exists()


def test_the_command_measures_the_refined_mesh_in_the_inputs_frame(smoke_vae, smoke_refiner, tmp_path,
                                                                   monkeypatch):
    """A refinement that changes nothing (refined = the coarse input, in the input's frame) has
    ratio 1 exactly; its re-normalised copy (``refined_unit``: scaled to the coarse input's own
    box, here a stand-in 1.25× larger) must not be what is measured."""
    from types import SimpleNamespace

    from dg3dlab.cli.commands import eval_shapes

    def unchanged(refiner, vae, coarse, image, settings, calibration=None):
        return SimpleNamespace(refined=coarse, refined_unit=coarse.copy().apply_scale(1.25), ood=None)

    monkeypatch.setattr(eval_shapes, "refine_mesh", unchanged)
    src = tmp_path / "meshes"
    src.mkdir()
    trimesh.creation.box((0.8, 0.6, 0.4)).export(src / "box.ply")
    out = tmp_path / "out"
    assert main(["eval-shapes", str(src), "--out", str(out), "--refiner", str(smoke_refiner[1]),
                 "--vae", str(smoke_vae[1]), "--steps", "2", "--resolution", "24", "--points", "3000",
                 "--quiet", "--no-sheet"]) == 0
    row, = json.loads((out / "meshes" / "rows.json").read_text())["rows"]
    assert row["ratio"] == pytest.approx(1.0)


def test_side_by_side_sets_runs_beside_each_other():
    rows = [_row("a", 0.010, 0.008, 0.007), _row("b", 0.010, 0.013, 0.011)]
    one = {"s": gen.summarise("s", rows).as_json()}
    two = {"s": gen.summarise("s", [_row("a", 0.010, 0.005, 0.004), _row("b", 0.010, 0.009, 0.008)]).as_json(),
           "only-here": one["s"]}
    table = gen.side_by_side({"old": one, "new": two})
    assert "refined / coarse: old | refined / coarse: new" in table
    line, = [l for l in table.splitlines() if l.startswith("| s |")]
    assert "1.05 [" in line and "0.70 [" in line and "| 50% | 100% |" in line
    assert "only-here" not in table
