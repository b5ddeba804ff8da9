import json
import os

import numpy as np
import pytest

from dg3dlab.data.config import pair_preset
from dg3dlab.data.pairs import (PairDataset, generate_pairs, load_pair, make_pair, pair_path,
                                pair_split, save_pair)
from dg3dlab.data.shapes import FAMILIES
from dg3dlab.core.errors import DataError

SMOKE = pair_preset("smoke")


@pytest.fixture(scope="module")
def pair():
    return make_pair(1, seed=0, config=SMOKE)


def test_pair_contents(pair):
    n, s = SMOKE.n_surface_points, SMOKE.n_sdf_uniform + SMOKE.n_sdf_near
    assert pair.fine_points.shape == (n, 3) and pair.coarse_normals.shape == (n, 3)
    assert pair.fine_sdf_points.shape == (s, 3) and pair.coarse_sdf.shape == (s,)
    assert pair.image.shape == (SMOKE.image_resolution, SMOKE.image_resolution, 3)
    assert pair.image.dtype == np.uint8 and pair.image.min() < 200 and pair.image.max() == 255
    lo, hi = pair.fine_mesh.bounds
    assert np.isclose((hi - lo).max(), 1.0, atol=1e-6) and np.allclose((lo + hi) / 2, 0, atol=1e-6)
    assert pair.family == FAMILIES[1]


def test_fine_sdf_samples_match_the_fine_mesh(pair):
    from dg3dlab.geometry.sdf import MeshSDF

    # the stored (analytic) SDF agrees in sign with the marching-cubes fine mesh away from it
    d_mesh = MeshSDF(pair.fine_mesh)(pair.fine_sdf_points)
    clear = np.abs(pair.fine_sdf) > 0.02
    assert np.mean(np.sign(d_mesh[clear]) == np.sign(pair.fine_sdf[clear])) > 0.99
    near = np.abs(pair.fine_sdf) < 0.05
    assert np.median(np.abs(d_mesh[near] - pair.fine_sdf[near])) < 0.005


def test_near_surface_samples_are_near(pair):
    near = pair.fine_sdf[SMOKE.n_sdf_uniform:]
    assert np.median(np.abs(near)) < 0.02


def test_same_seed_same_pair_other_seed_other_pair(pair):
    again = make_pair(1, seed=0, config=SMOKE)
    other = make_pair(1, seed=1, config=SMOKE)
    assert np.array_equal(pair.fine_points, again.fine_points)
    assert np.array_equal(pair.coarse_mesh.vertices, again.coarse_mesh.vertices)
    assert np.array_equal(pair.image, again.image)
    assert not np.array_equal(pair.fine_points, other.fine_points)


def test_save_load_round_trip(pair, tmp_path):
    path = save_pair(pair, tmp_path / "p.npz")
    back = load_pair(path)
    assert back.family == pair.family and back.params == pair.params
    assert np.array_equal(back.fine_points, pair.fine_points)
    assert np.allclose(back.fine_normals, pair.fine_normals, atol=1e-3)   # fp16
    assert np.allclose(back.fine_sdf, pair.fine_sdf, atol=1e-3, rtol=1e-3)
    assert np.array_equal(back.coarse_mesh.faces, pair.coarse_mesh.faces)
    assert os.path.getsize(path) < 1_000_000


def test_corrupt_pair_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(DataError, match="corrupt"):
        load_pair(bad)


def test_split_is_fixed_by_seed_and_index():
    splits = [pair_split(0, i, 0.1) for i in range(2000)]
    assert abs(splits.count("heldout") / 2000 - 0.1) < 0.02
    assert splits == [pair_split(0, i, 0.1) for i in range(2000)]
    assert splits != [pair_split(1, i, 0.1) for i in range(2000)]


def test_generate_reuses_resumes_and_repairs(tmp_path):
    out = tmp_path / "ds"
    r1 = generate_pairs(out, 3, seed=0, config=SMOKE, progress=False)
    assert (r1.generated, r1.reused) == (3, 0)
    first = pair_path(out, 0).read_bytes()
    r2 = generate_pairs(out, 4, seed=0, config=SMOKE, progress=False)   # grow: only the new one
    assert (r2.generated, r2.reused) == (1, 3)
    assert pair_path(out, 0).read_bytes() == first
    pair_path(out, 2).write_bytes(b"half a file")                       # a crash's leftovers
    pair_path(out, 3).unlink()
    r3 = generate_pairs(out, 4, seed=0, config=SMOKE, progress=False)
    assert (r3.generated, r3.reused) == (2, 2)
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(manifest["split"]["train"] + manifest["split"]["heldout"]) == [0, 1, 2, 3]
    ds = PairDataset(out)
    assert len(ds) == 4 and ds[2].index == 2
    assert not [p for p in (out / "pairs").iterdir() if ".tmp" in p.name]


def test_parallel_generation_equals_serial(tmp_path):
    generate_pairs(tmp_path / "a", 2, seed=5, config=SMOKE, workers=1, progress=False)
    generate_pairs(tmp_path / "b", 2, seed=5, config=SMOKE, workers=2, progress=False)
    for i in range(2):
        a, b = load_pair(pair_path(tmp_path / "a", i)), load_pair(pair_path(tmp_path / "b", i))
        assert np.array_equal(a.fine_sdf_points, b.fine_sdf_points)
        assert np.array_equal(a.coarse_mesh.vertices, b.coarse_mesh.vertices)


def test_missing_dataset_is_a_clear_error(tmp_path):
    with pytest.raises(DataError, match="dg3dlab pairs"):
        PairDataset(tmp_path / "none")


def test_only_split_makes_just_that_split_and_notices_a_complete_folder(tmp_path):
    out = tmp_path / "ds"
    seed, n = 0, 12
    held = [i for i in range(n) if pair_split(seed, i, SMOKE.heldout_fraction) == "heldout"]
    assert held and len(held) < n
    r = generate_pairs(out, n, seed=seed, config=SMOKE, progress=False, only_split="heldout")
    assert r.generated == len(held)
    assert sorted(p.name for p in (out / "pairs").iterdir()) == [f"pair_{i:05d}.npz" for i in held]
    assert len(PairDataset(out)) == len(held) and len(PairDataset(out, "heldout")) == len(held)
    with pytest.raises(DataError, match="only the 'heldout'"):
        PairDataset(out, "train")
    generate_pairs(out, n, seed=seed, config=SMOKE, progress=False)           # the rest
    again = generate_pairs(out, n, seed=seed, config=SMOKE, progress=False, only_split="heldout")
    assert again.generated == 0
    assert json.loads((out / "manifest.json").read_text())["only_split"] is None
    assert len(PairDataset(out, "train")) == n - len(held)


def test_a_smaller_request_never_shrinks_a_pair_folder(tmp_path, monkeypatch):
    """The lecture preset (fewer pairs) once rewrote the classroom folder's manifest to its own n,
    silently halving a later classroom run's training set. Now the folder keeps its n, and a run
    reads its first n pairs through ``limit``."""
    from dg3dlab.data.resolve import pair_folder

    monkeypatch.chdir(tmp_path)
    root = pair_folder("smoke", 6, 0, None, 1, True)
    assert json.loads((root / "manifest.json").read_text())["n"] == 6
    again = pair_folder("smoke", 4, 0, None, 1, True)
    assert again == root and json.loads((root / "manifest.json").read_text())["n"] == 6
    every = PairDataset(root, "train").indices
    first4 = PairDataset(root, "train", limit=4).indices
    assert first4 == [i for i in every if i < 4] and len(first4) < len(every)


def test_composed_share_keeps_the_families_only_digest_and_draws_its_share():
    from dataclasses import replace

    from dg3dlab.data.config import PairConfig
    from dg3dlab.data.pairs import pair_generator, pair_generators

    assert PairConfig().digest() == "a196fd521f3c"            # folders made before the field
    assert replace(PairConfig(), composed_share=0.5).digest() != PairConfig().digest()
    with pytest.raises(ValueError, match="composed_share"):
        PairConfig(composed_share=1.5)
    kinds = [pair_generator(0, i, 0.3) for i in range(3000)]
    assert abs(kinds.count("composed") / 3000 - 0.3) < 0.03
    # a family pair keeps its family whatever the share; share 0 and 1 are all or nothing
    assert all(k == FAMILIES[i % len(FAMILIES)] for i, k in enumerate(kinds) if k != "composed")
    assert {pair_generator(0, i, 0.0) for i in range(200)} <= set(FAMILIES)
    assert {pair_generator(0, i, 1.0) for i in range(50)} == {"composed"}
    assert pair_generators(replace(SMOKE, composed_share=0.3))[-1] == "composed"
    assert "composed" not in pair_generators(SMOKE)


def test_plain_share_is_drawn_after_the_composed_share_and_keeps_the_older_digests():
    from dataclasses import replace

    from dg3dlab.data.config import PairConfig
    from dg3dlab.data.pairs import pair_generator, pair_generators

    mixed = replace(PairConfig(), composed_share=0.5)
    assert replace(mixed, plain_share=0.0).digest() == mixed.digest()
    assert replace(mixed, plain_share=0.2).digest() != mixed.digest()
    with pytest.raises(ValueError, match="at most 1"):
        PairConfig(composed_share=0.7, plain_share=0.4)
    with pytest.raises(ValueError, match="plain_share"):
        PairConfig(plain_share=-0.1)
    n = 3000
    before = [pair_generator(0, i, 0.4) for i in range(n)]
    after = [pair_generator(0, i, 0.4, 0.2) for i in range(n)]
    assert abs(after.count("plain") / n - 0.2) < 0.03
    # the composed pairs are the same ones; a plain pair takes a family pair's place
    assert all((a == "composed") == (b == "composed") for a, b in zip(before, after))
    assert all(a == b for a, b in zip(before, after) if b != "plain")
    assert pair_generators(replace(SMOKE, composed_share=0.3, plain_share=0.1))[-2:] == ["composed", "plain"]


def test_a_mixed_folder_holds_the_families_only_pairs_and_composed_ones(tmp_path):
    from dataclasses import replace

    from dg3dlab.data.pairs import pair_generator

    mixed = replace(SMOKE, composed_share=0.5)
    kinds = [pair_generator(3, i, 0.5) for i in range(4)]
    assert "composed" in kinds and set(kinds) - {"composed"}, kinds   # both kinds among the four
    generate_pairs(tmp_path / "mix", 4, seed=3, config=mixed, progress=False)
    manifest = json.loads((tmp_path / "mix" / "manifest.json").read_text())
    assert manifest["families"][-1] == "composed" and manifest["config"]["composed_share"] == 0.5
    for i, kind in enumerate(kinds):
        got = load_pair(pair_path(tmp_path / "mix", i))
        assert got.family == kind
        if kind == "composed":
            assert got.params["program"]["generator"] == "composed"
        else:                       # the same shape as the families-only folder's pair i
            alone = make_pair(i, seed=3, config=SMOKE)
            assert np.array_equal(got.fine_points, alone.fine_points)
            assert got.split == alone.split
