"""The refiner's objectives (one per path) against hand computations: each loss's inputs and value
from the same draws made by hand, each sampler step by its closed form, the registry, the DiT's
time features derived from the schedule, and checkpoints of both stored DiT-config formats."""

import math
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dg3dlab.core.checkpoint import load_checkpoint, save_checkpoint
from dg3dlab.refiner.config import DIT_PRESETS, FlowTrainConfig
from dg3dlab.refiner.dit import DiT, timestep_features
from dg3dlab.refiner.model import Refiner, build_refiner, build_refiner_from_checkpoint
from dg3dlab.refiner.objectives import OBJECTIVES, get_objective
from dg3dlab.refiner.sampling import sample_latents
from dg3dlab.refiner.train import flow_loss

SMOKE = DIT_PRESETS["smoke"]
C, M, B = SMOKE.latent_channels, 6, 4
SHIPPED_REFINER = Path(__file__).resolve().parents[1] / "data_samples/checkpoints/refiner_classroom.pt"


def _alpha_bar(k: int) -> float:
    """ᾱ_k of the linear schedule β_i = 1e-4 + (0.02 − 1e-4)·(i − 1)/999, by hand."""
    return math.prod(1 - (1e-4 + (0.02 - 1e-4) * i / 999) for i in range(k))


def _perturb(model, seed=1):
    torch.manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model


def _batch(state_channels, seed=3):
    g = torch.Generator().manual_seed(seed)
    z0, z1 = (torch.randn(B, M, state_channels, generator=g, dtype=torch.float64) for _ in range(2))
    images = torch.randint(0, 256, (B, 32, 32, 3), generator=g, dtype=torch.uint8)
    return {"z0": z0, "z1": z1, "images": images, "anchors": torch.rand(B, M, 3, generator=g) - 0.5}


def test_the_registry_names_each_path_once():
    assert list(OBJECTIVES) == ["data", "noise", "diffusion", "diffusion-v", "diffusion-v-linear"]
    for name, objective in OBJECTIVES.items():
        assert objective.name == name and get_objective(name) is objective
        refiner = Refiner(SMOKE, image=False, path=name)
        assert refiner.objective is objective and refiner.path == name
        # a noise start reads the coarse tokens by cross-attention, the data path does not
        assert (refiner.dit.coarse_in is not None) == objective.starts_from_noise
    assert [o.starts_from_noise for o in OBJECTIVES.values()] == [False, True, True, True, True]
    assert [o.output for o in OBJECTIVES.values()] == ["velocity", "velocity", "noise", "v", "v"]
    assert [OBJECTIVES[p].schedule.kind for p in ("diffusion", "diffusion-v", "diffusion-v-linear")] \
        == ["linear", "cosine", "linear"]
    assert OBJECTIVES["diffusion"].samplers == OBJECTIVES["diffusion-v"].samplers == ("euler", "ddim")
    with pytest.raises(ValueError, match="'data', 'noise', 'diffusion'"):
        get_objective("flow")
    with pytest.raises(ValueError, match="path must be one of"):
        Refiner(SMOKE, path="flow")


@pytest.mark.parametrize("path", ["data", "noise"])
def test_the_flow_loss_is_the_straight_path_from_the_drawn_source(path):
    """From the same seeds by hand: level k ~ U{0..400}, ε from ``gen`` (augmenting z0, or the
    noise start), t ~ U[0, 1), condition dropout; z_t = (1 − t)·src + t·z1, target z1 − src."""
    refiner = Refiner(SMOKE, image=True, image_size=32, path=path, transport_anchors=True)
    batch = _batch(C + 3)
    cfg = FlowTrainConfig(noise_aug_max=400, cond_dropout=0.5)
    seen = {}

    def network(z, t, prompt, coarse, guidance=1.0, anchors=None):
        seen.update(z=z, t=t, prompt=prompt, coarse=coarse, anchors=anchors)
        return 0.5 * z

    refiner.predict = network
    loss = flow_loss(refiner, batch, cfg, np.random.default_rng(7), torch.Generator().manual_seed(8))
    rng, gen = np.random.default_rng(7), torch.Generator().manual_seed(8)
    levels = rng.integers(0, 401, B)
    eps = torch.randn(B, M, C + 3, generator=gen, dtype=torch.float64)
    if path == "data":
        ab = torch.tensor([_alpha_bar(int(k)) for k in levels], dtype=torch.float64)[:, None, None]
        src = ab.sqrt() * batch["z0"] + (1 - ab).sqrt() * eps
    else:
        src = eps
    t = torch.from_numpy(rng.random(B))
    keep = rng.random(B) >= 0.5
    z_t = (1 - t[:, None, None]) * src + t[:, None, None] * batch["z1"]
    torch.testing.assert_close(seen["t"], t)
    torch.testing.assert_close(seen["z"], z_t, rtol=1e-10, atol=1e-10)
    assert seen["coarse"] is batch["z0"] and seen["anchors"] is batch["anchors"]
    tokens = refiner.encode_images(batch["images"]).tokens
    assert 0 < keep.sum() < B   # both kinds of rows occur with these seeds
    for row in range(B):
        expected = tokens[row] if keep[row] else torch.zeros_like(tokens[row])
        torch.testing.assert_close(seen["prompt"].tokens[row], expected)
    hand = (0.5 * z_t - (batch["z1"] - src)).pow(2).mean()
    assert float(loss) == pytest.approx(float(hand), rel=1e-6)   # the loss is taken in float32


def test_the_diffusion_loss_noises_the_fine_latent_at_the_drawn_level():
    """k ~ U{0..999} from ``rng``, ε from ``gen``: input x_k = sqrt(ᾱ_k)·z1 + sqrt(1 − ᾱ_k)·ε at
    time k / 1000, loss ‖ε̂ − ε‖²."""
    refiner = Refiner(SMOKE, image=False, path="diffusion")
    batch = {**_batch(C), "images": None}
    seen = {}

    def network(x, t, prompt, coarse, guidance=1.0, anchors=None):
        seen.update(x=x, t=t, coarse=coarse)
        return 2.0 * x

    refiner.predict = network
    loss = flow_loss(refiner, batch, FlowTrainConfig(), np.random.default_rng(4),
                     torch.Generator().manual_seed(5))
    levels = np.random.default_rng(4).integers(0, 1000, B)
    eps = torch.randn(B, M, C, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    ab = torch.tensor([_alpha_bar(int(k)) for k in levels], dtype=torch.float64)[:, None, None]
    x_k = ab.sqrt() * batch["z1"] + (1 - ab).sqrt() * eps
    torch.testing.assert_close(seen["x"], x_k, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(seen["t"], torch.from_numpy(levels / 1000.0))
    assert seen["coarse"] is batch["z0"]
    assert float(loss) == pytest.approx(float((2.0 * x_k - eps).pow(2).mean()), rel=1e-6)


def test_the_data_source_is_the_coarse_latent_or_its_augmentation_and_a_noise_start_ignores_it():
    z0 = torch.randn(2, M, C, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    data = Refiner(SMOKE, image=False, path="data")
    assert data.source(z0, 0) is z0
    eps = torch.randn(z0.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    hand = math.sqrt(_alpha_bar(100)) * z0 + math.sqrt(1 - _alpha_bar(100)) * eps
    torch.testing.assert_close(data.source(z0, 100, torch.Generator().manual_seed(1)), hand,
                               rtol=1e-10, atol=1e-10)
    for path in ("noise", "diffusion"):
        start = Refiner(SMOKE, image=False, path=path).source(z0, 100, torch.Generator().manual_seed(1))
        torch.testing.assert_close(start, eps)   # pure noise whatever the level


@pytest.mark.parametrize("sampler", ["euler", "heun"])
def test_flow_sampling_is_the_hand_written_ode_step(sampler):
    refiner = _perturb(Refiner(SMOKE, image=False, path="data"))
    z0 = torch.randn(2, M, C, generator=torch.Generator().manual_seed(0))
    traj = sample_latents(refiner, z0, None, 3, sampler=sampler)

    def v(z, t):
        return refiner.dit(z, torch.full((2,), t), None, None, None)

    z = z0
    with torch.no_grad():
        for i in range(3):
            t, dt = i / 3, 1 / 3
            if sampler == "euler":
                z = z + dt * v(z, t)
            else:
                k1 = v(z, t)
                z = z + 0.5 * dt * (k1 + v(z + dt * k1, t + dt))
    torch.testing.assert_close(traj.final, z)
    torch.testing.assert_close(traj.times, torch.tensor([0, 1 / 3, 2 / 3, 1.0]))


def test_ddim_sampling_is_the_closed_form_step_at_the_trailing_levels():
    """Three DDIM steps by hand at levels 999, 665, 332 (then ᾱ = 1): x̂0 = (x − sqrt(1 − ᾱ_a)·ε̂)
    / sqrt(ᾱ_a), x ← sqrt(ᾱ_b)·x̂0 + sqrt(1 − ᾱ_b)·ε̂, from the noise drawn from the seed."""
    refiner = _perturb(Refiner(SMOKE, image=False, path="diffusion"))
    z0 = torch.randn(2, M, C, generator=torch.Generator().manual_seed(0))
    traj = sample_latents(refiner, z0, None, 3, sampler="ddim", seed=9)
    np.testing.assert_array_equal(traj.levels.numpy(), [999, 665, 332, 0])
    x = torch.randn(z0.shape, generator=torch.Generator().manual_seed(9))
    levels = [999, 665, 332]
    with torch.no_grad():
        for i, a in enumerate(levels):
            ab_a = _alpha_bar(a)
            ab_b = _alpha_bar(levels[i + 1]) if i + 1 < len(levels) else 1.0
            e = refiner.dit(x, torch.full((2,), a / 1000), None, z0, None)
            x0 = (x - math.sqrt(1 - ab_a) * e) / math.sqrt(ab_a)
            x = math.sqrt(ab_b) * x0 + math.sqrt(1 - ab_b) * e
    torch.testing.assert_close(traj.final, x, rtol=1e-4, atol=1e-5)
    # "euler" is DDIM too on this objective; a flow sampler is refused with the choices named
    torch.testing.assert_close(sample_latents(refiner, z0, None, 3, seed=9).final, traj.final)
    with pytest.raises(ValueError, match="'euler' or 'ddim'"):
        sample_latents(refiner, z0, None, 3, sampler="heun")
    with pytest.raises(ValueError, match="'euler' or 'heun'"):
        sample_latents(Refiner(SMOKE, image=False), z0, None, 3, sampler="ddim")


def test_the_time_features_are_those_of_the_schedules_integer_level():
    """t = k / n_levels → cos / sin of k·f_j, f_j = 10000^(−j / (dim/2)): the DiT's scale T is the
    schedule's n_levels (1000), so DDPM level k and diffusion time k / T share their features."""
    dit = DiT(SMOKE)
    assert dit.time_scale == OBJECTIVES["diffusion"].schedule.n_levels == 1000
    assert dit.time_dim == SMOKE.time_dim == 256
    k = torch.tensor([0.0, 17.0, 999.0])
    freqs = torch.tensor([10_000.0 ** (-j / 128) for j in range(128)], dtype=torch.float64)
    hand = torch.cat([torch.cos(k[:, None].double() * freqs), torch.sin(k[:, None].double() * freqs)], 1)
    torch.testing.assert_close(timestep_features(k / 1000, 256, scale=dit.time_scale).double(), hand,
                               rtol=1e-4, atol=1e-4)


def test_the_stored_dit_config_holds_the_vaes_channels_and_old_checkpoints_convert(tmp_path):
    """A new checkpoint stores C as latent_channels and the 3 anchor channels apart; one written
    before that field (C + 3 as latent_channels, no time_dim) loads to the same refiner."""
    cfg = replace(FlowTrainConfig(), image_size=32, pixel_aligned=True, transport_anchors=True)
    torch.manual_seed(0)
    refiner = _perturb(build_refiner("smoke", cfg, C, M))
    stored = asdict(refiner.dit.config)
    assert stored["latent_channels"] == C and stored["extra_state_channels"] == 3
    assert refiner.state_channels == refiner.dit.config.state_channels == C + 3
    payload = {"kind": "flow", "model": refiner.state_dict(), "train_config": asdict(cfg),
               "dit_config": stored, "vae_sha256": "-"}
    old_dit = {k: v for k, v in stored.items() if k not in ("extra_state_channels", "time_dim")}
    old_dit["latent_channels"] = C + 3
    old_train = {k: v for k, v in asdict(cfg).items()
                 if k not in ("anchor_frequencies", "adam_beta1", "adam_beta2")}
    z0 = torch.randn(1, M, C + 3, generator=torch.Generator().manual_seed(2))
    anchors = torch.rand(1, M, 3, generator=torch.Generator().manual_seed(3)) - 0.5
    images = torch.zeros(1, 32, 32, 3, dtype=torch.uint8)
    finals = []
    for name, p in (("new", payload), ("old", {**payload, "dit_config": old_dit,
                                                "train_config": old_train})):
        loaded, _ = build_refiner_from_checkpoint(save_checkpoint(tmp_path / f"{name}.pt", p))
        assert loaded.latent_channels == C and loaded.dit.config == refiner.dit.config
        finals.append(sample_latents(loaded, z0, images, 2, 2.0, 50, anchors=anchors).final)
    torch.testing.assert_close(finals[0], finals[1], rtol=0, atol=0)
    shipped = load_checkpoint(SHIPPED_REFINER, "flow")
    assert "extra_state_channels" not in shipped["dit_config"]     # written before the field
    loaded, _ = build_refiner_from_checkpoint(SHIPPED_REFINER)
    assert shipped["dit_config"]["latent_channels"] == loaded.state_channels == loaded.latent_channels + 3
