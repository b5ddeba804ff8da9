"""The 2-D toy: data-dependent coupling vs noise → data at the same budget."""

import numpy as np
import pytest

from dg3dlab.refiner.toy import ToyConfig, curve_distance, sample_pairs, train_toy

CFG = ToyConfig(steps=400, hidden=64)


def test_pairs_lie_on_their_curves():
    cfg = ToyConfig(coarse_noise=0.0)
    coarse, fine = sample_pairs(500, cfg, np.random.default_rng(0))
    np.testing.assert_allclose(np.linalg.norm(coarse, axis=1), cfg.radius, atol=1e-5)
    assert curve_distance(fine, cfg).max() < 1e-5
    # the partner sits at the same angle
    np.testing.assert_allclose(np.arctan2(coarse[:, 1], coarse[:, 0]), np.arctan2(fine[:, 1], fine[:, 0]),
                               atol=1e-5)


@pytest.fixture(scope="module")
def runs():
    return {p: train_toy(p, CFG) for p in ("data", "noise")}


def test_data_dependent_flow_needs_fewer_steps_and_goes_straighter(runs):
    coarse, _ = sample_pairs(2000, CFG, np.random.default_rng(1))
    err = {p: curve_distance(r.sample(coarse, 2).final.numpy(), CFG).mean() for p, r in runs.items()}
    before = curve_distance(coarse, CFG).mean()
    assert err["data"] < 0.6 * before            # two steps already remove most of the error
    assert err["data"] < err["noise"]
    s = {p: r.sample(coarse, 20).straightness() for p, r in runs.items()}
    assert s["data"] > s["noise"] and s["data"] > 0.95


def test_toy_training_is_deterministic():
    a, b = train_toy("data", ToyConfig(steps=20)), train_toy("data", ToyConfig(steps=20))
    assert a.losses == b.losses
    with pytest.raises(ValueError):
        train_toy("diffusion", CFG)


def test_a_shuffled_coupling_loses_what_the_pairing_bought(runs):
    """ToyConfig(shuffle_pairs=True) — the 2-D `no-tm` — keeps both point sets but not which fine
    point belongs to which coarse one: the flow can only learn the average, so two steps no
    longer land on the curve (notebook 04's exercise)."""
    from dataclasses import replace

    shuffled = train_toy("data", replace(CFG, shuffle_pairs=True))
    coarse, _ = sample_pairs(2000, CFG, np.random.default_rng(1))
    err = {name: curve_distance(r.sample(coarse, 2).final.numpy(), CFG).mean()
           for name, r in (("paired", runs["data"]), ("shuffled", shuffled))}
    assert err["shuffled"] > 2 * err["paired"], err
    assert np.mean(shuffled.losses[-50:]) > 2 * np.mean(runs["data"].losses[-50:])
