"""Rectified-flow paths, noise augmentation, guidance and samplers against closed forms."""

import math

import numpy as np
import pytest
import torch

from dg3dlab.refiner.flow import (NoiseSchedule, Trajectory, euler, flow_matching_loss, guided,
                                  heun, interpolate)


def test_interpolate_matches_hand_computed_values():
    z0 = torch.tensor([[[1.0, -2.0]]]).repeat(2, 1, 1)     # (2, 1, 2)
    z1 = torch.tensor([[[3.0, 2.0]]]).repeat(2, 1, 1)
    zt, u = interpolate(z0, z1, torch.tensor([0.25, 1.0]))
    torch.testing.assert_close(zt[0, 0], torch.tensor([1.5, -1.0]))   # 0.75·z0 + 0.25·z1
    torch.testing.assert_close(zt[1, 0], torch.tensor([3.0, 2.0]))
    torch.testing.assert_close(u, z1 - z0)
    zt0, _ = interpolate(z0, z1, torch.zeros(2))
    torch.testing.assert_close(zt0, z0)


def test_flow_matching_loss_is_mean_squared_error():
    v, u = torch.tensor([[1.0, 2.0]]), torch.tensor([[0.0, 0.0]])
    assert float(flow_matching_loss(v, u)) == pytest.approx(2.5)


def test_noise_schedule_values():
    s = NoiseSchedule()
    ab = s.alpha_bar
    assert ab.shape == (1001,) and ab[0] == 1.0
    beta2 = 1e-4 + (0.02 - 1e-4) / 999
    assert ab[1] == pytest.approx(1 - 1e-4, abs=1e-15)
    assert ab[2] == pytest.approx((1 - 1e-4) * (1 - beta2), abs=1e-15)
    assert np.all(np.diff(ab) < 0)
    assert ab[100] == pytest.approx(math.prod(1 - b for b in np.linspace(1e-4, 0.02, 1000)[:100]))
    # ln ᾱ_k ≈ −Σβ_i = −(k·β_1 + Δ·k(k−1)/2), Δ = (β_T − β_1)/999: ᾱ_100 ≈ 0.897, ᾱ_400 ≈ 0.196.
    for k in (100, 400):
        approx = math.exp(-(k * 1e-4 + (0.02 - 1e-4) / 999 * k * (k - 1) / 2))
        assert ab[k] == pytest.approx(approx, rel=0.01)


def test_noise_augmentation_formula_and_errors():
    s = NoiseSchedule()
    z0 = torch.randn(3, 5, 4, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(s.augment(z0, 0), z0)          # level 0 adds nothing
    g1, g2 = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    out = s.augment(z0, torch.tensor([0, 100, 400]), generator=g1)
    eps = torch.randn(z0.shape, generator=g2)
    ab = torch.tensor(s.alpha_bar, dtype=torch.float32)[[0, 100, 400]].view(3, 1, 1)
    torch.testing.assert_close(out, ab.sqrt() * z0 + (1 - ab).sqrt() * eps)
    with pytest.raises(TypeError, match="integer"):
        s.augment(z0, 100.0)
    with pytest.raises(ValueError, match="0..1000"):
        s.augment(z0, 1001)


def test_guidance_arithmetic():
    c, u = torch.tensor([2.0, 1.0]), torch.tensor([1.0, 3.0])
    torch.testing.assert_close(guided(c, u, 1.0), c)
    torch.testing.assert_close(guided(c, u, 0.0), u)
    torch.testing.assert_close(guided(c, u, 4.0), torch.tensor([5.0, -5.0]))


def test_euler_and_heun_on_a_linear_ode_with_known_solution():
    """dz/dt = −z: exact z(1) = z0·e^-1; Euler gives (1 − h)^K·z0, Heun (1 − h + h²/2)^K·z0."""
    z0 = torch.randn(2, 3, 4, dtype=torch.float64)
    v = lambda z, t: -z  # noqa: E731
    for k in (1, 4, 50):
        h = 1.0 / k
        torch.testing.assert_close(euler(v, z0, k).final, z0 * (1 - h) ** k)
        torch.testing.assert_close(heun(v, z0, k).final, z0 * (1 - h + h * h / 2) ** k)
    assert (heun(v, z0, 50).final - z0 * math.exp(-1)).abs().max() < 2e-4   # O(h²)
    assert (euler(v, z0, 50).final - z0 * math.exp(-1)).abs().max() > 2e-3   # O(h) only


def test_samplers_follow_a_time_dependent_field_and_return_the_trajectory():
    """dz/dt = 2t: z(1) = z0 + 1; Heun is exact for a field linear in t, and so is a constant."""
    z0 = torch.zeros(1, 2, 2, dtype=torch.float64)
    traj = heun(lambda z, t: 2 * t.view(-1, 1, 1).expand_as(z), z0, 3)
    assert traj.states.shape == (4, 1, 2, 2)
    torch.testing.assert_close(traj.times, torch.tensor([0, 1 / 3, 2 / 3, 1], dtype=torch.float64))
    torch.testing.assert_close(traj.final, z0 + 1)
    const = euler(lambda z, t: torch.ones_like(z), z0, 1)
    torch.testing.assert_close(const.final, z0 + 1)
    assert const.straightness() == pytest.approx(1.0)
    with pytest.raises(ValueError):
        euler(lambda z, t: z, z0, 0)


def test_straightness_of_a_bent_path():
    states = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]).view(3, 1, 1, 2)
    assert Trajectory(states, torch.linspace(0, 1, 3)).straightness() == pytest.approx(2 ** 0.5 / 2)
