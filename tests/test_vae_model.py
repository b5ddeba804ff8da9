"""The VecSet VAE and its parts: embedding, attention, KL, token correspondence, overfitting."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch

from dg3dlab.nn.attention import Attention, CrossAttentionBlock, SelfAttentionBlock
from dg3dlab.nn.embedding import FourierEmbedding
from dg3dlab.vae.config import VAE_PRESETS
from dg3dlab.vae.model import Encoded, VecSetVAE, build_vae, count_parameters


def sphere_cloud(n: int, radius: float = 0.3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """(1, n, 3) points uniformly on a sphere and their outward unit normals."""
    g = torch.Generator().manual_seed(seed)
    d = torch.nn.functional.normalize(torch.randn(1, n, 3, generator=g), dim=-1)
    return radius * d, d


@pytest.fixture(scope="module")
def smoke() -> VecSetVAE:
    torch.manual_seed(0)
    return build_vae("smoke", encoder_self_layers=1).eval()  # + one encoder self-attention block


@pytest.fixture(scope="module")
def batch(smoke):
    n = smoke.config.n_points
    g = torch.Generator().manual_seed(1)
    points = torch.rand(2, n, 3, generator=g) - 0.5
    normals = torch.nn.functional.normalize(torch.randn(2, n, 3, generator=g), dim=-1)
    queries = torch.rand(2, 100, 3, generator=g) - 0.5
    return points, normals, queries


# --- embedding ---------------------------------------------------------------------------

def test_fourier_embedding_closed_form():
    emb = FourierEmbedding(n_frequencies=8)
    assert emb.out_dim == 3 * (2 * 8 + 1)
    xyz = torch.tensor([0.25, -0.1, 0.4])
    out = emb(xyz.view(1, 1, 3))[0, 0]
    assert out.shape == (emb.out_dim,)
    torch.testing.assert_close(out[:3], xyz)
    for d in range(3):
        for k in range(8):
            angle = math.pi * 2 ** k * float(xyz[d])
            assert out[3 + d * 8 + k].item() == pytest.approx(math.sin(angle), abs=1e-5)
            assert out[3 + 24 + d * 8 + k].item() == pytest.approx(math.cos(angle), abs=1e-5)
    # x = 0.25: sin(π/4), sin(π/2), sin(π), sin(2π), …
    assert out[3:7].tolist() == pytest.approx([math.sqrt(0.5), 1.0, 0.0, 0.0], abs=1e-5)
    assert FourierEmbedding(4, include_input=False).out_dim == 24


# --- attention ---------------------------------------------------------------------------

def test_attention_matches_manual_softmax():
    torch.manual_seed(0)
    attn = Attention(q_dim=8, kv_dim=6, width=12, heads=3)
    x, ctx = torch.randn(2, 5, 8), torch.randn(2, 7, 6)
    q = attn.q_proj(x).view(2, 5, 3, 4).transpose(1, 2)
    k = attn.k_proj(ctx).view(2, 7, 3, 4).transpose(1, 2)
    v = attn.v_proj(ctx).view(2, 7, 3, 4).transpose(1, 2)
    w = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(4), dim=-1)
    manual = attn.out_proj((w @ v).transpose(1, 2).reshape(2, 5, 12))
    torch.testing.assert_close(attn(x, ctx), manual, atol=1e-5, rtol=1e-5)


def test_blocks_shapes_and_query_equivariance():
    torch.manual_seed(0)
    cross = CrossAttentionBlock(16, 2, context_width=10)
    self_block = SelfAttentionBlock(16, 2)
    x, ctx = torch.randn(2, 9, 16), torch.randn(2, 13, 10)
    assert cross(x, ctx).shape == (2, 9, 16)
    assert self_block(x).shape == (2, 9, 16)
    perm = torch.randperm(9)
    torch.testing.assert_close(cross(x[:, perm], ctx), cross(x, ctx)[:, perm], atol=1e-5, rtol=0)
    torch.testing.assert_close(self_block(x[:, perm]), self_block(x)[:, perm], atol=1e-5, rtol=0)
    # … and invariant to the order of the context
    torch.testing.assert_close(cross(x, ctx[:, torch.randperm(13)]), cross(x, ctx), atol=1e-5, rtol=0)


def test_local_encoder_token_reads_only_its_nearest_points(batch):
    model = build_vae("smoke", encoder_neighbours=16).eval()
    points, normals = batch[0][:1], batch[1][:1]
    with torch.no_grad():
        enc = model.encode(points, normals, sample=False, query_seed=0)
        d = torch.cdist(enc.query_points[0, :1], points[0])[0]               # (N,)
        far = d > d.sort().values[15]                                        # all but its 16 nearest
        moved = points.clone()   # the rest of the surface pushed twice as far from X0[0]: still not nearest
        moved[0, far] = 2 * points[0, far] - enc.query_points[0, :1]
        moved_enc = model.encode(moved, normals, query_points=enc.query_points, sample=False)
    torch.testing.assert_close(moved_enc.mean[0, 0], enc.mean[0, 0])
    assert not torch.allclose(moved_enc.mean[0, 1:], enc.mean[0, 1:])


# --- KL ----------------------------------------------------------------------------------

def _encoded(mean, logvar) -> Encoded:
    mean, logvar = torch.as_tensor(mean).view(1, -1, 1), torch.as_tensor(logvar).view(1, -1, 1)
    return Encoded(z=mean, mean=mean, logvar=logvar, query_points=torch.zeros(1, mean.shape[1], 3))


def test_kl_closed_form():
    assert _encoded([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]).kl().item() == 0.0
    # ½(μ² + σ² − 1 − log σ²): (μ=1, σ²=1) → 0.5, (μ=0, σ²=2) → ½(1 − ln 2); mean of the two
    expected = (0.5 + 0.5 * (1 - math.log(2))) / 2
    assert _encoded([1.0, 0.0], [0.0, math.log(2)]).kl().item() == pytest.approx(expected, rel=1e-6)


# --- the VAE -----------------------------------------------------------------------------

def test_smoke_shapes(smoke, batch):
    points, normals, queries = batch
    cfg = smoke.config
    out = smoke(points, normals, queries)
    assert out.sdf.shape == (2, 100)
    enc = out.encoded
    for t in (enc.z, enc.mean, enc.logvar):
        assert t.shape == (2, cfg.n_tokens, cfg.latent_channels)
    assert enc.query_points.shape == (2, cfg.n_tokens, 3)
    assert smoke.decode(enc.z).shape == (2, cfg.n_tokens, cfg.width)
    assert enc.kl().ndim == 0 and torch.isfinite(enc.kl())


def test_normals_required_iff_used(batch):
    points, normals, queries = batch
    with_normals = build_vae("smoke")
    with pytest.raises(ValueError, match="normals"):
        with_normals.encode(points)
    without = build_vae("smoke", use_normals=False)
    assert without(points, None, queries).sdf.shape == (2, 100)


def test_select_query_points_deterministic_and_from_input(smoke, batch):
    points = batch[0]
    a = smoke.select_query_points(points, seed=3)
    b = smoke.select_query_points(points, seed=3)
    c = smoke.select_query_points(points, seed=4)
    assert a.shape == (2, smoke.config.n_tokens, 3)
    assert torch.equal(a, b) and not torch.equal(a, c)
    for i in range(2):   # every query point is one of the input points, none repeated
        same = (a[i][:, None, :] == points[i][None, :, :]).all(dim=-1)        # (M, N)
        assert same.any(dim=1).all()
        assert len(torch.unique(same.float().argmax(dim=1))) == smoke.config.n_tokens


def test_permuting_query_points_permutes_tokens(smoke, batch):
    points, normals, _ = batch
    qp = smoke.select_query_points(points, seed=0)
    perm = torch.randperm(qp.shape[1], generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        mean = smoke.encode(points, normals, qp, sample=False).mean
        mean_perm = smoke.encode(points, normals, qp[:, perm], sample=False).mean
        torch.testing.assert_close(mean_perm, mean[:, perm], atol=1e-5, rtol=0)
        # decoded tokens permute too, and the SDF does not care about token order
        tokens = smoke.decode(mean)
        torch.testing.assert_close(smoke.decode(mean[:, perm]), tokens[:, perm], atol=1e-5, rtol=0)
        q = batch[2]
        torch.testing.assert_close(smoke.query(tokens[:, perm], q, qp[:, perm]),
                                   smoke.query(tokens, q, qp), atol=1e-5, rtol=0)


def test_sampling_reproducible_by_generator(smoke, batch):
    points, normals, _ = batch
    qp = smoke.select_query_points(points, seed=0)
    with torch.no_grad():
        z1 = smoke.encode(points, normals, qp, generator=torch.Generator().manual_seed(7)).z
        z2 = smoke.encode(points, normals, qp, generator=torch.Generator().manual_seed(7)).z
        z3 = smoke.encode(points, normals, qp, generator=torch.Generator().manual_seed(8)).z
        enc = smoke.encode(points, normals, qp, sample=False)
    assert torch.equal(z1, z2) and not torch.equal(z1, z3)
    assert torch.equal(enc.z, enc.mean)


def test_sdf_function_matches_forward(smoke, batch):
    points, normals, queries = batch
    qp = smoke.select_query_points(points[:1], seed=0)
    with torch.no_grad():
        ref = smoke(points[:1], normals[:1], queries[:1], query_points=qp, sample=False).sdf[0]
        z = smoke.encode(points[:1], normals[:1], qp, sample=False).z
    for chunk in (65536, 7):   # one chunk, and many ragged ones
        out = smoke.sdf_function(z, qp, chunk=chunk)(queries[0].numpy())
        assert isinstance(out, np.ndarray) and out.dtype == np.float32 and out.shape == (100,)
        np.testing.assert_allclose(out, ref.numpy(), atol=1e-5)
    fast = smoke.sdf_function(z, qp, bf16=True)(queries[0].numpy())
    assert fast.dtype == np.float32 and np.abs(fast - ref.numpy()).max() < 0.05
    with pytest.raises(ValueError):
        smoke.sdf_function(torch.cat([z, z]), torch.cat([qp, qp]))


def test_parameter_counts():
    counts = {name: count_parameters(VecSetVAE(cfg)) for name, cfg in VAE_PRESETS.items()}
    print("VAE parameters:", {k: f"{v:,}" for k, v in counts.items()})
    assert counts["smoke"] < counts["lecture"] < counts["classroom"] < counts["paper"]
    assert 1.0e6 < counts["classroom"] < 1.5e6   # the prototype at this size had ~1.1 M


def test_smoke_vae_overfits_a_sphere():
    """A few hundred steps fit one analytic sphere (r = 0.3) well enough to mesh it."""
    torch.manual_seed(0)
    model = build_vae("smoke")
    g = torch.Generator().manual_seed(0)
    points, normals = sphere_cloud(model.config.n_points, seed=0)
    qp = model.select_query_points(points, seed=0)
    steps = 400
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=1e-3, total_steps=steps, pct_start=0.1)

    def true_sdf(x):
        return x.norm(dim=-1) - 0.3

    start = time.perf_counter()
    for _ in range(steps):
        uniform = (torch.rand(1, 1024, 3, generator=g) - 0.5) * 1.1            # [-0.55, 0.55]³
        near = sphere_cloud(1024, seed=int(torch.randint(1 << 30, (1,), generator=g)))[0]
        near = near + 0.02 * torch.randn(near.shape, generator=g)
        q = torch.cat([uniform, near], dim=1)
        out = model(points, normals, q, query_points=qp, sample=False)
        loss = (out.sdf - true_sdf(q).clamp(-0.1, 0.1)).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    elapsed = time.perf_counter() - start

    with torch.no_grad():
        z = model.encode(points, normals, qp, sample=False).z
    x = (np.random.default_rng(1).random((20000, 3)) - 0.5) * 1.1
    pred_inside = model.sdf_function(z, qp)(x) < 0
    true_inside = np.linalg.norm(x, axis=1) < 0.3
    iou = (pred_inside & true_inside).sum() / (pred_inside | true_inside).sum()
    print(f"sphere overfit: {steps} steps in {elapsed:.1f} s, final L1 {loss.item():.4f}, IoU {iou:.3f}")
    assert iou >= 0.95


def test_local_decoder_reads_only_the_k_nearest_tokens():
    """A token outside a query's k nearest anchors cannot change that query's output."""
    from dg3dlab.nn.attention import LocalCrossAttentionBlock

    torch.manual_seed(0)
    block = LocalCrossAttentionBlock(width=16, heads=2, neighbours=4).eval()
    anchors = torch.rand(1, 20, 3) - 0.5
    tokens = torch.randn(1, 20, 16)
    q = torch.rand(1, 5, 3) - 0.5
    x = torch.randn(1, 5, 16)
    near = block.neighbour_mask(q, anchors)[0, 0]                     # (5, 20)
    assert near.sum(-1).tolist() == [4] * 5
    d = torch.cdist(q, anchors)[0]
    assert torch.equal(near, d <= d.sort(-1).values[:, 3:4])          # exactly the 4 nearest
    far = int((~near[0]).nonzero()[0])
    changed = tokens.clone()
    changed[0, far] += 10.0
    with torch.no_grad():
        a, b = block(x, q, tokens, anchors), block(x, q, changed, anchors)
    torch.testing.assert_close(a[0, 0], b[0, 0])


@pytest.mark.parametrize("window", [False, True])
def test_local_vae_needs_anchors_and_uses_them(batch, window):
    model = build_vae("smoke", decoder_attention="local", decoder_neighbours=4,
                      decoder_window=window).eval()
    points, normals, queries = batch[:3]
    with torch.no_grad():
        enc = model.encode(points[:1], normals[:1], sample=False, query_seed=0)
        with pytest.raises(ValueError, match="anchors"):
            model.sdf_function(enc.z)
        ref = model(points[:1], normals[:1], queries[:1], query_points=enc.query_points,
                    sample=False).sdf[0]
        # one chunk; then many, with the queries sorted along a Morton curve and put back
        for chunk in (4096, 16):
            sdf = model.sdf_function(enc.z, enc.query_points, chunk=chunk)(queries[0].numpy())
            np.testing.assert_allclose(sdf, ref.numpy(), atol=1e-5)
    with pytest.raises(ValueError, match="decoder_attention"):
        build_vae("smoke", decoder_attention="sparse")


def test_windowed_local_attention_is_continuous_where_the_nearest_set_changes():
    """Plain k-nearest attention jumps where a query's k nearest anchors change; with the window
    a token leaves with weight 0, so a 1e-4 step changes the output by O(1e-4) there too."""
    from dg3dlab.nn.attention import LocalCrossAttentionBlock, knn_index

    torch.manual_seed(2)
    anchors = torch.rand(1, 40, 3) - 0.5
    tokens = torch.randn(1, 40, 32) * 3
    x = torch.randn(1, 20000, 32)
    q = torch.rand(1, 20000, 3) - 0.5
    step = torch.nn.functional.normalize(torch.randn(1, 20000, 3), dim=-1) * 1e-4
    jumps = {}
    for window in (False, True):
        block = LocalCrossAttentionBlock(width=32, heads=4, neighbours=6, window=window).eval()
        with torch.no_grad():
            change = (block(x, q, tokens, anchors) - block(x, q + step, tokens, anchors)).norm(dim=-1)[0]
        switched = (knn_index(q, anchors, 6).sort(-1).values
                    != knn_index(q + step, anchors, 6).sort(-1).values).any(-1)[0]
        assert 10 < int(switched.sum()) < 1000               # a few queries cross a switch
        jumps[window] = change[switched], change[~switched]
    # (an untrained block is steep: its offset features reach frequency ~10³)
    plain_switch, plain_smooth = jumps[False]
    assert plain_switch.min() > 10 * plain_smooth.max()         # a jump at every switch
    window_switch, window_smooth = jumps[True]
    assert window_switch.max() <= window_smooth.max()           # no larger than a step elsewhere
    # the window's weights: 1 − d²/r² of the 6 nearest, r the 7th's distance
    block = LocalCrossAttentionBlock(width=32, heads=4, neighbours=6, window=True)
    near, log_w = block.windowed(knn_index(q, anchors, 7), q, anchors)
    d = torch.cdist(q, anchors)[0].sort(-1).values
    torch.testing.assert_close(log_w[0].exp().sort(-1, descending=True).values,
                               1 - d[:, :6] ** 2 / d[:, 6:7] ** 2, atol=1e-5, rtol=1e-5)
    assert near.shape == (1, 20000, 6)


@pytest.mark.parametrize("window", [False, True])
def test_local_attention_equals_the_masked_reference(window):
    """attend (gather k logits, scatter k weights) = SDPA over all M with the k-NN mask, in
    outputs and in gradients; the CPU k-d tree neighbours = brute-force cdist + topk."""
    from dg3dlab.nn.attention import LocalCrossAttentionBlock, knn_index

    torch.manual_seed(1)
    block = LocalCrossAttentionBlock(width=32, heads=4, neighbours=6, window=window)
    anchors = torch.rand(2, 40, 3) - 0.5
    tokens = torch.randn(2, 40, 32, requires_grad=True)
    q = torch.rand(2, 300, 3) - 0.5
    x = torch.randn(2, 300, 32)
    brute = torch.cdist(q, anchors).topk(6, dim=-1, largest=False).indices
    assert torch.equal(knn_index(q, anchors, 6).sort(-1).values, brute.sort(-1).values)
    outs, grads = [], []
    for masked in (False, True):
        block.masked_reference = masked
        out = block(x, q, tokens, anchors)
        (g,) = torch.autograd.grad(out.square().sum(), tokens)
        outs.append(out.detach()); grads.append(g)
    torch.testing.assert_close(outs[0], outs[1], atol=1e-4, rtol=1e-4)   # fp32 rounding, ×10 offsets
    assert float((grads[0] - grads[1]).norm() / grads[1].norm()) < 1e-4  # |g| up to ~150 here
    # decoding one shape without gradients reads only the tokens some query needs
    with torch.no_grad():
        block.masked_reference = False
        sparse_path = block(x[:1], q[:1], tokens[:1], anchors[:1])
        block.masked_reference = True
        torch.testing.assert_close(sparse_path, block(x[:1], q[:1], tokens[:1], anchors[:1]),
                                   atol=1e-4, rtol=1e-4)
        # under bf16 autocast the weights and centres stay fp32 (bf16 ones: 0.073 here)
        block.masked_reference = False
        with torch.autocast("cpu", dtype=torch.bfloat16):
            rounded = block(x[:1], q[:1], tokens[:1], anchors[:1]).float()
        assert float((rounded - sparse_path).norm() / sparse_path.norm()) < 0.03
