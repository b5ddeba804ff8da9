"""Latent cache, flow training (determinism, resume, variants), the refine pipeline and its CLI."""

from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh

from dg3dlab.core.checkpoint import load_checkpoint
from dg3dlab.cli import main
from dg3dlab.core.errors import CheckpointError
from dg3dlab.refiner.latents import encode_pairs
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.evaluate import evaluate_flow
from dg3dlab.pipeline import refine_mesh
from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS, VARIANTS, variant_config
from dg3dlab.refiner.model import build_refiner_from_checkpoint
from dg3dlab.refiner.train import train_flow
from dg3dlab.vae.train import build_vae_from_checkpoint, train_vae
from dg3dlab.core.training import state_path
from dg3dlab.vae.config import vae_presets

CFG = replace(FLOW_TRAIN_PRESETS["smoke"], steps=8, eval_every=4, checkpoint_every=4)


@pytest.fixture(scope="module")
def flow(smoke_vae, smoke_pairs, tmp_path_factory):
    vae, _ = smoke_vae
    out = tmp_path_factory.mktemp("flow") / "refiner.pt"
    result = train_flow(out, vae, smoke_pairs, CFG, dit_preset="smoke", progress=False)
    return result


def _weights(path):
    return load_checkpoint(path, "flow")["model"]


def test_latent_cache_is_written_once_and_reused(smoke_vae, smoke_pairs):
    vae, _ = smoke_vae
    first = encode_pairs(vae, smoke_pairs, "train", "nn", progress=False)
    files = list((smoke_pairs / "latents").glob("*-nn-*-train.npz"))
    assert len(files) == 1
    stamp = files[0].stat().st_mtime_ns
    again = encode_pairs(vae, smoke_pairs, "train", "nn", progress=False)
    assert files[0].stat().st_mtime_ns == stamp
    np.testing.assert_array_equal(first.z0, again.z0)
    m = vae.config.n_tokens
    assert first.z0.shape == first.z1.shape == (len(first), m, vae.config.latent_channels)
    assert first.coarse_queries.shape == (len(first), m, 3)
    assert first.images.dtype == np.uint8 and first.images.ndim == 4
    fresh = encode_pairs(vae, smoke_pairs, "train", "nn", progress=False, use_cache=False)
    np.testing.assert_allclose(fresh.z1, first.z1, atol=1e-6)
    # A damaged cache file is rebuilt, not trusted: garbage, or a file cut short (a killed writer
    # on a file system without atomic rename, a full disk).
    whole = files[0].read_bytes()
    for damaged in (b"garbage", whole[: len(whole) // 2], whole[:-40]):
        files[0].write_bytes(damaged)
        rebuilt = encode_pairs(vae, smoke_pairs, "train", "nn", progress=False)
        np.testing.assert_allclose(rebuilt.z1, first.z1, atol=1e-6)


def test_matching_strategies_give_different_coarse_latents(smoke_vae, smoke_pairs):
    vae, _ = smoke_vae
    nn = encode_pairs(vae, smoke_pairs, "train", "nn", progress=False)
    fps = encode_pairs(vae, smoke_pairs, "train", "fps", progress=False)
    np.testing.assert_allclose(nn.z1, fps.z1, atol=1e-6)          # same fine side
    # Matched tokens sit much closer to their fine partners than independent FPS ones.
    assert nn.match_distance.mean() < 0.5 * fps.match_distance.mean()


def test_training_writes_checkpoint_history_and_is_deterministic(flow, smoke_vae, smoke_pairs, tmp_path):
    assert flow.checkpoint.exists() and state_path(flow.checkpoint).exists()
    assert [r["step"] for r in flow.history] == [4, 8]
    for key in ("train_loss", "latent_mse_refined", "latent_mse_coarse", "straightness"):
        assert np.isfinite(flow.history[-1][key])
    again = train_flow(tmp_path / "again.pt", smoke_vae[0], smoke_pairs, CFG, dit_preset="smoke",
                       progress=False)
    for k, v in _weights(flow.checkpoint).items():
        assert torch.equal(v, _weights(again.checkpoint)[k]), k


def test_resume_equals_uninterrupted(flow, smoke_vae, smoke_pairs, tmp_path):
    out = tmp_path / "resumed.pt"
    first = train_flow(out, smoke_vae[0], smoke_pairs, CFG, dit_preset="smoke", progress=False,
                       stop_after=4)
    assert first.steps == 4
    train_flow(out, smoke_vae[0], smoke_pairs, CFG, dit_preset="smoke", progress=False, resume=True)
    for k, v in _weights(flow.checkpoint).items():
        assert torch.equal(v, _weights(out)[k]), k
    with pytest.raises(CheckpointError, match="other settings"):
        train_flow(out, smoke_vae[0], smoke_pairs, replace(CFG, lr=0.1), dit_preset="smoke",
                   progress=False, resume=True)


def test_init_warm_starts_on_another_vaes_latents(flow, smoke_pairs, tmp_path):
    """--init: the start refiner's weights (trained on another VAE) carry over, the latent scale is
    measured anew, the start is on record, and another variant's checkpoint is refused."""
    model_cfg, train_cfg = vae_presets("smoke")
    other = train_vae(tmp_path / "other_vae.pt", model_cfg, replace(train_cfg, steps=2, seed=5),
                      smoke_pairs, progress=False).checkpoint
    vae, _ = build_vae_from_checkpoint(other)
    short = replace(CFG, steps=1, eval_every=1, checkpoint_every=1, lr=1e-9, warmup=1)
    tuned = train_flow(tmp_path / "tuned.pt", vae, smoke_pairs, short, dit_preset="smoke",
                       progress=False, init=flow.checkpoint)
    start, tuned_w = _weights(flow.checkpoint), _weights(tuned.checkpoint)
    moved = {k: float((start[k].float() - tuned_w[k].float()).abs().max()) for k in start}
    assert max(v for k, v in moved.items() if "scale" not in k) < 1e-6      # lr 1e-9: one step
    assert moved["latent_scale"] > 1e-4                                   # this VAE's own scale
    payload = load_checkpoint(tuned.checkpoint, "flow")
    assert payload["init"]["vae_sha256"] != payload["vae_sha256"]
    build_refiner_from_checkpoint(tuned.checkpoint, vae)                  # made for the new VAE
    with pytest.raises(CheckpointError, match="same preset and variant"):
        train_flow(tmp_path / "x.pt", vae, smoke_pairs, variant_config(short, "cross-attn"),
                   dit_preset="smoke", progress=False, init=flow.checkpoint)


def test_init_accepts_a_start_saved_before_newer_config_fields(flow, smoke_vae, smoke_pairs, tmp_path):
    """A start checkpoint whose train_config predates a field (the shipped refiner has no
    anchor_features / anchor_frequencies) is read with that field's default, as its loader does."""
    from dg3dlab.core.checkpoint import save_checkpoint

    payload = load_checkpoint(flow.checkpoint, "flow")
    payload["train_config"] = {k: v for k, v in payload["train_config"].items()
                               if k not in ("anchor_features", "anchor_frequencies")}
    old = save_checkpoint(tmp_path / "old_format.pt", payload)
    short = replace(CFG, steps=1, eval_every=1, checkpoint_every=1, lr=1e-9, warmup=1)
    tuned = train_flow(tmp_path / "tuned.pt", smoke_vae[0], smoke_pairs, short,
                       dit_preset="smoke", progress=False, init=old)
    assert load_checkpoint(tuned.checkpoint, "flow")["init"]["path"] == str(old)


def test_refiner_refuses_another_vae(flow, smoke_pairs, tmp_path):
    model_cfg, train_cfg = vae_presets("smoke")
    other = tmp_path / "other_vae.pt"
    train_vae(other, model_cfg, replace(train_cfg, steps=2, seed=5), smoke_pairs, progress=False)
    with pytest.raises(CheckpointError, match="another VAE"):
        build_refiner_from_checkpoint(flow.checkpoint, build_vae_from_checkpoint(other)[0])


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_every_variant_trains(variant, smoke_vae, smoke_pairs, tmp_path):
    cfg = variant_config(replace(CFG, steps=2, eval_every=2, checkpoint_every=2), variant)
    result = train_flow(tmp_path / f"{variant}.pt", smoke_vae[0], smoke_pairs, cfg,
                        dit_preset="smoke", variant=variant, progress=False)
    refiner, payload = build_refiner_from_checkpoint(result.checkpoint, smoke_vae[0])
    assert payload["variant"] == variant
    assert refiner.uses_image == (variant != "no-image")
    assert refiner.path == VARIANTS[variant].get("path", "data")
    assert refiner.pixel_aligned == (variant not in ("no-pixel", "no-image"))
    assert refiner.transport_anchors == (variant != "fixed-anchors")
    assert np.isfinite(result.history[-1]["train_loss"])


def test_untrained_refiner_returns_the_vae_reconstruction_of_the_input(smoke_vae, smoke_pairs, tmp_path):
    vae = smoke_vae[0]
    result = train_flow(tmp_path / "untrained.pt", vae, smoke_pairs, replace(CFG, steps=0),
                        dit_preset="smoke", progress=False)
    refiner, _ = build_refiner_from_checkpoint(result.checkpoint, vae)
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.4)
    out = refine_mesh(refiner, vae, mesh, settings=RefineSettings(steps=3, resolution=32))
    torch.testing.assert_close(out.trajectory.final, out.trajectory.states[0])
    assert refiner.transport_anchors   # (the smoke preset) and the anchors did not move either
    np.testing.assert_allclose(out.refined_query_points, out.query_points, atol=1e-6)
    assert out.image_source == "rendered from the input"


def test_refine_restores_the_input_frame(flow, smoke_vae):
    refiner, _ = build_refiner_from_checkpoint(flow.checkpoint, smoke_vae[0])
    mesh = trimesh.creation.box(extents=(2.0, 1.0, 1.5)).apply_translation((100.0, -50.0, 7.0))
    mesh = mesh.subdivide().subdivide()
    out = refine_mesh(refiner, smoke_vae[0], mesh, settings=RefineSettings(steps=2, resolution=32))
    if len(out.refined.faces):
        centre = out.refined.bounds.mean(0)
        assert np.linalg.norm(centre - mesh.bounds.mean(0)) < 1.0    # same place, not the unit box
        assert out.refined.extents.max() > 1.0                       # same scale
    assert set(out.seconds) == {"prepare", "flow", "decode"}


def test_evaluate_flow_reports_all_rows(flow, smoke_vae, smoke_pairs):
    refiner, _ = build_refiner_from_checkpoint(flow.checkpoint, smoke_vae[0])
    rep = evaluate_flow(refiner, smoke_vae[0], smoke_pairs, settings=RefineSettings(steps=2, resolution=32),
                        n_points=2000, progress=False)
    js = rep.as_json()
    assert js["n_shapes"] >= 1
    for row in ("refined", "coarse", "vae_coarse"):
        assert set(js[row]) == {"iou", "chamfer_l1", "fscore", "normal_consistency", "chamfer_l2",
                                "fscore_02"}
        assert all(np.isfinite(v) for v in js[row].values())


def test_refine_cli_round_trip_and_bad_input(flow, smoke_vae, tmp_path, capsys):
    _, vae_path = smoke_vae
    src = tmp_path / "in.ply"
    trimesh.creation.icosphere(subdivisions=3, radius=3.0).apply_translation((5, 0, 0)).export(src)
    out, preview = tmp_path / "out.obj", tmp_path / "preview.png"
    rc = main(["refine", str(src), "-o", str(out), "--ckpt", str(flow.checkpoint), "--vae", str(vae_path),
               "--steps", "2", "--resolution", "32", "--preview", str(preview), "--quiet"])
    assert rc == 0 and preview.exists()
    if out.exists():
        assert abs(trimesh.load(out).bounds.mean(0)[0] - 5.0) < 1.5
    capsys.readouterr()
    bad = tmp_path / "bad.obj"
    bad.write_text("not a mesh at all\n" * 5)
    missing_out = tmp_path / "never.obj"
    rc = main(["refine", str(bad), "-o", str(missing_out), "--ckpt", str(flow.checkpoint),
               "--vae", str(vae_path)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("dg3dlab: error:") and len(err.strip().splitlines()) == 1
    assert not missing_out.exists()
    rc = main(["refine", str(src), "-o", str(tmp_path / "x.obj"), "--image", str(bad),
               "--ckpt", str(flow.checkpoint), "--vae", str(vae_path)])
    assert rc == 2 and "image" in capsys.readouterr().err
    rc = main(["refine", str(src), "-o", str(tmp_path / "x.xyz"), "--ckpt", str(flow.checkpoint),
               "--vae", str(vae_path)])
    assert rc == 2


def test_train_flow_and_eval_flow_cli(smoke_vae, smoke_pairs, tmp_path, capsys):
    """The stage-2 commands: train-flow writes a checkpoint + manifest; eval-flow --json
    prints one object with n_shapes, refined, coarse and vae_coarse."""
    import json

    _, vae_path = smoke_vae
    out = tmp_path / "cli_flow.pt"
    rc = main(["train-flow", "--preset", "smoke", "--variant", "no-tm", "--steps", "2", "--out", str(out),
               "--vae", str(vae_path), "--data", str(smoke_pairs), "--quiet"])
    assert rc == 0 and out.exists()
    manifest = json.loads(out.with_suffix(".manifest.json").read_text())
    assert manifest["variant"] == "no-tm" and manifest["steps"] == 2 and manifest["command"].startswith("dg3dlab train-flow")
    capsys.readouterr()
    rc = main(["eval-flow", "--ckpt", str(out), "--vae", str(vae_path), "--data", str(smoke_pairs),
               "--json", "--max-shapes", "1", "--points", "1000", "--resolution", "24", "--steps", "2"])
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    assert report["n_shapes"] == 1
    for row in ("refined", "coarse", "vae_coarse"):
        assert set(report[row]) == {"iou", "chamfer_l1", "fscore", "normal_consistency", "chamfer_l2",
                                    "fscore_02"}
    rc = main(["eval-flow", "--ckpt", str(tmp_path / "missing.pt"), "--vae", str(vae_path),
               "--data", str(smoke_pairs), "--json"])
    err = capsys.readouterr().err
    assert rc == 2 and "checkpoint not found" in err and len(err.strip().splitlines()) == 1


def test_refine_demo_writes_meshes_picture_and_metrics(flow, smoke_vae, tmp_path):
    """`make demo`'s refinement part, on two shipped samples with the smoke models."""
    import json
    import shutil

    from dg3dlab.data.samples import list_samples
    from dg3dlab.viz.demo import run_refine_demo

    samples = tmp_path / "samples"
    samples.mkdir()
    for s in list_samples()[:2]:
        for f in (s.fine, s.coarse, s.prompt):
            shutil.copy(f, samples / f.name)
    result = run_refine_demo(samples, tmp_path / "out", flow.checkpoint, smoke_vae[1], n_points=1000)
    assert result.picture.exists() and len(result.rows) == 2
    saved = json.loads(result.metrics_path.read_text())
    for row in saved["rows"]:
        assert (tmp_path / "out" / f"refined_{row['family']}.ply").exists()
        assert set(row["refined"]) == set(row["coarse"]) == {"chamfer_l1", "fscore", "iou",
                                                             "normal_consistency"}
    assert "refined" in result.summary()


def test_refined_mesh_is_identical_for_the_same_seed(flow, smoke_vae):
    refiner, _ = build_refiner_from_checkpoint(flow.checkpoint, smoke_vae[0])
    mesh = trimesh.creation.icosphere(3, radius=0.4)
    settings = RefineSettings(steps=2, resolution=24, noise_level=50, seed=7)
    a, b = (refine_mesh(refiner, smoke_vae[0], mesh, settings=settings) for _ in range(2))
    np.testing.assert_array_equal(a.refined.vertices, b.refined.vertices)
    np.testing.assert_array_equal(a.refined.faces, b.refined.faces)
    # the seed matters: it picks the surface samples, the query points and the augmentation noise
    c = refine_mesh(refiner, smoke_vae[0], mesh, settings=replace(settings, seed=8))
    assert (a.refined.vertices.shape != c.refined.vertices.shape
            or not np.array_equal(a.refined.vertices, c.refined.vertices))


def test_pixel_aligned_prompt_reads_the_image_where_each_token_sits():
    """Token features come from where the token's anchor projects: repainting the picture around
    one anchor changes that token's features and not those of a token across the frame."""
    from dg3dlab.geometry.render import front_camera
    from dg3dlab.refiner.config import DIT_PRESETS
    from dg3dlab.refiner.image_encoder import project_to_image
    from dg3dlab.refiner.model import Refiner

    torch.manual_seed(0)
    refiner = Refiner(DIT_PRESETS["smoke"], image=True, image_size=64, pixel_aligned=True)
    anchors = torch.tensor([[[-0.35, 0.35, 0.3], [0.35, -0.35, 0.3]]])    # top-left, bottom-right
    image = torch.full((1, 64, 64, 3), 255, dtype=torch.uint8)
    with torch.no_grad():
        prompt = refiner.encode_images(image, anchors)
    assert prompt.pixel.shape == (1, 2, refiner.dit.config.token_feature_dim)
    uv = project_to_image(anchors, front_camera())[0]
    col, row = ((uv[0] + 1) * 32).long().tolist()                          # token 0's pixel
    painted = image.clone()
    painted[0, row - 2:row + 3, col - 2:col + 3] = 0
    with torch.no_grad():
        changed = refiner.encode_images(painted, anchors)
    assert float((changed.pixel[0, 0] - prompt.pixel[0, 0]).abs().max()) > 0.1
    torch.testing.assert_close(changed.pixel[0, 1], prompt.pixel[0, 1])
    with pytest.raises(ValueError, match="anchor"):
        refiner.encode_images(image)
    dropped = prompt.masked(torch.tensor([False]))
    assert float(dropped.tokens.abs().max()) == 0 and float(dropped.pixel.abs().max()) == 0
    uncond = prompt.unconditional()
    assert float(uncond.pixel.abs().max()) == 0 and uncond.tokens.shape == prompt.tokens.shape


def test_anchor_transport_states_and_a_constant_velocity_moves_the_anchors_by_its_integral():
    """State = (z·s, offset·a); the training target carries fine − coarse query point; with the
    output layer's weights zero the velocity is its bias b, so K Euler steps move the anchors by
    exactly b / a (the integral of a constant over t ∈ [0, 1])."""
    from dg3dlab.refiner.latents import LatentPairs
    from dg3dlab.refiner.config import DIT_PRESETS
    from dg3dlab.refiner.model import Refiner
    from dg3dlab.refiner.train import _batch, set_scales
    from dg3dlab.refiner.sampling import sample_latents

    torch.manual_seed(0)
    refiner = Refiner(DIT_PRESETS["smoke"], image=False, transport_anchors=True)
    c, m = DIT_PRESETS["smoke"].latent_channels, 6
    rng = np.random.default_rng(0)
    cq = rng.uniform(-0.4, 0.4, (3, m, 3)).astype(np.float32)
    fq = (cq + rng.normal(0, 0.02, cq.shape)).astype(np.float32)
    lp = LatentPairs("nn", "train", "x", rng.normal(0, 3, (3, m, c)).astype(np.float32),
                     rng.normal(0, 3, (3, m, c)).astype(np.float32), cq, fq,
                     np.zeros((3, 8, 8, 3), np.uint8), np.arange(3), np.array(["a"] * 3),
                     np.zeros(3), np.ones(3))
    set_scales(refiner, lp)
    a, s = float(refiner.anchor_scale), float(refiner.latent_scale)
    assert a == pytest.approx(1 / (fq - cq).std(), rel=1e-5) and s == pytest.approx(1 / lp.z1.std(), rel=1e-5)
    batch = _batch(lp, np.arange(3), refiner, "cpu")
    assert batch["z1"].shape == (3, m, c + 3)
    np.testing.assert_allclose(batch["z1"][..., c:].numpy(), (fq - cq) * a, rtol=1e-5, atol=1e-6)
    assert float(batch["z0"][..., c:].abs().max()) == 0                 # the coarse anchors, offset 0
    z, moved = refiner.from_state(batch["z1"], batch["anchors"])        # round trip
    np.testing.assert_allclose(z.numpy(), lp.z1, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(moved.numpy(), fq, atol=1e-6)

    bias = torch.tensor([0.5, -1.0, 2.0])
    with torch.no_grad():
        refiner.dit.out.weight.zero_()
        refiner.dit.out.bias.zero_()
        refiner.dit.out.bias[c:] = bias
    traj = sample_latents(refiner, batch["z0"][:1], None, steps=4)
    z, moved = refiner.from_state(traj.final, batch["anchors"][:1])
    np.testing.assert_allclose(z.numpy(), lp.z0[:1], rtol=1e-5, atol=1e-5)   # tokens untouched
    np.testing.assert_allclose((moved - batch["anchors"][:1]).numpy(),
                               np.broadcast_to(bias.numpy() / a, (1, m, 3)), rtol=1e-5)
