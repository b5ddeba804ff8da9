"""The ``diffusion`` row (ε-prediction DDPM + DDIM) and the anchor features of the noise-start rows,
against closed forms; smoke training and checkpoint round trips of the new variants."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from dg3dlab.core.checkpoint import load_checkpoint, save_checkpoint
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.refiner.config import (DIT_PRESETS, FLOW_TRAIN_PRESETS, FlowTrainConfig, RefineSettings,
                                    variant_config)
from dg3dlab.refiner.diffusion import (COSINE_SCHEDULE, DDIMTrajectory, clean_and_noise, ddim,
                                       ddim_levels, diffusion_time, v_target)
from dg3dlab.refiner.flow import NoiseSchedule, euler, guided
from dg3dlab.refiner.model import Refiner, build_refiner_from_checkpoint
from dg3dlab.refiner.sampling import refine_latent, sample_latents
from dg3dlab.refiner.train import flow_loss, train_flow

SMOKE = DIT_PRESETS["smoke"]
C = SMOKE.latent_channels
ALPHA_BAR = NoiseSchedule().alpha_bar
SHIPPED_REFINER = Path(__file__).resolve().parents[1] / "data_samples/checkpoints/refiner_classroom.pt"


def _perturb(model, seed=1):
    """Move every weight off its (partly zero) initial value, so the DiT's output is not 0."""
    torch.manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model


def _exact_eps(x0):
    """The ε-network that is exact for x0: ε(x, t) = (x − sqrt(ᾱ_k)·x0) / sqrt(1 − ᾱ_k), k = 1000·t
    (0 at level 0, where x = x0 and ε has no weight)."""
    def eps(x, t):
        k = (t.double() * 1000).round().long()
        ab = torch.as_tensor(ALPHA_BAR, dtype=x.dtype)[k].view(-1, 1, 1)
        return torch.where(ab < 1, (x - ab.sqrt() * x0) / (1 - ab).clamp_min(1e-300).sqrt(), 0.0)
    return eps


def test_forward_noising_matches_hand_computed_values():
    g = torch.Generator().manual_seed(0)
    z1 = torch.randn(2, 3, 4, generator=g, dtype=torch.float64)
    eps = torch.randn(2, 3, 4, generator=g, dtype=torch.float64)
    betas = [1e-4 + (0.02 - 1e-4) * i / 999 for i in range(1000)]
    for k in (0, 1, 250, 999):
        ab = math.prod(1 - b for b in betas[:k])                 # ᾱ_k = Π_{i ≤ k} (1 − β_i)
        hand = math.sqrt(ab) * z1 + math.sqrt(1 - ab) * eps
        torch.testing.assert_close(NoiseSchedule().noised(z1, k, eps), hand, rtol=1e-12, atol=1e-12)
    per_row = NoiseSchedule().noised(z1, torch.tensor([10, 600]), eps)
    for row, k in enumerate((10, 600)):
        torch.testing.assert_close(per_row[row], NoiseSchedule().noised(z1[row:row + 1], k, eps[row:row + 1])[0])
    assert not torch.allclose(per_row[0], per_row[1])
    with pytest.raises(TypeError, match="integer"):
        NoiseSchedule().noised(z1, 10.0, eps)
    torch.testing.assert_close(diffusion_time(torch.tensor([0, 250, 999])), torch.tensor([0.0, 0.25, 0.999]))


def test_ddpm_loss_is_zero_for_an_oracle_network_and_reads_the_drawn_noise():
    """The diffusion objective's loss (through flow_loss) feeds x_k at time k/1000 and the coarse
    states; an oracle that inverts x_k = sqrt(ᾱ_k)·z1 + sqrt(1 − ᾱ_k)·ε returns ε, so the loss is
    0; a zero network scores the mean of ε² with ε drawn from ``gen`` — every state channel, the
    anchor offsets included."""
    refiner = Refiner(SMOKE, image=False, path="diffusion", transport_anchors=True)
    g = torch.Generator().manual_seed(3)
    z0, z1 = (torch.randn(4, 6, C + 3, generator=g, dtype=torch.float64) for _ in range(2))
    batch = {"z0": z0, "z1": z1, "images": None, "anchors": torch.zeros(4, 6, 3)}
    cfg = FlowTrainConfig()
    seen = {}

    def oracle(x, t, prompt, coarse, guidance=1.0, anchors=None):
        seen["levels"] = (t * 1000).round().long()
        assert int(seen["levels"].min()) > 0      # (seed 0 draws no level 0, where ε is unreadable)
        assert coarse is z0
        return _exact_eps(z1)(x, t)

    refiner.predict = oracle
    loss = flow_loss(refiner, batch, cfg, np.random.default_rng(0), torch.Generator().manual_seed(0))
    assert float(loss) < 1e-12
    np.testing.assert_array_equal(seen["levels"].numpy(), np.random.default_rng(0).integers(0, 1000, 4))

    refiner.predict = lambda x, t, *a, **k: torch.zeros_like(x)
    loss = flow_loss(refiner, batch, cfg, np.random.default_rng(0), torch.Generator().manual_seed(0))
    eps = torch.randn(z1.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert float(loss) == pytest.approx(float(eps.pow(2).mean()), rel=1e-6) and float(loss) > 0.5
    refiner.predict = lambda x, t, *a, **k: _exact_eps(z0)(x, t)          # exact for the wrong x0
    assert float(flow_loss(refiner, batch, cfg, np.random.default_rng(0),
                           torch.Generator().manual_seed(0))) > 1e-3


@pytest.mark.parametrize("steps", [1, 2, 7, 10, 50, 1000])
def test_ddim_with_an_exact_network_recovers_x0_from_noise_in_any_number_of_steps(steps):
    """Every state lies on x(ᾱ) = sqrt(ᾱ)·x0 + sqrt(1 − ᾱ)·ε0, ε0 the start's noise at level 999,
    and the last one (ᾱ = 1) is x0."""
    g = torch.Generator().manual_seed(steps)
    x0, noise = (torch.randn(2, 5, 3, generator=g, dtype=torch.float64) for _ in range(2))
    traj = ddim(_exact_eps(x0), noise, steps)
    assert isinstance(traj, DDIMTrajectory) and traj.states.shape == (steps + 1, 2, 5, 3)
    torch.testing.assert_close(traj.final, x0, rtol=0, atol=1e-5)
    ab = torch.as_tensor(ALPHA_BAR)[traj.levels].view(-1, 1, 1, 1)
    eps0 = (noise - math.sqrt(ALPHA_BAR[999]) * x0) / math.sqrt(1 - ALPHA_BAR[999])
    torch.testing.assert_close(traj.states, ab.sqrt() * x0 + (1 - ab).sqrt() * eps0, rtol=0, atol=1e-5)


@pytest.mark.parametrize("steps", [1, 4, 10])
def test_ddim_with_a_zero_network_scales_the_noise_by_one_over_sqrt_alpha_bar(steps):
    """ε̂ = 0: each step multiplies x by sqrt(ᾱ_b / ᾱ_a), so the end is x_T / sqrt(ᾱ_999)."""
    noise = torch.randn(1, 4, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    traj = ddim(lambda x, t: torch.zeros_like(x), noise, steps)
    torch.testing.assert_close(traj.final, noise / math.sqrt(ALPHA_BAR[999]))


def test_ddim_levels_are_evenly_spaced_and_the_network_is_called_once_per_step():
    np.testing.assert_array_equal(ddim_levels(10), [999, 899, 799, 699, 599, 499, 399, 299, 199, 99, 0])
    np.testing.assert_array_equal(ddim_levels(1), [999, 0])
    np.testing.assert_array_equal(ddim_levels(1000)[:-1], np.arange(999, -1, -1))
    for steps in (3, 7, 50):
        gaps = -np.diff(ddim_levels(steps)[:-1])
        assert len(ddim_levels(steps)) == steps + 1 and gaps.max() - gaps.min() <= 1
        assert abs(gaps.mean() - 1000 / steps) < 1
    for bad in (0, 1001):
        with pytest.raises(ValueError, match="steps"):
            ddim_levels(bad)
    for steps in (1, 6, 25):
        times, calls = [], {"euler": 0}

        def count(x, t):
            times.append(float(t[0]))
            return torch.zeros_like(x)

        def count_euler(x, t):
            calls["euler"] += 1
            return torch.zeros_like(x)

        traj = ddim(count, torch.zeros(2, 3, 4), steps)
        euler(count_euler, torch.zeros(2, 3, 4), steps)
        assert len(times) == steps == calls["euler"]
        np.testing.assert_allclose(times, ddim_levels(steps)[:-1] / 1000, rtol=1e-6)
        np.testing.assert_allclose(traj.times.numpy(), ddim_levels(steps) / 1000, rtol=1e-6)


def _dit_calls(refiner, **kwargs):
    """How many times sample_latents runs the refiner's DiT."""
    calls = []
    hook = refiner.dit.register_forward_hook(lambda *_: calls.append(1))
    try:
        sample_latents(refiner, **kwargs)
    finally:
        hook.remove()
    return len(calls)


def test_sampling_a_diffusion_refiner_costs_as_many_network_calls_as_euler():
    torch.manual_seed(0)
    z0 = torch.randn(2, 8, C + 3)
    anchors = torch.rand(2, 8, 3) - 0.5
    images = torch.randint(0, 256, (2, 32, 32, 3), dtype=torch.uint8)
    rows = {path: Refiner(SMOKE, image=True, image_size=32, path=path, pixel_aligned=True,
                          transport_anchors=True).eval() for path in ("noise", "diffusion")}
    for steps, guidance in ((4, 1.0), (4, 3.0), (9, 1.0)):
        kw = dict(z0=z0, images=images, steps=steps, guidance=guidance, anchors=anchors)
        expected = steps * (1 if guidance == 1.0 else 2)
        assert _dit_calls(rows["noise"], **kw) == _dit_calls(rows["diffusion"], **kw) == expected
    traj = sample_latents(rows["diffusion"], z0, images, 4, anchors=anchors, seed=5)
    assert isinstance(traj, DDIMTrajectory) and traj.final.shape == z0.shape
    # the same pure-noise start as the noise → fine row, on every state channel
    flow = sample_latents(rows["noise"], z0, images, 4, anchors=anchors, seed=5)
    torch.testing.assert_close(traj.states[0], flow.states[0])
    assert float(traj.states[0][..., C:].abs().max()) > 0.1
    assert float(traj.final.std()) > 0   # the untrained network predicts ε̂ = 0: noise / sqrt(ᾱ_999)
    torch.testing.assert_close(traj.final, traj.states[0] / math.sqrt(ALPHA_BAR[999]))
    with pytest.raises(ValueError, match="DDIM"):
        sample_latents(rows["diffusion"], z0, images, 4, sampler="heun", anchors=anchors)


def test_guidance_on_eps_scale_one_is_the_conditional_noise():
    refiner = _perturb(Refiner(SMOKE, image=True, image_size=32, path="diffusion", pixel_aligned=True))
    g = torch.Generator().manual_seed(0)
    x, coarse = torch.randn(2, 8, C, generator=g), torch.randn(2, 8, C, generator=g)
    anchors = torch.rand(2, 8, 3, generator=g) - 0.5
    t = torch.tensor([0.999, 0.3])
    with torch.no_grad():
        prompt = refiner.encode_images(torch.randint(0, 256, (2, 32, 32, 3), dtype=torch.uint8), anchors)
        cond = refiner.dit(x, t, prompt.tokens, coarse, prompt.pixel)
        uncond = refiner.dit(x, t, torch.zeros_like(prompt.tokens), coarse, torch.zeros_like(prompt.pixel))
        torch.testing.assert_close(refiner.predict(x, t, prompt, coarse, 1.0), cond)
        assert float((cond - uncond).abs().max()) > 1e-4       # the prompt matters, so scale matters
        torch.testing.assert_close(refiner.predict(x, t, prompt, coarse, 3.0), uncond + 3.0 * (cond - uncond))
        torch.testing.assert_close(refiner.predict(x, t, prompt, coarse, 3.0), guided(cond, uncond, 3.0))
        # DDIM with guidance is DDIM on the guided ε
        z0 = coarse
        traj = sample_latents(refiner, z0, torch.zeros(2, 32, 32, 3, dtype=torch.uint8), 3, guidance=2.0,
                              anchors=anchors, seed=1)
        p0 = refiner.encode_images(torch.zeros(2, 32, 32, 3, dtype=torch.uint8), anchors)
        start = torch.randn(z0.shape, generator=torch.Generator().manual_seed(1))
        by_hand = ddim(lambda z, tt: guided(refiner.dit(z, tt, p0.tokens, z0, p0.pixel),
                                            refiner.dit(z, tt, 0 * p0.tokens, z0, 0 * p0.pixel), 2.0),
                       start, 3)
        torch.testing.assert_close(traj.final, by_hand.final)


def test_straightness_of_the_exact_ddim_path_is_that_of_a_circular_arc():
    """x0 ⊥ ε0, ‖x0‖ = ‖ε0‖ = 1: the exact path x = cos θ·x0 + sin θ·ε0 (cos θ = sqrt(ᾱ)) is a
    circular arc from θ_999 to 0, chord / length = sqrt(2 − 2·cos θ_999) / θ_999 (→ 2√2/π as
    ᾱ_999 → 0); one step is a single segment, straightness 1."""
    x0 = torch.tensor([[[1.0, 0.0]]], dtype=torch.float64)
    c = math.sqrt(ALPHA_BAR[999])
    noise = torch.tensor([[[c, math.sqrt(1 - c * c)]]], dtype=torch.float64)    # level 999 of x0, ε0
    arc = math.sqrt(2 - 2 * c) / math.acos(c)
    assert ddim(_exact_eps(x0), noise, 1).straightness() == pytest.approx(1.0)
    assert ddim(_exact_eps(x0), noise, 500).straightness() == pytest.approx(arc, rel=1e-5)
    assert arc == pytest.approx(2 * math.sqrt(2) / math.pi, rel=1e-2)


@pytest.mark.parametrize("path", ["noise", "diffusion"])
def test_anchor_features_reach_the_network_only_through_the_anchor_embedding(path):
    """Same weights, the anchor columns of the token-feature layer zeroed: the anchored refiner is
    the plain one. With them set, permuting the anchors changes its output (also unconditional:
    the anchors are not part of the prompt); the plain refiner does not read the anchors."""
    kw = dict(image=True, image_size=32, path=path, pixel_aligned=True)
    plain = _perturb(Refiner(SMOKE, **kw))
    anchored = Refiner(SMOKE, **kw, anchor_features=True)
    extra = anchored.anchor_embedding.out_dim
    assert anchored.dit.config.token_feature_dim == plain.dit.config.token_feature_dim + extra
    state = plain.state_dict()
    w = state["dit.token_feature_in.weight"]
    state["dit.token_feature_in.weight"] = torch.cat([w, torch.zeros(w.shape[0], extra)], 1)
    anchored.load_state_dict(state)
    g = torch.Generator().manual_seed(0)
    x, coarse = torch.randn(2, 8, C, generator=g), torch.randn(2, 8, C, generator=g)
    anchors = torch.rand(2, 8, 3, generator=g) - 0.5
    perm = torch.randperm(8, generator=g)
    t = torch.tensor([0.5, 0.1])
    with torch.no_grad():
        prompt = plain.encode_images(torch.randint(0, 256, (2, 32, 32, 3), dtype=torch.uint8), anchors)
        out = plain.predict(x, t, prompt, coarse)
        torch.testing.assert_close(plain.predict(x, t, prompt, coarse, anchors=anchors[:, perm]), out)
        torch.testing.assert_close(anchored.predict(x, t, prompt, coarse, anchors=anchors), out)
        anchored.dit.token_feature_in.weight[:, -extra:].normal_(0, 0.5, generator=g)
        for p in (prompt, prompt.unconditional(), None):
            a = anchored.predict(x, t, p, coarse, anchors=anchors)
            b = anchored.predict(x, t, p, coarse, anchors=anchors[:, perm])
            assert float((a - b).abs().max()) > 1e-3
        with pytest.raises(ValueError, match="anchor"):
            anchored.predict(x, t, prompt, coarse)
    # without an image the anchor embedding is the whole per-token feature
    bare = Refiner(SMOKE, image=False, path=path, anchor_features=True)
    assert bare.dit.config.token_feature_dim == extra and not bare.pixel_aligned


CFG = replace(FLOW_TRAIN_PRESETS["smoke"], steps=4, eval_every=2, checkpoint_every=2)


@pytest.mark.parametrize("variant", ["diffusion", "diffusion-anchored", "cross-attn-anchored",
                                     "diffusion-v"])
def test_new_variants_train_and_reload(variant, smoke_vae, smoke_pairs, tmp_path):
    vae = smoke_vae[0]
    cfg = variant_config(CFG, variant)
    result = train_flow(tmp_path / f"{variant}.pt", vae, smoke_pairs, cfg, dit_preset="smoke",
                        variant=variant, progress=False)
    assert [r["step"] for r in result.history] == [2, 4]
    for key in ("train_loss", "latent_mse_refined", "straightness"):
        assert np.isfinite(result.history[-1][key])
    refiner, payload = build_refiner_from_checkpoint(result.checkpoint, vae)
    assert payload["variant"] == variant
    assert refiner.path == {"cross-attn-anchored": "noise", "diffusion-v": "diffusion-v"}.get(
        variant, "diffusion")
    assert refiner.anchor_features == variant.endswith("-anchored")
    assert refiner.transport_anchors and refiner.pixel_aligned and refiner.dit.coarse_in is not None
    if refiner.path != "noise":   # an ε- or v-prediction target is about unit scale: the loss is near 1
        assert 0.2 < result.history[0]["train_loss"] < 5
    z0 = torch.zeros(1, vae.config.n_tokens, C + 3)
    anchors = torch.rand(1, vae.config.n_tokens, 3) - 0.5
    traj = sample_latents(refiner, z0, torch.zeros(1, 32, 32, 3, dtype=torch.uint8), 3, anchors=anchors)
    assert traj.states.shape[0] == 4 and torch.isfinite(traj.final).all()
    assert isinstance(traj, DDIMTrajectory) == (refiner.path != "noise")
    # the whole path from surface samples, as refine_mesh runs it
    surface = sample_surface(trimesh.creation.icosphere(3, radius=0.4), 2000, seed=0)
    traj, at = refine_latent(refiner, vae, surface.points, surface.normals,
                             np.zeros((32, 32, 3), np.uint8), RefineSettings(steps=2, resolution=24))
    assert traj.states.shape == (3, 1, vae.config.n_tokens, C + 3)
    z, moved = refiner.from_state(traj.final, at)
    assert z.shape == (1, vae.config.n_tokens, C) and moved.shape == at.shape


def test_checkpoints_without_anchor_features_still_load(smoke_vae, smoke_pairs, tmp_path):
    shipped = load_checkpoint(SHIPPED_REFINER, "flow")
    assert "anchor_features" not in shipped["train_config"]        # made before the field existed
    refiner, _ = build_refiner_from_checkpoint(SHIPPED_REFINER)
    assert not refiner.anchor_features and refiner.path == "data"
    result = train_flow(tmp_path / "d.pt", smoke_vae[0], smoke_pairs,
                        variant_config(replace(CFG, steps=1, eval_every=1, checkpoint_every=1), "diffusion"),
                        dit_preset="smoke", variant="diffusion", progress=False)
    payload = load_checkpoint(result.checkpoint, "flow")
    del payload["train_config"]["anchor_features"]
    old = save_checkpoint(tmp_path / "old.pt", payload)
    refiner, _ = build_refiner_from_checkpoint(old, smoke_vae[0])
    assert refiner.path == "diffusion" and not refiner.anchor_features


# ------------------------------------------------------------------ v-prediction, cosine schedule

COS_AB = COSINE_SCHEDULE.alpha_bar


def _exact_v(x0, alpha_bar):
    """The v-network exact for x0 on a schedule ``alpha_bar``: from x = sqrt(ᾱ)·x0 + sqrt(1 − ᾱ)·ε,
    v = sqrt(ᾱ)·ε − sqrt(1 − ᾱ)·x0 = (sqrt(ᾱ)·x − x0) / sqrt(1 − ᾱ) (−x0 at ᾱ = 0), k = 1000·t."""
    def v(x, t):
        k = (t.double() * 1000).round().long()
        ab = torch.as_tensor(alpha_bar, dtype=x.dtype)[k].view(-1, 1, 1)
        return (ab.sqrt() * x - x0) / (1 - ab).clamp_min(1e-300).sqrt()
    return v


def test_cosine_schedule_matches_its_closed_form_and_ends_at_zero_snr():
    s = 0.008
    f = lambda u: math.cos((u + s) / (1 + s) * math.pi / 2) ** 2
    for k in (0, 1, 100, 500, 999):
        assert COS_AB[k] == pytest.approx(f(k / 1000) / f(0), rel=1e-12)
    assert COS_AB[0] == 1.0 and COS_AB[1000] == 0.0 and np.all(np.diff(COS_AB) < 0)
    assert COSINE_SCHEDULE.signal_to_noise(1000) == 0.0 and COSINE_SCHEDULE.betas[-1] == 1.0
    np.testing.assert_allclose(np.cumprod(1 - COSINE_SCHEDULE.betas), COS_AB[1:], rtol=1e-10)
    np.testing.assert_allclose(np.cumprod(1 - NoiseSchedule().betas), ALPHA_BAR[1:], rtol=1e-10)
    # the sampler's last evaluated level: σ/α 0.34 (ε, offset levels) vs 0.17 (v, trailing) at 10 steps
    last_eps, last_v = ddim_levels(10)[-2], ddim_levels(10, spacing="trailing")[-2]
    assert (last_eps, last_v) == (99, 100)
    assert 1 / math.sqrt(NoiseSchedule().signal_to_noise(99)) == pytest.approx(0.335, abs=0.002)
    assert 1 / math.sqrt(COSINE_SCHEDULE.signal_to_noise(100)) == pytest.approx(0.170, abs=0.002)
    with pytest.raises(ValueError, match="kind"):
        NoiseSchedule(kind="sigmoid")


def test_trailing_levels_start_at_the_pure_noise_level():
    np.testing.assert_array_equal(ddim_levels(10, spacing="trailing"),
                                  [1000, 900, 800, 700, 600, 500, 400, 300, 200, 100, 0])
    np.testing.assert_array_equal(ddim_levels(1, spacing="trailing"), [1000, 0])
    with pytest.raises(ValueError, match="spacing"):
        ddim_levels(10, spacing="leading")


def test_v_target_and_the_readout_invert_each_other():
    g = torch.Generator().manual_seed(0)
    x0, eps = (torch.randn(3, 4, 5, generator=g, dtype=torch.float64) for _ in range(2))
    for k in (1, 370, 999, 1000):
        ab = float(COS_AB[k])
        x = COSINE_SCHEDULE.noised(x0, k, eps)
        v = v_target(x0, k, eps)
        torch.testing.assert_close(v, math.sqrt(ab) * eps - math.sqrt(1 - ab) * x0)   # by hand
        got_x0, got_eps = clean_and_noise(x, v, ab, "v")
        torch.testing.assert_close(got_x0, x0)
        torch.testing.assert_close(got_eps, eps)
    torch.testing.assert_close(v_target(x0, 1000, eps), -x0)        # at zero SNR: predict the data
    with pytest.raises(ValueError, match="prediction"):
        clean_and_noise(x, v, 0.5, "x0")


@pytest.mark.parametrize("schedule_name", ["cosine", "linear"])
@pytest.mark.parametrize("steps", [1, 3, 10, 1000])
def test_ddim_with_an_exact_v_network_recovers_x0_in_any_number_of_steps(steps, schedule_name):
    schedule = COSINE_SCHEDULE if schedule_name == "cosine" else NoiseSchedule()
    g = torch.Generator().manual_seed(steps)
    x0, noise = (torch.randn(2, 5, 3, generator=g, dtype=torch.float64) for _ in range(2))
    traj = ddim(_exact_v(x0, schedule.alpha_bar), noise, steps, schedule, prediction="v",
                spacing="trailing")
    torch.testing.assert_close(traj.final, x0, rtol=0, atol=1e-8)
    assert int(traj.levels[0]) == 1000


@pytest.mark.parametrize("steps", [1, 4, 10])
def test_ddim_with_a_zero_v_network_shrinks_the_noise_by_the_cosines_of_its_steps(steps):
    """v̂ = 0 reads x̂0 = sqrt(ᾱ_a)·x, ε̂ = sqrt(1 − ᾱ_a)·x; with ᾱ = cos²θ a step multiplies x by
    cos(θ_a − θ_b): the untrained network returns a shrunken start (about the latents' mean, 0),
    not ε's blown-up one."""
    noise = torch.randn(1, 4, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    traj = ddim(lambda x, t: torch.zeros_like(x), noise, steps, COSINE_SCHEDULE, prediction="v",
                spacing="trailing")
    theta = np.arccos(np.sqrt(COS_AB[ddim_levels(steps, spacing="trailing")]))
    factor = float(np.prod(np.cos(theta[:-1] - theta[1:])))
    torch.testing.assert_close(traj.final, factor * noise)
    assert factor < 0.5 if steps == 1 else factor < 1


def test_v_loss_is_zero_for_an_oracle_and_draws_levels_one_to_n():
    refiner = Refiner(SMOKE, image=False, path="diffusion-v", transport_anchors=True)
    assert refiner.objective.output == "v" and refiner.objective.schedule.kind == "cosine"
    g = torch.Generator().manual_seed(3)
    z0, z1 = (torch.randn(64, 6, C + 3, generator=g, dtype=torch.float64) for _ in range(2))
    batch = {"z0": z0, "z1": z1, "images": None, "anchors": torch.zeros(64, 6, 3)}
    seen = {}

    def oracle(x, t, prompt, coarse, guidance=1.0, anchors=None):
        seen["levels"] = (t * 1000).round().long()
        assert coarse is z0
        return _exact_v(z1, COS_AB)(x, t)

    refiner.predict = oracle
    cfg = FlowTrainConfig(cond_dropout=0.0)
    loss = flow_loss(refiner, batch, cfg, np.random.default_rng(0), torch.Generator().manual_seed(0))
    assert float(loss) < 1e-20
    np.testing.assert_array_equal(seen["levels"].numpy(), np.random.default_rng(0).integers(1, 1001, 64))
    refiner.predict = lambda x, t, *a, **k: torch.zeros_like(x)
    loss = flow_loss(refiner, batch, cfg, np.random.default_rng(0), torch.Generator().manual_seed(0))
    eps = torch.randn(z1.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    v = v_target(z1, seen["levels"], eps)
    assert float(loss) == pytest.approx(float(v.pow(2).mean()), rel=1e-6)
