"""The ablation suite end to end on the smoke preset: every row, field and finite value; resume."""

import json
import math
from dataclasses import asdict

import numpy as np
import pytest
import torch

from dg3dlab.core.errors import UsageError
from dg3dlab.experiments.ablation import (ABLATION_PRESETS, PAPER_FID, ROWS, check_rows, known_rows,
                                          run_ablation)
from dg3dlab.experiments.report import markdown_table, summarise_ablation
from dg3dlab.vae.autoencoding import decode_mesh, encode_surface
from dg3dlab.cli import main
from dg3dlab.data.pairs import PairDataset
from dg3dlab.metrics import KEYS
from dg3dlab.metrics import compare_meshes
from dg3dlab.refiner.config import RefineSettings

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
        # a trained row's time is its history's last `seconds` (rounded to 0.1 s: a 12-step smoke
        # row on a fast machine can round to 0.0); an untrained row has none
        assert bool(row["curve"]) == trained and row["train_seconds"] >= 0
        assert trained or row["train_seconds"] == 0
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
    from dg3dlab.vae.train import build_vae_from_checkpoint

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


def test_check_rows_keeps_known_rows_and_names_the_unknown_ones():
    assert check_rows(("full", "coarse")) == ["full", "coarse"]
    with pytest.raises(ValueError) as err:
        check_rows(["full", "nope", "nix"])
    assert isinstance(err.value, UsageError)   # the command line's one-line error, exit 2
    message = str(err.value)
    assert message.startswith("unknown rows nope, nix; choose from coarse, ")
    assert all(row in message for row in known_rows()) and "dg3dlab.refiner.config.VARIANTS" in message


def _result(cd: float, train_seconds: float) -> dict:
    """A one-seed result with every metric at ``cd`` on two shapes and a curve when it trained."""
    shape = {k: cd for k in KEYS}
    metrics = {**{k: cd for k in KEYS}, "fd": 10 * cd, "failures": 0, "per_shape": [shape, shape]}
    curve = [{"step": 0, "chamfer_l1": 0.02}, {"step": 5, "chamfer_l1": cd}] if train_seconds else []
    return {"metrics": metrics, "curve": curve, "train_seconds": train_seconds, "seconds": 1.0,
            "curve_coarse_chamfer_l1": 0.015}


def test_the_markdown_table_leaves_an_untrained_rows_seconds_empty():
    results = {("coarse", 0): _result(0.015, 0.0), ("full", 0): _result(0.01, 12.5)}
    identity = {"config": asdict(CFG), "vae_sha256": "ab", "data": {}, "features": "FD-HOG"}
    summary = summarise_ablation(results, ["coarse", "full"], [0], CFG, identity, "smoke")
    assert summary["rows"][1]["steps_to_target"] == [5]   # 0.01 ≤ (1 − 0.1) · 0.015 first at step 5
    lines = markdown_table(summary).splitlines()
    others = lines[lines.index("") + 1:]
    assert others[2].startswith("| `coarse` | ") and others[2].endswith(" | |")
    assert others[3].startswith("| `full` | ") and others[3].endswith(" | 12.5 |")
    assert lines[3].endswith(" | 19.32 | 5 |") and "(coarse improved by 10%)" in lines[-1]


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


def test_seed_free_rows_do_not_depend_on_the_seed(smoke_pairs, smoke_vae, tmp_path):
    """Why coarse and no-train run once: computed for two seeds, their metrics are equal."""
    from dg3dlab.experiments.ablation import SEED_FREE_ROWS, HeldOutSet, run_row
    from dg3dlab.experiments.frechet import feature_extractor

    vae, _ = smoke_vae
    held = HeldOutSet(smoke_pairs, CFG, feature_extractor("hog", None, "cpu"))
    for row in SEED_FREE_ROWS:
        a, b = (run_row(row, seed, CFG, vae, smoke_pairs, held, tmp_path / f"{row}-s{seed}",
                        progress=False) for seed in (0, 7))
        assert a["metrics"]["per_shape"] == b["metrics"]["per_shape"]
        assert a["metrics"]["fd"] == b["metrics"]["fd"]


def test_two_workers_give_the_serial_table(smoke_pairs, smoke_vae, tmp_path):
    """Row × seed jobs in two processes (one thread each): the same results as one process,
    each seed-free row run once and relabelled for the other seed."""
    vae, _ = smoke_vae
    rows, seeds = ["coarse", "full", "no-train"], [0, 1]
    serial = run_ablation(tmp_path / "serial", vae, smoke_pairs, CFG, seeds, rows, progress=False)
    done = []
    parallel = run_ablation(tmp_path / "parallel", vae, smoke_pairs, CFG, seeds, rows, progress=False,
                            workers=2, on_result=lambda r, s: done.append((r, s)))
    assert sorted(done) == sorted((r, s) for r in rows for s in seeds)
    for row in ("coarse", "no-train"):
        copy = json.loads((tmp_path / "parallel" / "runs" / f"{row}-s1" / "result.json").read_text())
        assert copy["reused_from_seed"] == 0 and copy["seed"] == 1
    for a, b in zip(serial["rows"], parallel["rows"]):
        assert a["name"] == b["name"]
        for key in KEYS + ("fd",):
            # Training in one thread instead of two may sum in another order: last bits only.
            assert a["metrics"][key]["per_seed"] == pytest.approx(b["metrics"][key]["per_seed"], rel=1e-3)


def test_a_failing_job_in_a_worker_is_reported_as_in_one_process(smoke_pairs, smoke_vae, tmp_path):
    """An error in a worker process reaches the caller as itself (the CLI prints it in one line)."""
    from dg3dlab.core.errors import CheckpointError

    vae, _ = smoke_vae
    stale = tmp_path / "runs" / "full-s0" / "refiner.state.pt"   # a broken training state
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="full-s0"):
        run_ablation(tmp_path, vae, smoke_pairs, CFG, [0], ["full", "no-image"], progress=False,
                     workers=2)
    assert stale.read_bytes() == b"not a checkpoint"      # left for the user to look at


def test_a_stored_row_is_reused_only_under_its_whole_key(tmp_path):
    """A row's key holds its whole flow-training config, the VAE, the pair folders, the split and
    the code version: with any of them changed the stored row is stale — not reused, and its
    half-trained state dropped so the row retrains."""
    from dataclasses import replace

    from dg3dlab.experiments.ablation import AblationConfig, _stored, row_identity

    cfg = AblationConfig()
    suite = {"config": asdict(cfg), "vae_sha256": "abc", "data": {"root": "/d"}, "features": "FD-HOG",
             "eval": {"root": "/d", "split": "heldout"}, "code_version": "v1"}
    key = row_identity(suite, cfg, "full")
    folder = tmp_path / "runs" / "full-s0"
    folder.mkdir(parents=True)

    def store():
        (folder / "result.json").write_text(json.dumps({"row": "full", "identity": key}))
        (folder / "refiner.state.pt").write_bytes(b"state")

    store()
    assert _stored(tmp_path, "full", 0, key)["identity"] == key
    changed = [row_identity({**suite, "config": asdict(replace(cfg, steps=251))}, replace(cfg, steps=251), "full"),
               row_identity(suite, replace(cfg, warmup=10), "full"),
               {**key, "vae_sha256": "other"}, {**key, "code_version": "v2"},
               {**key, "eval": {"root": "/test", "split": None}}]
    for other in changed:
        store()
        assert _stored(tmp_path, "full", 0, other) is None
        assert not (folder / "refiner.state.pt").exists()       # it retrains from scratch
    assert row_identity(suite, cfg, "full")["flow_config"]["strategy"] == "nn"
    assert row_identity(suite, cfg, "no-tm")["flow_config"]["strategy"] == "fps"


def test_a_changed_training_setting_recomputes_the_row(smoke_pairs, smoke_vae, tmp_path):
    """End to end: the same suite again reuses its rows; with one flow-training setting changed
    the trained row runs again (its numbers are not reprinted)."""
    from dataclasses import replace

    vae, _ = smoke_vae
    rows = ["coarse", "full"]
    run_ablation(tmp_path, vae, smoke_pairs, CFG, [0], rows, progress=False)
    result = tmp_path / "runs" / "full-s0" / "result.json"
    stamp = result.stat().st_mtime_ns
    run_ablation(tmp_path, vae, smoke_pairs, CFG, [0], rows, progress=False)
    assert result.stat().st_mtime_ns == stamp                         # reused
    run_ablation(tmp_path, vae, smoke_pairs, replace(CFG, warmup=CFG.warmup + 1), [0], rows,
                 progress=False)
    assert result.stat().st_mtime_ns != stamp                         # recomputed
    assert json.loads(result.read_text())["identity"]["flow_config"]["warmup"] == CFG.warmup + 1


def test_the_code_digest_ignores_prose_and_sees_code():
    from dg3dlab.experiments.ablation import code_digest, code_version

    base = {"m.py": 'def f(x):\n    """Double."""\n    return 2 * x  # twice\n'}
    prose = {"m.py": 'def f(x):\n    """Twice x."""\n    return 2 * x\n'}
    code = {"m.py": 'def f(x):\n    """Double."""\n    return 3 * x\n'}
    assert code_digest(base) == code_digest(prose) != code_digest(code)
    assert len(code_version()) == 16


# What each row's name promises to change in the full method's flow training, and nothing else.
ROW_CHANGES = {"no-tm": {"strategy"}, "sort": {"strategy"}, "ot": {"strategy"}, "no-image": {"image"},
               "no-noise-aug": {"noise_aug_max"}, "cross-attn": {"path"}, "diffusion": {"path"},
               "diffusion-v": {"path"}, "diffusion-v-linear": {"path"},
               "no-pixel": {"pixel_aligned"}, "fixed-anchors": {"transport_anchors"},
               "anchor-transport": {"transport_anchors"}, "cross-attn-anchored": {"path", "anchor_features"},
               "diffusion-anchored": {"path", "anchor_features"}}


@pytest.mark.parametrize("protocol", ["", "paper", "local"])
def test_each_row_changes_exactly_what_its_name_says(protocol):
    from dataclasses import replace

    from dg3dlab.experiments.ablation import _row_flow_config
    from dg3dlab.refiner.config import VARIANTS
    from dg3dlab.refiner.objectives import get_objective

    cfg = replace(ABLATION_PRESETS["classroom"], protocol=protocol)
    full = asdict(_row_flow_config(cfg, "full", 0))
    assert asdict(_row_flow_config(cfg, "no-train", 0)) == full       # the same network, untrained
    for row in VARIANTS:
        if row == "full":
            continue
        changed = {k for k, v in asdict(_row_flow_config(cfg, row, 0)).items() if full[k] != v}
        assert set(VARIANTS[row]) == ROW_CHANGES[row], row          # the name's promise, in the table
        expected = {k for k in ROW_CHANGES[row] if VARIANTS[row][k] != full[k]}
        if protocol:   # the protocol decides who sees anchors: under local, a noise start does
            expected.discard("anchor_features")
            if protocol == "local" and get_objective(VARIANTS[row].get("path", "data")).starts_from_noise:
                expected.add("anchor_features")
        assert changed == expected, (row, changed)


def test_the_protocols_fix_what_every_row_sees():
    from dataclasses import replace

    from dg3dlab.experiments.ablation import ROWS, _row_flow_config

    for row in [r for r in ROWS if r != "coarse"]:
        paper = _row_flow_config(replace(CFG, protocol="paper"), row, 0)
        local = _row_flow_config(replace(CFG, protocol="local"), row, 0)
        assert not paper.transport_anchors and not paper.anchor_features and not paper.pixel_aligned
        assert local.transport_anchors                               # decoded at its own target's anchors
        assert local.anchor_features == (local.path in ("noise", "diffusion", "diffusion-v"))


@pytest.mark.parametrize("protocol", ["local", "paper"])
def test_the_smoke_suite_makes_the_vae_its_protocol_needs(protocol, tmp_path):
    """``ablate --preset smoke`` trains its tiny VAE on the spot with the decoder the protocol asks
    for, so both protocols run at smoke size (the no-train row decodes through it)."""
    from dg3dlab.vae.train import build_vae_from_checkpoint

    out = tmp_path / protocol
    assert main(["ablate", "--preset", "smoke", "--protocol", protocol, "--rows", "coarse,no-train",
                 "--out", str(out), "--quiet"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    vae_file = out / "setup" / {"local": "vae-local.pt", "paper": "vae.pt"}[protocol]
    assert manifest["vae"].endswith(vae_file.name)
    vae, _ = build_vae_from_checkpoint(vae_file)
    assert vae.config.decoder_attention == {"local": "local", "paper": "global"}[protocol]
    assert manifest["protocol"] == protocol


def test_pixel_aligned_reaches_every_row_under_local_and_is_refused_under_paper(capsys, tmp_path):
    from dg3dlab.cli import build_parser
    from dg3dlab.cli.commands import ablation_config
    from dg3dlab.core.errors import UsageError
    from dg3dlab.experiments.ablation import ROWS, _row_flow_config

    def parse(*protocol_and_flags):
        return build_parser().parse_args(["ablate", "--out", "o", "--preset", "classroom", "--protocol",
                                          *protocol_and_flags])
    cfg = ablation_config(parse("local", "--pixel-aligned"))
    assert cfg.pixel_aligned
    for row in [r for r in ROWS if r != "coarse"]:
        fcfg = _row_flow_config(cfg, row, 0)
        assert fcfg.pixel_aligned and fcfg.transport_anchors, row
        assert fcfg.image == (row != "no-image")          # no-image: no prompt at all, so no pixels either
    assert not ablation_config(parse("local")).pixel_aligned
    with pytest.raises(UsageError, match="needs --protocol local"):
        ablation_config(parse("paper", "--pixel-aligned"))
    assert main(["ablate", "--preset", "smoke", "--protocol", "paper", "--pixel-aligned", "--out", str(tmp_path)]) == 2
    assert "needs --protocol local" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())                   # refused before any set-up work


def test_a_protocol_refuses_a_vae_with_the_other_decoder(smoke_vae):
    from dataclasses import replace

    from dg3dlab.core.errors import UsageError
    from dg3dlab.experiments.ablation import check_protocol

    vae, _ = smoke_vae
    right = "local" if vae.config.decoder_attention == "local" else "paper"
    wrong = "paper" if right == "local" else "local"
    check_protocol(replace(CFG, protocol=right), vae)
    check_protocol(CFG, vae)                                         # as configured: no check
    with pytest.raises(UsageError, match="decoder"):
        check_protocol(replace(CFG, protocol=wrong), vae)


def test_cfg_dropout_changes_the_training(smoke_pairs, smoke_vae, tmp_path):
    """The `no-cfg-dropout` row of notebook 06 (cond_dropout 0) came out equal to `full` in the
    smoke table: the row does change the training — the weights differ after the smoke budget —
    and the smoke suite's metrics are too coarse to show it."""
    from dataclasses import replace

    from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS
    from dg3dlab.refiner.model import build_refiner_from_checkpoint
    from dg3dlab.refiner.train import train_flow

    vae, _ = smoke_vae
    base = replace(FLOW_TRAIN_PRESETS["smoke"], steps=8, eval_every=8, checkpoint_every=8)
    weights = []
    for dropout in (base.cond_dropout, 0.0):
        ckpt = tmp_path / f"d{dropout}.pt"
        train_flow(ckpt, vae, smoke_pairs, replace(base, cond_dropout=dropout), dit_preset="smoke",
                   progress=False)
        weights.append(build_refiner_from_checkpoint(ckpt, vae)[0].state_dict())
    assert base.cond_dropout > 0 and base.image
    assert any(not torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_a_variant_is_a_row_and_every_call_stays_in_the_manifest(smoke_suite, tmp_path):
    """``--rows`` takes any variant (here one not in the default rows), and a folder grown over
    several calls keeps each call's record under ``earlier_calls``."""
    import shutil

    out = tmp_path / "grown"
    shutil.copytree(smoke_suite, out)
    first = json.loads((out / "manifest.json").read_text())
    assert "anchor-transport" not in ROWS
    assert main(["ablate", "--preset", "smoke", "--seeds", "1", "--out", str(out),
                 "--rows", "coarse,anchor-transport", "--quiet"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["rows"] == ["coarse", "anchor-transport"]
    assert manifest["earlier_calls"] == [first]
    text = (out / "ablation.md").read_text()
    assert "| `anchor-transport` |" in text
    # neither cross-attn nor no-tm nor full in this call: no ratio, rather than one "not reached"
    assert json.loads((out / "ablation.json").read_text())["efficiency"]["ratios"] == {}
    assert "Ratios: none (no cross-attn or no-tm row)." in text


def test_a_protocol_suite_on_a_test_folder_reports_intervals_and_both_inferences(smoke_pairs, smoke_vae,
                                                                                   tmp_path):
    """The paper protocol (the smoke VAE decodes globally) evaluated on every pair of another
    folder: the record names that folder and split, every row has its paired interval against
    full, the diffusion row runs, and full is also measured at the paper's inference settings."""
    from dataclasses import replace

    vae, _ = smoke_vae
    cfg = replace(CFG, protocol="paper", paper_inference=True, eval_shapes=3)
    summary = run_ablation(tmp_path, vae, smoke_pairs, cfg, [0, 1], ["coarse", "full", "diffusion"],
                           progress=False, eval_data=smoke_pairs, eval_split=None)
    n = len(PairDataset(smoke_pairs))
    assert summary["protocol"] == "paper"
    assert summary["evaluation"]["split"] is None and summary["evaluation"]["n_shapes"] == min(3, n)
    rows = {r["name"]: r for r in summary["rows"]}
    for name in ("coarse", "diffusion"):
        d = rows[name]["vs_full"]["chamfer_l1"]
        assert d["low"] <= d["estimate"] <= d["high"] and d["n_shapes"] == min(3, n)
    assert rows["full"]["vs_full"] is None
    # KID's interval for every row, the seed-free coarse included (seed 1 reuses seed 0's renders)
    assert all("kid" in rows[name]["vs_full"] for name in ("coarse", "diffusion"))
    assert rows["coarse"]["vs_full"]["kid"]["n_shapes"] == min(3, n)
    paper = rows["full"]["paper_inference"]
    assert paper["settings"] == {"noise_level": 100, "guidance": 4.0}
    assert set(paper["vs_ours"]) >= {"chamfer_l1", "fscore"}
    md = (tmp_path / "ablation.md").read_text()
    assert "Protocol: paper" in md and "paper's inference settings" in md and "`diffusion`" in md
    assert (tmp_path / "fine_features.npz").exists()
