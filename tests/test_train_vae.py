import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from dg3dlab.vae.autoencoding import decode_token_subset, encode_surface, ensemble_sdf, reconstruct
from dg3dlab.core.checkpoint import load_checkpoint
from dg3dlab.cli import main
from dg3dlab.data.pairs import PairDataset
from dg3dlab.core.errors import CheckpointError
from dg3dlab.core.training import WeightEMA, lr_factor, state_path
from dg3dlab.vae.train import build_vae_from_checkpoint, train_vae
from dg3dlab.vae.config import vae_presets

MODEL, TRAIN = vae_presets("smoke")
TRAIN = replace(TRAIN, steps=12, eval_every=6, checkpoint_every=6)


@pytest.fixture(scope="module")
def pairs(smoke_pairs):
    return smoke_pairs


@pytest.fixture(scope="module")
def trained(pairs, tmp_path_factory):
    out = tmp_path_factory.mktemp("vae") / "vae.pt"
    return train_vae(out, MODEL, TRAIN, pairs, progress=False)


def _weights(path):
    return load_checkpoint(path, "vae")["model"]


def test_training_writes_weights_state_and_history(trained):
    assert trained.checkpoint.exists() and state_path(trained.checkpoint).exists()
    assert [h["step"] for h in trained.history] == [6, 12]
    assert all(np.isfinite(v) for h in trained.history for v in h.values() if not isinstance(v, str))
    assert {h["precision"] for h in trained.history} <= {"fp32", "bf16"}
    assert trained.checkpoint.with_suffix(".history.json").exists()


def test_same_seed_same_weights(trained, pairs, tmp_path):
    again = train_vae(tmp_path / "again.pt", MODEL, TRAIN, pairs, progress=False)
    a, b = _weights(trained.checkpoint), _weights(again.checkpoint)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_equals_uninterrupted(trained, pairs, tmp_path):
    out = tmp_path / "resumed.pt"
    first = train_vae(out, MODEL, TRAIN, pairs, progress=False, stop_after=5)
    assert first.steps == 5 and load_checkpoint(state_path(out), "vae-train")["step"] == 5
    train_vae(out, MODEL, TRAIN, pairs, resume=True, progress=False)
    a, b = _weights(trained.checkpoint), _weights(out)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_with_other_settings_is_refused(trained, pairs, tmp_path):
    out = tmp_path / "x.pt"
    train_vae(out, MODEL, TRAIN, pairs, progress=False, stop_after=2)
    with pytest.raises(CheckpointError, match="other settings"):
        train_vae(out, MODEL, replace(TRAIN, lr=0.5), pairs, resume=True, progress=False)


def test_corrupt_and_mismatched_checkpoints_give_clear_errors(trained, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(trained.checkpoint.read_bytes()[:2000])
    with pytest.raises(CheckpointError, match="corrupt"):
        build_vae_from_checkpoint(bad)
    with pytest.raises(CheckpointError, match="expected 'vae'"):
        build_vae_from_checkpoint(state_path(trained.checkpoint))
    payload = torch.load(trained.checkpoint, weights_only=True)
    payload["model_config"]["width"] = 48                       # another preset's shape
    torch.save(payload, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="do not fit"):
        build_vae_from_checkpoint(tmp_path / "other.pt")
    payload = torch.load(trained.checkpoint, weights_only=True)
    first = next(iter(payload["model"]))
    payload["model"][first] = payload["model"][first] + 1       # flipped bits
    torch.save(payload, tmp_path / "flipped.pt")
    with pytest.raises(CheckpointError, match="checksum"):
        build_vae_from_checkpoint(tmp_path / "flipped.pt")


def test_cli_rejects_corrupt_checkpoint_in_one_line(trained, tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["eval-vae", "--ckpt", str(bad), "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "corrupt" in err[0]


def test_lr_schedule_warmup_then_cosine():
    cfg = replace(TRAIN, steps=100, warmup=10, min_lr_ratio=0.1)
    assert lr_factor(0, cfg) == pytest.approx(0.1) and lr_factor(9, cfg) == pytest.approx(1.0)
    assert lr_factor(10, cfg) == pytest.approx(1.0) and lr_factor(100, cfg) == pytest.approx(0.1)
    assert lr_factor(55, cfg) == pytest.approx(0.1 + 0.9 * 0.5)


def test_reconstruct_and_token_subset(trained, pairs):
    model, _ = build_vae_from_checkpoint(trained.checkpoint)
    pair = PairDataset(pairs)[0]
    enc = encode_surface(model, pair.fine_points, pair.fine_normals, seed=1)
    assert enc.z.shape == (1, MODEL.n_tokens, MODEL.latent_channels)
    again = encode_surface(model, pair.fine_points, pair.fine_normals, seed=1)
    assert torch.equal(enc.z, again.z)                          # deterministic given the seed
    _mesh, kept = decode_token_subset(model, pair.fine_points, pair.fine_normals,
                                      keep=lambda q: (q > 0).all(axis=1), resolution=24)
    assert len(kept) < MODEL.n_tokens and (kept > 0).all()


def test_ensemble_sdf_is_the_mean_of_its_encodings_fields(trained, pairs):
    model, _ = build_vae_from_checkpoint(trained.checkpoint)
    pair = PairDataset(pairs)[0]
    x = np.random.default_rng(0).uniform(-0.5, 0.5, (500, 3)).astype(np.float32)
    fields = []
    for seed in (3, 4, 5):   # encoding k of an ensemble seeded 3 uses seed 3 + k
        enc = encode_surface(model, pair.fine_points, pair.fine_normals, seed=seed)
        fields.append(model.sdf_function(enc.z, enc.query_points)(x))
    assert not np.allclose(fields[0], fields[1])   # other points and anchors: another field
    one = ensemble_sdf(model, pair.fine_points, pair.fine_normals, 1, seed=3)(x)
    np.testing.assert_array_equal(one, fields[0])
    three = ensemble_sdf(model, pair.fine_points, pair.fine_normals, 3, seed=3)(x)
    np.testing.assert_allclose(three, (fields[0] + fields[1] + fields[2]) / 3, atol=1e-6)
    with pytest.raises(ValueError, match="encodings"):
        ensemble_sdf(model, pair.fine_points, pair.fine_normals, 0)


def test_reconstruct_at_a_level_meshes_the_shifted_field(trained, pairs):
    """level δ meshes {SDF = δ}: the zero set of SDF − δ, not the zero set itself."""
    from dg3dlab.geometry.grid import sdf_to_mesh

    model, _ = build_vae_from_checkpoint(trained.checkpoint)
    pair = PairDataset(pairs)[0]
    field = ensemble_sdf(model, pair.fine_points, pair.fine_normals, 1, seed=pair.index)
    shifted = sdf_to_mesh(lambda x: field(x) - 0.01, 24)
    at_level = reconstruct(model, pair.fine_points, pair.fine_normals, 24, seed=pair.index, level=0.01)
    np.testing.assert_allclose(at_level.vertices, shifted.vertices, atol=1e-5)
    zero = reconstruct(model, pair.fine_points, pair.fine_normals, 24, seed=pair.index)
    assert zero.vertices.shape != at_level.vertices.shape or not np.allclose(zero.vertices,
                                                                             at_level.vertices)


def test_eval_vae_encodings_reach_the_evaluation_and_the_record(trained, pairs, tmp_path, monkeypatch):
    """--encodings K and --level L are passed to every reconstruction and, with --record, kept in
    the command."""
    import shutil

    import dg3dlab.vae.evaluate as evaluate

    ckpt = tmp_path / "vae.pt"
    shutil.copy(trained.checkpoint, ckpt)
    seen = []
    real = evaluate.reconstruct
    monkeypatch.setattr(evaluate, "reconstruct",
                        lambda *a, **kw: seen.append((kw["encodings"], kw["level"])) or real(*a, **kw))
    assert main(["eval-vae", "--ckpt", str(ckpt), "--data", str(pairs), "--resolution", "16",
                 "--points", "1000", "--max-shapes", "1", "--encodings", "2", "--level", "0.002",
                 "--record", "--quiet"]) == 0
    assert seen == [(2, 0.002), (2, 0.002)]                       # VAE(fine) and VAE(coarse)
    record = json.loads(ckpt.with_suffix(".manifest.json").read_text())["eval"]
    assert "--encodings 2 --level 0.002" in record["command"] and record["n_shapes"] == 1


def test_training_leaves_denormals_alone_afterwards(trained, pairs, tmp_path):
    # flush-to-zero is process-wide CPU state: it must not outlive the training loop
    tiny = np.array([1e-310])                     # a subnormal float64
    model_cfg, train_cfg = vae_presets("smoke")
    train_vae(tmp_path / "v.pt", model_cfg, replace(train_cfg, steps=2), pairs, progress=False)
    assert (tiny * 1.0)[0] != 0.0 and torch.tensor([1e-40])[0].item() != 0.0


def test_init_warm_starts_from_a_checkpoint(trained, pairs, tmp_path):
    """--init: the fine-tune starts at the given weights (its first held-out loss is the start
    point's, far below a fresh model's), is on record, and refuses another architecture."""
    short = replace(TRAIN, steps=1, eval_every=1, checkpoint_every=1, lr=1e-9, warmup=1)
    fresh = train_vae(tmp_path / "fresh.pt", MODEL, short, pairs, progress=False)
    tuned = train_vae(tmp_path / "tuned.pt", MODEL, short, pairs, progress=False,
                      init=trained.checkpoint)
    start, tuned_w = _weights(trained.checkpoint), _weights(tuned.checkpoint)
    # lr 1e-9: one step leaves the weights where --init put them
    assert max(float((start[k].float() - tuned_w[k].float()).abs().max()) for k in start) < 1e-6
    assert tuned.history[-1]["fine_sdf_l1"] < fresh.history[-1]["fine_sdf_l1"]
    assert load_checkpoint(tuned.checkpoint, "vae")["init"]["steps"] == TRAIN.steps
    other = replace(MODEL, width=MODEL.width * 2)
    with pytest.raises(CheckpointError, match="same architecture"):
        train_vae(tmp_path / "x.pt", other, short, pairs, progress=False, init=trained.checkpoint)


def test_eval_vae_preview_draws_one_shape_per_family(trained, pairs, tmp_path, capsys):
    from PIL import Image

    from dg3dlab.vae.evaluate import evaluate_vae

    model, _ = build_vae_from_checkpoint(trained.checkpoint)
    report = evaluate_vae(model, pairs, resolution=24, n_points=2000, progress=False, keep_examples=3)
    families = [e["family"] for e in report.examples]
    assert 1 <= len(families) <= 3 and len(set(families)) == len(families)
    held = PairDataset(pairs, "heldout")
    assert set(families) <= {held[i].family for i in range(len(held))}
    assert all(set(e["meshes"]) == {"fine", "vae_fine", "coarse", "vae_coarse"} for e in report.examples)
    picture = tmp_path / "sub" / "vae.png"
    assert main(["eval-vae", "--ckpt", str(trained.checkpoint), "--data", str(pairs), "--resolution", "24",
                 "--points", "2000", "--preview", str(picture), "--preview-shapes", "2", "--quiet"]) == 0
    assert f"picture: {picture}" in capsys.readouterr().out
    width, height = Image.open(picture).size
    assert height > 300 and width > 100
    assert not list(picture.parent.glob("*.tmp*"))


def test_sharp_share_draws_near_queries_from_the_tightest_sigma(pairs):
    from dg3dlab.vae.train import VAETrainingData

    dataset = PairDataset(pairs, "train")
    data = VAETrainingData(dataset)
    sigmas = dataset.manifest["config"]["near_sigmas"]
    # the block called sharp really is the tightest σ's: its samples sit closer to the surface
    sharp_sdf = np.abs(data.sdf[:, 0, data.sharp_indices].astype(float))
    other_sdf = np.abs(data.sdf[:, 0, data.other_near_indices].astype(float))
    assert np.median(sharp_sdf) < 0.5 * np.median(other_sdf), sigmas
    n_queries, near_fraction = 64, 0.75
    n_near = 48   # round(64 · 0.75): the last 48 queries of each row are the near-surface ones
    for share, expect_sharp in ((1.0, n_near), (0.0, 0), (0.25, 12)):
        rng = np.random.default_rng(3)
        batch = data.batch(rng, 2, 128, n_queries, near_fraction, 1.0,
                           shapes=np.array([0, 1]), kinds=np.array([0, 0]), sharp_share=share)
        for row, s in enumerate((0, 1)):
            sharp = {tuple(p) for p in data.sdf_points[s, 0, data.sharp_indices].tolist()}
            drawn = batch["queries"][row, n_queries - n_near:].tolist()
            assert sum(tuple(p) in sharp for p in drawn) == expect_sharp
    # None keeps the proportional draw: the same numbers as before the knob existed
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    got = data.batch(rng_a, 2, 128, n_queries, near_fraction, 1.0,
                     shapes=np.array([0, 1]), kinds=np.array([0, 1]))
    s_total = data.sdf.shape[2]
    for row, (s, k) in enumerate(((0, 0), (1, 1))):
        rng_b.choice(data.points.shape[2], 128, replace=128 > data.points.shape[2])
        qi = np.concatenate([rng_b.integers(0, data.n_uniform, n_queries - n_near),
                             rng_b.integers(data.n_uniform, s_total, n_near)])
        np.testing.assert_array_equal(got["queries"][row].numpy(), data.sdf_points[s, k, qi])
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="sharp_share"):
            data.batch(np.random.default_rng(0), 1, 16, 8, 0.5, 1.0, sharp_share=bad)


def test_weight_ema_closed_form_and_swap():
    # weights held at w after starting from w0: the average is w + (w0 − w)·Π d_t,
    # d_t = min(decay, (1 + t) / (10 + t)) — hand-computed factors, not the class's own
    model = torch.nn.Linear(3, 2)
    w0 = {k: v.detach().clone() for k, v in model.state_dict().items()}
    ema = WeightEMA(model, decay=0.3)
    with torch.no_grad():
        for p in model.parameters():
            p.fill_(2.0)
    for _ in range(4):
        ema.update()
    factor = (2 / 11) * (3 / 12) * 0.3 * 0.3          # t = 1, 2 follow the warm-up; t ≥ 3 → 0.3
    for k, v in ema.average.items():
        np.testing.assert_allclose(v.numpy(), 2.0 + (w0[k].numpy() - 2.0) * factor, rtol=1e-6)
    with ema.swapped_in(model):
        assert torch.equal(model.weight, ema.average["weight"])
    assert (model.weight == 2.0).all() and (model.bias == 2.0).all()   # trained weights back
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError, match="ema_decay"):
            WeightEMA(model, bad)


def test_ema_checkpoint_is_the_average_and_training_is_unchanged(trained, pairs, tmp_path):
    cfg = replace(TRAIN, ema_decay=0.9)
    out = tmp_path / "ema.pt"
    run = train_vae(out, MODEL, cfg, pairs, progress=False)
    state = load_checkpoint(state_path(out), "vae-train")
    plain = _weights(trained.checkpoint)
    # the optimiser's trajectory is the plain run's: averaging only reads the weights
    assert all(torch.equal(state["model"][k], plain[k]) for k in plain)
    shipped = _weights(out)
    assert all(torch.equal(shipped[k], state["ema"]["average"][k]) for k in shipped)
    assert state["ema"]["updates"] == TRAIN.steps
    assert any(not torch.allclose(shipped[k], plain[k]) for k in plain if plain[k].is_floating_point())
    # the periodic evaluation measured the average, not the last weights
    assert run.history[-1]["fine_sdf_l1"] != trained.history[-1]["fine_sdf_l1"]
    # and an interrupted EMA run resumes to the same average
    again = tmp_path / "ema-resumed.pt"
    train_vae(again, MODEL, cfg, pairs, progress=False, stop_after=5)
    train_vae(again, MODEL, cfg, pairs, resume=True, progress=False)
    resumed = _weights(again)
    assert all(torch.equal(resumed[k], shipped[k]) for k in shipped)


def test_narrow_band_decode_matches_the_dense_one():
    """The shipped VAE on a shipped sample (it always draws a surface): the narrow-band decode
    (only cells near the coarse surface) gives the dense decode's mesh."""
    from dg3dlab.data.samples import default_vae_checkpoint, list_samples
    from dg3dlab.geometry.io import load_mesh, normalize_mesh
    from dg3dlab.geometry.sampling import sample_surface
    from scipy.spatial import cKDTree

    model, _ = build_vae_from_checkpoint(default_vae_checkpoint())
    sample = {s.family: s for s in list_samples()}["crate"]
    unit, _ = normalize_mesh(load_mesh(sample.fine))
    surface = sample_surface(unit, 8192, seed=0)
    dense = reconstruct(model, surface.points, surface.normals, 40, seed=1)
    band = reconstruct(model, surface.points, surface.normals, 40, seed=1, narrow_band=0.05)
    assert len(dense.faces) > 1000
    # Marching cubes on the same values gives the same vertices: every band vertex is a dense one,
    # and the dense vertices the band lacks (surfaces far from the input, if any) are few.
    band_to_dense = cKDTree(dense.vertices).query(band.vertices)[0]
    dense_to_band = cKDTree(band.vertices).query(dense.vertices)[0]
    assert band_to_dense.max() < 1e-5
    assert (dense_to_band < 1e-5).mean() > 0.98
