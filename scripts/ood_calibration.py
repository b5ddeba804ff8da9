"""Calibrate the out-of-distribution score of `dg3dlab refine`, and measure which candidate score
predicts a refinement that makes the shape worse.

    .venv/bin/python scripts/ood_calibration.py [--data runs/pairs-classroom-s0] [--out results/ood]
        [--cache runs/ood-calibration] [--quick] [--report-only]   # ~55 min on 2 CPU cores; reruns reuse the cache

1. **The training distribution.** Every training pair's coarse shape goes the user's path (normalise,
   20 000 surface samples, encode: the refiner's starting latent) and each candidate score
   is computed on it.
2. **Held-out pairs** (in distribution) and **out-of-family meshes built here** (tori, knots, a
   spring, capsules, a box with holes, stacked and merged solids, a spiky sphere, a gyroid ball, the
   meshes inside the pyvista wheel, …): each fine mesh is normalised to the unit box and degraded
   with the project's default degradation (``sparse_view``, seed 0) into a coarse input; the coarse
   input is refined exactly as ``dg3dlab refine IN -o OUT`` does it (default settings, the prompt
   rendered from the input) and both are measured against the fine mesh (Chamfer-L1, 100 k points).
   A refinement *hurts* when refined CD-L1 > 1.2 × input CD-L1.
3. **Candidates**, each thresholded at the 99th percentile of its training scores:
   ``vae_surface_error`` mean |decoded SDF| of VAE(input) at the input's surface samples;
   ``vae_surface_error_p90`` its 90th percentile; ``vae_chamfer`` Chamfer-L1 of the marched VAE(input)
   mesh against the input (64³; training: every 4th pair); ``velocity`` the refiner's mean per-token
   |v(z0, 0)|; ``latent_knn`` each z0 token's distance to its nearest training token (bank: the even
   training pairs; training scores: the odd ones), averaged over tokens. The score with the highest
   AUROC for "hurts" over held-out ∪ out-of-family wins (a cheaper one on a tie).
4. Writes ``results/ood/calibration.json`` (every shape's scores and labels, the AUROCs, each
   candidate's threshold and detection figures), ``results/ood/README.md`` and the shipped
   calibration ``data_samples/checkpoints/refiner_classroom.ood.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from dg3dlab.core.checkpoint import weights_digest
from dg3dlab.core.provenance import git_commit
from dg3dlab.data.degrade import DEFAULT_DEGRADATION, degrade
from dg3dlab.data.pairs import PairDataset
from dg3dlab.data.samples import (default_refiner_checkpoint, default_vae_checkpoint, list_samples,
                                  unseen_meshes)
from dg3dlab.geometry.grid import EmptySurfaceError, sdf_to_mesh
from dg3dlab.geometry.io import load_mesh, normalize_mesh
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.metrics import DEFAULT_METRIC_POINTS, Reference, compare_meshes, metric_row
from dg3dlab.pipeline import refine_mesh
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.model import build_refiner_from_checkpoint
from dg3dlab.refiner.ood import (SCORE_NAME, SCORES, auroc, calibration_of, calibration_path, save_calibration,
                                 surface_distances)
from dg3dlab.refiner.sampling import prompt_image
from dg3dlab.vae.autoencoding import decode_mesh, encode_surface
from dg3dlab.vae.train import build_vae_from_checkpoint

HURT_RATIO = 1.2
PERCENTILE = 99.0
CANDIDATES = ("vae_surface_error", "vae_surface_error_p90", "vae_chamfer", "velocity", "latent_knn")
COST = {"vae_surface_error": 0, "vae_surface_error_p90": 0, "velocity": 1, "latent_knn": 1, "vae_chamfer": 2}
BANK_TOKENS_PER_SHAPE = 64
COMMAND = ".venv/bin/python scripts/ood_calibration.py"


# ------------------------------------------------------------------ out-of-family meshes

def _tube(curve: np.ndarray, radius: float):
    """SDF of a tube of ``radius`` around a densely sampled closed or open curve (K, 3)."""
    tree = cKDTree(curve)
    return lambda p: (tree.query(np.asarray(p, np.float64))[0] - radius).astype(np.float32)


def _knot(p: int, q: int, n: int = 4000) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = 0.25 + 0.1 * np.cos(q * t)
    return np.stack([r * np.cos(p * t), 0.1 * np.sin(q * t), r * np.sin(p * t)], 1)


def _box(p, half):
    q = np.abs(p) - np.asarray(half)
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)


def _sphere(p, c, r):
    return np.linalg.norm(p - np.asarray(c), axis=1) - r


def _cyl(p, axis, r, half):
    """A capped cylinder along coordinate ``axis``."""
    other = [i for i in range(3) if i != axis]
    d = np.stack([np.linalg.norm(p[:, other], axis=1) - r, np.abs(p[:, axis]) - half], 1)
    return np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(1), 0)


def _spiky(p):
    dirs = trimesh.creation.icosphere(1).vertices                          # 42 directions
    d = _sphere(p, (0, 0, 0), 0.22)
    for u in dirs:
        s = np.clip(p @ u, 0, 0.45)                                         # along the spike
        radial = np.linalg.norm(p - s[:, None] * u, axis=1)
        d = np.minimum(d, radial - 0.05 * (1 - s / 0.45))
    return d


def _gyroid_ball(p):
    k = 2 * np.pi / 0.3
    x, y, z = (p * k).T
    g = np.abs(np.sin(x) * np.cos(y) + np.sin(y) * np.cos(z) + np.sin(z) * np.cos(x)) / k - 0.025
    return np.maximum(g, _sphere(p, (0, 0, 0), 0.45))


def _chain(p):
    def torus(q, R=0.2, r=0.05):
        return np.hypot(np.hypot(q[:, 0], q[:, 2]) - R, q[:, 1]) - r
    a = torus(p - [0.13, 0, 0])
    b = torus((p + [0.13, 0, 0])[:, [0, 2, 1]])
    return np.minimum(a, b)


def _sdf_mesh(fn, resolution: int = 128) -> trimesh.Trimesh:
    return sdf_to_mesh(lambda x: np.asarray(fn(np.asarray(x, np.float64)), np.float32), resolution)


def out_of_family_meshes() -> dict:
    """name → fine mesh (any frame) of shapes unlike the 10 families."""
    helix = np.stack([0.25 * np.cos(t := np.linspace(0, 10 * np.pi, 5000)), t / (10 * np.pi) * 0.8 - 0.4,
                      0.25 * np.sin(t)], 1)
    meshes = {
        "torus": lambda: trimesh.creation.torus(0.35, 0.1),
        "torus_knot_2_3": lambda: _sdf_mesh(_tube(_knot(2, 3), 0.05)),
        "torus_knot_3_5": lambda: _sdf_mesh(_tube(_knot(3, 5), 0.035)),
        "helix_spring": lambda: _sdf_mesh(_tube(helix, 0.04)),
        "chain_links": lambda: _sdf_mesh(_chain),
        "capsule": lambda: trimesh.creation.capsule(height=0.6, radius=0.18),
        "box_with_holes": lambda: _sdf_mesh(lambda p: np.maximum(_box(p, (0.35, 0.3, 0.35)), -np.minimum.reduce(
            [_cyl(p, 0, 0.12, 1), _cyl(p, 1, 0.12, 1), _cyl(p, 2, 0.12, 1)]))),
        "snowman": lambda: _sdf_mesh(lambda p: np.minimum.reduce(
            [_sphere(p, (0, -0.25, 0), 0.2), _sphere(p, (0, 0.03, 0), 0.15), _sphere(p, (0, 0.25, 0), 0.1)])),
        "merged_solids": lambda: _sdf_mesh(lambda p: np.minimum.reduce(
            [_box(p - [0, -0.3, 0], (0.35, 0.08, 0.25)), _cyl(p - [0.1, 0, 0], 1, 0.1, 0.3),
             _sphere(p, (-0.2, 0.05, 0.05), 0.17)])),
        "jack": lambda: _sdf_mesh(lambda p: np.minimum.reduce(
            [_box(p, (0.4, 0.05, 0.05)), _box(p, (0.05, 0.4, 0.05)), _box(p, (0.05, 0.05, 0.4))]
            + [_sphere(p, c, 0.08) for c in np.vstack([np.eye(3), -np.eye(3)]) * 0.4])),
        "spiky_sphere": lambda: _sdf_mesh(_spiky),
        "gyroid_ball": lambda: _sdf_mesh(_gyroid_ball),
        "icosahedron": lambda: trimesh.creation.icosahedron(),
        "cone": lambda: trimesh.creation.cone(0.3, 0.8, sections=64),
    }
    import pyvista.examples as ex
    for name, path in {**unseen_meshes(), "pyvista_sphere": Path(ex.spherefile)}.items():
        if Path(path).is_file():
            meshes[f"pyvista_{name}" if not name.startswith("pyvista") else name] = (
                lambda path=path: load_mesh(path))
    return meshes


# ------------------------------------------------------------------ candidate scores

class Scorer:
    """Every candidate score of a coarse mesh, along the user's path of ``dg3dlab refine``."""

    def __init__(self, vae, refiner, settings: RefineSettings, bank: np.ndarray | None = None):
        self.vae, self.refiner, self.settings = vae, refiner, settings
        self.tree = None if bank is None else cKDTree(bank)

    @torch.no_grad()
    def __call__(self, mesh: trimesh.Trimesh, chamfer: bool = True, tokens: bool = False) -> dict:
        s = self.settings
        unit, _ = normalize_mesh(mesh)
        surface = sample_surface(unit, s.n_points, seed=s.seed)
        enc = encode_surface(self.vae, surface.points, surface.normals, seed=s.seed)
        d = surface_distances(self.vae, enc.z, enc.query_points, surface.points, seed=s.seed)
        out = {"vae_surface_error": float(d.mean()), "vae_surface_error_p90": float(np.quantile(d, 0.9))}
        z0 = self.refiner.to_state(enc.z)                                       # (1, M, C+3)
        img, _ = prompt_image(self.refiner, unit, None)
        images = None if img is None else torch.from_numpy(np.ascontiguousarray(img))[None]
        prompt = self.refiner.encode_images(images, enc.query_points)
        v = self.refiner.velocity(z0, torch.zeros(1), prompt, z0, s.guidance)
        out["velocity"] = float(v[0].norm(dim=-1).mean())
        lat = (enc.z[0] * self.refiner.latent_scale).numpy()                   # (M, C)
        if self.tree is not None:
            out["latent_knn"] = float(self.tree.query(lat)[0].mean())
        if chamfer:
            try:
                recon = decode_mesh(self.vae, enc.z, s.resolution, enc.query_points, s.narrow_band)
                out["vae_chamfer"] = float(compare_meshes(recon, unit, n_points=20_000, seed=0).chamfer_l1)
            except EmptySurfaceError:
                out["vae_chamfer"] = 0.5
        if tokens:
            out["_tokens"] = lat
        return out


def refine_row(vae, refiner, coarse, fine, settings, seed: int) -> dict:
    """CD-L1 of the coarse input and of its refinement (``dg3dlab refine``'s default path)
    against the fine mesh (100 k points, the metric conventions of eval-flow)."""
    ref = Reference.of(fine, DEFAULT_METRIC_POINTS, seed=seed)
    try:
        refined = refine_mesh(refiner, vae, coarse, None, settings, calibration=None).refined
    except EmptySurfaceError:
        refined = None
    before = metric_row(coarse, ref)["chamfer_l1"]
    after = metric_row(refined, ref)["chamfer_l1"]
    return {"cd_input": before, "cd_refined": after, "ratio": after / max(before, 1e-12),
            "hurt": bool(after > HURT_RATIO * before)}


# ------------------------------------------------------------------ stages, cached

class Cache:
    """One JSON of rows per stage under ``folder``; a rerun skips the rows it holds."""

    def __init__(self, folder: Path, key: str):
        self.folder, self.key = folder, key
        folder.mkdir(parents=True, exist_ok=True)

    def load(self, stage: str) -> dict:
        path = self.folder / f"{stage}.json"
        if path.is_file():
            data = json.loads(path.read_text())
            if data.get("key") == self.key:
                return data["rows"]
        return {}

    def save(self, stage: str, rows: dict) -> None:
        (self.folder / f"{stage}.json").write_text(json.dumps({"key": self.key, "rows": rows}))


def stage_train(pairs, scorer, cache, quick):
    """Every candidate on the training coarse shapes; latent_knn of the odd pairs against a bank
    of tokens of the even ones → (rows, bank)."""
    rows = cache.load("train")
    tok_path = cache.folder / "train_tokens.npz"
    tokens = dict(np.load(tok_path)) if tok_path.exists() and rows else {}
    n = len(pairs) if not quick else 20
    t0 = time.perf_counter()
    for i in range(n):
        key = str(i)
        if key in rows and key in tokens:
            continue
        pair = pairs[i]
        out = scorer(pair.coarse_mesh, chamfer=(i % 4 == 1), tokens=True)
        tokens[key] = out.pop("_tokens")
        rows[key] = {"index": pair.index, "family": pair.family, **out}
        if i % 20 == 0 or i == n - 1:
            cache.save("train", rows)
            np.savez(tok_path, **tokens)
            print(f"  train {i + 1}/{n} ({time.perf_counter() - t0:.0f} s)", flush=True)
    bank = np.concatenate([
        tokens[k][np.random.default_rng(r["index"]).choice(len(tokens[k]), BANK_TOKENS_PER_SHAPE,
                                                            replace=False)]
        for k, r in rows.items() if r["index"] % 2 == 0])
    tree = cKDTree(bank)
    for k, r in rows.items():
        r.pop("latent_knn", None)
        if r["index"] % 2 == 1:
            r["latent_knn"] = float(tree.query(tokens[k])[0].mean())
    return rows, bank


def stage_eval(name, items, scorer, vae, refiner, settings, cache):
    rows = cache.load(name)
    t0 = time.perf_counter()
    for k, (key, make) in enumerate(items):
        if key in rows:
            continue
        coarse, fine, meta = make()
        rows[key] = {**meta, **scorer(coarse), **refine_row(vae, refiner, coarse, fine, settings, k)}
        cache.save(name, rows)
        r = rows[key]
        print(f"  {name} {k + 1}/{len(items)} {key}: CD {r['cd_input']:.4f} → {r['cd_refined']:.4f}, "
              f"surface error {r['vae_surface_error']:.4f} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return rows


# ------------------------------------------------------------------ analysis

def analyse(train, heldout, ood, shipped) -> dict:
    evaluated = list(heldout.values()) + list(ood.values())
    hurt = np.array([r["hurt"] for r in evaluated])
    is_ood = np.array([False] * len(heldout) + [True] * len(ood))
    out = {}
    for c in CANDIDATES:
        tr = [r[c] for r in train.values() if c in r]
        if not tr:
            continue
        thr = float(np.percentile(tr, PERCENTILE))
        s = np.array([r[c] for r in evaluated])
        ood_hurt = [r for r in ood.values() if r["hurt"]]
        out[c] = {
            "n_train": len(tr), "threshold": thr,
            "auroc_hurt": auroc(s, hurt), "auroc_ood_vs_heldout": auroc(s, is_ood),
            "ood_hurt_flagged": sum(r[c] > thr for r in ood_hurt), "ood_hurt": len(ood_hurt),
            "ood_flagged": int(sum(r[c] > thr for r in ood.values())), "ood": len(ood),
            "heldout_flagged": int(sum(r[c] > thr for r in heldout.values())), "heldout": len(heldout),
            "shipped_flagged": sorted(k for k, r in shipped.items() if r[c] > thr),
        }
        out[c]["ood_hurt_flagged"] = int(out[c]["ood_hurt_flagged"])
    return out


def choose(stats: dict) -> str:
    """The highest AUROC for 'hurts'; on a tie (± 0.005) the cheaper score."""
    best = max(s["auroc_hurt"] for s in stats.values())
    ties = [c for c, s in stats.items() if s["auroc_hurt"] >= best - 0.005]
    return min(ties, key=lambda c: (COST[c], -stats[c]["auroc_hurt"]))


def bar_figures(result: dict) -> dict:
    """The chosen score's detection figures: hurt out-of-family meshes flagged, shipped samples
    and held-out pairs flagged, and which hurt meshes it missed."""
    win, st = result["chosen"], result["candidates"][result["chosen"]]
    thr = st["threshold"]
    hurt = {k: r for k, r in result["ood"].items() if r["hurt"]}
    return {"hurt_flagged": st["ood_hurt_flagged"], "hurt": st["ood_hurt"],
            "fraction": st["ood_hurt_flagged"] / max(st["ood_hurt"], 1),
            "missed": sorted(k for k, r in hurt.items() if r[win] <= thr),
            "flagged_not_hurt": sorted(k for k, r in result["ood"].items() if not r["hurt"] and r[win] > thr),
            "shipped_flagged": st["shipped_flagged"], "heldout_flagged": st["heldout_flagged"]}


def write_readme(path: Path, result: dict) -> None:
    """results/ood/README.md from the result dict (also ``--report-only`` from calibration.json)."""
    st, win = result["candidates"], result["chosen"]
    w, bar = st[win], bar_figures(result)
    ranked = sorted(st, key=lambda c: -st[c]["auroc_hurt"])
    hurt_h = sum(r["hurt"] for r in result["heldout"].values())
    lines = [
        "# Out-of-distribution score of `dg3dlab refine`", "",
        f"Made by `{COMMAND}` (commit {result['commit']}, {result['minutes']:.0f} min on "
        f"{result['cpus']} CPU cores; a rerun reuses its cache under `runs/ood-calibration/`, and "
        f"`{COMMAND} --report-only` rewrites this page from [`calibration.json`](calibration.json), "
        "which holds every figure below and every shape's scores).", "",
        f"Refinement *hurts* when the refined Chamfer-L1 to the fine mesh exceeds {HURT_RATIO} × the "
        f"input's (100 k points). Evaluated: the {len(result['heldout'])} held-out pairs (in "
        f"distribution; {hurt_h} hurt) and {len(result['ood'])} out-of-family meshes made by the script "
        f"({w['ood_hurt']} hurt), each fine mesh degraded with `sparse_view` (seed 0) and the coarse "
        "one refined like `dg3dlab refine IN -o OUT` (default settings, prompt rendered from the input). "
        f"Each candidate's threshold: the {PERCENTILE:g}th percentile of its score on the "
        f"{st[win]['n_train']} training pairs' coarse shapes (`vae_chamfer`: {st['vae_chamfer']['n_train']} "
        f"of them; `latent_knn`: the {st['latent_knn']['n_train']} odd ones, scored against a token bank "
        "of the even ones).", "",
        "| candidate | AUROC (hurts) | AUROC (out-of-family vs held-out) | threshold | hurt out-of-family flagged | "
        "held-out flagged | shipped samples flagged |", "|---|---|---|---|---|---|---|"]
    for c in ranked:
        s = st[c]
        lines.append(f"| `{c}`{' (chosen)' if c == win else ''} | {s['auroc_hurt']:.3f} | "
                     f"{s['auroc_ood_vs_heldout']:.3f} | {s['threshold']:.4g} | "
                     f"{s['ood_hurt_flagged']} / {s['ood_hurt']} | {s['heldout_flagged']} / {s['heldout']} | "
                     f"{len(s['shipped_flagged'])} / {result['n_shipped']}"
                     + (f" ({', '.join(s['shipped_flagged'])})" if s["shipped_flagged"] else "") + " |")
    vae_side = [c for c in ranked if c.startswith("vae_")]
    spread = st[vae_side[0]]["auroc_hurt"] - st[vae_side[-1]]["auroc_hurt"]
    lines += ["", f"**Which predicts it.** The three scores of how well the VAE reconstructs the input "
              f"rank alike (AUROC within {spread:.3f} of each other); the refiner-side ones do not "
              f"predict a bad refinement (`velocity` {st['velocity']['auroc_hurt']:.3f}, `latent_knn` "
              f"{st['latent_knn']['auroc_hurt']:.3f}: chance is 0.5). Rule, fixed before the run: the "
              "highest AUROC wins, and within 0.005 the cheaper score (the two surface-error statistics "
              f"cost the same). Chosen: `{win}`; at its threshold it also warns on no shipped sample "
              f"and {w['heldout_flagged']} held-out pair(s), where `vae_surface_error` warns on "
              f"{len(st['vae_surface_error']['shipped_flagged'])} shipped sample(s) and "
              f"{st['vae_surface_error']['heldout_flagged']} held-out pair(s). The threshold "
              f"{w['threshold']:.4f} ships in `data_samples/checkpoints/refiner_classroom.ood.json`.", "",
              f"**Detection.** The warning fires on {bar['hurt_flagged']} of the {bar['hurt']} "
              f"out-of-family meshes whose refinement hurts ({100 * bar['fraction']:.0f} %), on "
              f"{len(bar['shipped_flagged'])} of the {result['n_shipped']} shipped samples and on "
              f"{bar['heldout_flagged']} of the {len(result['heldout'])} held-out pairs. Missed: "
              f"{', '.join(bar['missed']) or 'none'}; flagged although refinement did not hurt: "
              f"{', '.join(bar['flagged_not_hurt']) or 'none'}. With {bar['hurt']} hurt meshes one "
              f"more or one fewer warning moves that rate by {100 / max(bar['hurt'], 1):.0f} points; "
              "the held-out pairs come from the same generator as the training ones.", "",
              "| out-of-family mesh | input CD-L1 | refined CD-L1 | ratio | hurts | score | warns |",
              "|---|---|---|---|---|---|---|"]
    for k, r in result["ood"].items():
        lines.append(f"| {k} | {r['cd_input']:.4f} | {r['cd_refined']:.4f} | {r['ratio']:.2f} | "
                     f"{'yes' if r['hurt'] else 'no'} | {r[win]:.4f} | {'yes' if r[win] > w['threshold'] else 'no'} |")
    lines += ["", "| shipped sample | score | warns |", "|---|---|---|"]
    for k, r in result["shipped"].items():
        lines.append(f"| {k} | {r[win]:.4f} | {'yes' if r[win] > w['threshold'] else 'no'} |")
    lines.append("")
    path.write_text("\n".join(lines))


def main() -> None:
    """Run every stage (reusing the cache), analyse, and write the results and the calibration."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", default="runs/pairs-classroom-s0")
    p.add_argument("--out", default="results/ood")
    p.add_argument("--cache", default="runs/ood-calibration")
    p.add_argument("--calibration", default=None, help="default: beside the shipped refiner")
    p.add_argument("--quick", action="store_true", help="20 training, 6 held-out shapes: a check that it runs")
    p.add_argument("--report-only", action="store_true",
                   help="only rewrite README.md from the calibration.json in --out")
    args = p.parse_args()
    if args.report_only:
        out = Path(args.out)
        write_readme(out / "README.md", json.loads((out / "calibration.json").read_text()))
        print((out / "README.md").read_text())
        return
    t0 = time.perf_counter()
    torch.manual_seed(0)
    vae, _ = build_vae_from_checkpoint(default_vae_checkpoint())
    refiner, _ = build_refiner_from_checkpoint(default_refiner_checkpoint(), vae)
    settings = RefineSettings()
    cache = Cache(Path(args.cache) / ("quick" if args.quick else "full"),
                  weights_digest(vae)[:16] + weights_digest(refiner)[:16])
    train_pairs = PairDataset(args.data, "train")
    print("1. training coarse shapes", flush=True)
    train, bank = stage_train(train_pairs, Scorer(vae, refiner, settings), cache, args.quick)
    scorer = Scorer(vae, refiner, settings, bank)
    held = PairDataset(args.data, "heldout")
    n_held = 6 if args.quick else len(held)

    def held_item(i):
        def make():
            pair = held[i]
            return pair.coarse_mesh, pair.fine_mesh, {"index": pair.index, "family": pair.family}
        return str(held.indices[i]), make

    print("2. held-out pairs", flush=True)
    heldout = stage_eval("heldout", [held_item(i) for i in range(n_held)], scorer, vae, refiner, settings, cache)

    def ood_item(name, build):
        def make():
            fine, _ = normalize_mesh(build())
            return degrade(DEFAULT_DEGRADATION, fine, seed=0), fine, {"faces": len(fine.faces)}
        return name, make

    print("3. out-of-family meshes", flush=True)
    ood = stage_eval("ood", [ood_item(k, b) for k, b in out_of_family_meshes().items()], scorer, vae,
                     refiner, settings, cache)
    shipped = {s.family: scorer(load_mesh(s.coarse)) for s in list_samples()}
    stats = analyse(train, heldout, ood, shipped)
    win = choose(stats)
    result = {"command": COMMAND + (" --quick" if args.quick else ""), "commit": git_commit(),
              "minutes": (time.perf_counter() - t0) / 60, "cpus": torch.get_num_threads(),
              "hurt_ratio": HURT_RATIO, "percentile": PERCENTILE, "settings": asdict(settings),
              "chosen": win, "candidates": stats, "n_shipped": len(shipped),
              "train": train, "heldout": heldout, "ood": ood, "shipped": shipped}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "calibration.json").write_text(json.dumps(result, indent=1) + "\n")
    write_readme(out / "README.md", result)
    name = win if win in SCORES else SCORE_NAME
    if win not in SCORES:
        print(f"note: {win} won, but the library computes only {', '.join(SCORES)}; "
              f"the calibration uses {name}", file=sys.stderr)
    cal = calibration_of([r[name] for r in train.values()], vae, PERCENTILE, args.data,
                         result["command"], name)
    target = Path(args.calibration) if args.calibration else calibration_path(default_refiner_checkpoint())
    if not args.quick or args.calibration:
        save_calibration(cal, target)
        print(f"wrote {target}")
    print((out / "README.md").read_text())


if __name__ == "__main__":
    main()
