"""Calibrate the out-of-distribution score of ``dg3dlab refine``, and measure which candidate score
predicts a refinement that makes the shape worse (``dg3dlab calibrate-ood``; the shipped
measurement: ``results/ood/README.md``).

1. **The training distribution.** Every training pair's coarse shape goes the user's path
   (normalise, 20 000 surface samples, encode: the refiner's starting latent) and each candidate
   score is computed on it (:class:`Scorer`).
2. **Held-out pairs** (in distribution) and **out-of-family meshes**
   (:func:`~dg3dlab.experiments.out_of_family.out_of_family_builders`): each fine mesh is
   normalised to the unit box and degraded with the default degradation (``sparse_view``, seed 0)
   into a coarse input; the coarse input is refined as ``dg3dlab refine IN -o OUT`` does it (the
   caller's ``refine``: default settings, the prompt rendered from the input) and both are
   measured against the fine mesh (Chamfer-L1, 100 k points). A refinement *hurts* when refined
   CD-L1 > :data:`HURT_RATIO` × input CD-L1.
3. **Candidates**, each thresholded at the :data:`PERCENTILE`-th percentile of its training scores:
   ``vae_surface_error`` mean |decoded SDF| of VAE(input) at the input's surface samples;
   ``vae_surface_error_p90`` its 90th percentile; ``vae_chamfer`` Chamfer-L1 of the marched
   VAE(input) mesh against the input (64³; training: every 4th pair); ``velocity`` the refiner's
   mean per-token |v(z0, 0)|; ``latent_knn`` each z0 token's distance to its nearest training
   token (bank: the even training pairs; training scores: the odd ones), averaged over tokens. The
   score with the highest AUROC for "hurts" over held-out ∪ out-of-family wins (a cheaper one on
   a tie: :func:`choose`).

:func:`run_calibration` runs the stages (each cached under a folder: a rerun skips what it holds)
and writes ``calibration.json`` (every shape's scores and labels, the AUROCs, each candidate's
threshold and detection figures) and ``README.md``; :func:`calibration_from_result` is the
calibration a refiner ships (``<refiner>.ood.json``).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from dg3dlab.core.atomic import atomic_path, atomic_write_text
from dg3dlab.core.checkpoint import weights_digest
from dg3dlab.data.degrade import DEFAULT_DEGRADATION, degrade
from dg3dlab.data.pairs import PairDataset
from dg3dlab.data.samples import list_samples
from dg3dlab.experiments.ood_report import write_report
from dg3dlab.experiments.out_of_family import out_of_family_builders
from dg3dlab.geometry.grid import EmptySurfaceError
from dg3dlab.geometry.io import load_mesh, normalize_mesh
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.metrics import DEFAULT_METRIC_POINTS, Reference, metric_row
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.model import Refiner
from dg3dlab.refiner.ood import (SCORE_NAME, SCORE_NAMES, OODCalibration, auroc, calibration_of,
                                 reconstruction_chamfer, surface_distances)
from dg3dlab.refiner.sampling import prompt_image
from dg3dlab.vae.autoencoding import encode_surface
from dg3dlab.vae.model import VecSetVAE

HURT_RATIO = 1.2          # refined CD-L1 above this × the input's: the refinement hurts
PERCENTILE = 99.0         # each candidate's threshold: this percentile of its training scores
CANDIDATES = ("vae_surface_error", "vae_surface_error_p90", "vae_chamfer", "velocity", "latent_knn")
COST = {"vae_surface_error": 0, "vae_surface_error_p90": 0, "velocity": 1, "latent_knn": 1, "vae_chamfer": 2}
BANK_TOKENS_PER_SHAPE = 64     # latent_knn's bank: this many tokens of each even training pair (or all)
CHAMFER_EVERY = 4              # vae_chamfer (a marching-cubes decode) on every 4th training pair
TIE = 0.005                    # AUROCs within this of the best tie (the cheaper score wins)

#: The refinement measured: a coarse mesh (unit box) → its refinement, as ``dg3dlab refine`` makes
#: it (raises EmptySurfaceError when the refined field has no surface).
Refine = Callable[[trimesh.Trimesh], trimesh.Trimesh]


@dataclass(frozen=True)
class CalibrationPlan:
    """How much of the measurement to run: ``name`` (its cache folder), the first ``n_train``
    training pairs, ``n_heldout`` held-out pairs and ``n_shipped`` shipped samples (None: all), the
    out-of-family meshes named in ``out_of_family`` (None: all) and the metric's ``metric_points``."""

    name: str = "full"
    n_train: int | None = None
    n_heldout: int | None = None
    out_of_family: tuple[str, ...] | None = None
    n_shipped: int | None = None
    metric_points: int = DEFAULT_METRIC_POINTS


FULL = CalibrationPlan()
QUICK = CalibrationPlan("quick", n_train=20, n_heldout=6)   # a check that it runs


class Scorer:
    """Every candidate score of a coarse mesh, along the user's path of ``dg3dlab refine``
    (``bank``: the (K, C) training tokens ``latent_knn`` measures against; None: no such score)."""

    def __init__(self, vae: VecSetVAE, refiner: Refiner, settings: RefineSettings,
                 bank: np.ndarray | None = None):
        self.vae, self.refiner, self.settings = vae, refiner, settings
        self.tree = None if bank is None else cKDTree(bank)

    @torch.no_grad()
    def __call__(self, mesh: trimesh.Trimesh, chamfer: bool = True, tokens: bool = False) -> dict:
        """Candidate name → score of ``mesh`` (any frame); ``vae_chamfer`` only with ``chamfer``,
        and with ``tokens`` also ``"_tokens"``: the (M, C) scaled latent tokens."""
        s = self.settings
        unit, _ = normalize_mesh(mesh)
        surface = sample_surface(unit, s.n_points, seed=s.seed)
        enc = encode_surface(self.vae, surface.points, surface.normals, seed=s.seed)
        d = surface_distances(self.vae, enc.z, enc.query_points, surface.points, seed=s.seed)
        out = {"vae_surface_error": float(d.mean()), "vae_surface_error_p90": float(np.quantile(d, 0.9))}
        z0 = self.refiner.to_state(enc.z)                                       # (1, M, C)
        img, _ = prompt_image(self.refiner, unit, None)
        images = None if img is None else torch.from_numpy(np.ascontiguousarray(img))[None]
        prompt = self.refiner.encode_images(images, enc.query_points)
        v = self.refiner.predict(z0, torch.zeros(1), prompt, z0, s.guidance)    # (1, M, C)
        out["velocity"] = float(v[0].norm(dim=-1).mean())
        lat = (enc.z[0] * self.refiner.latent_scale).numpy()                   # (M, C)
        if self.tree is not None:
            out["latent_knn"] = float(self.tree.query(lat)[0].mean())
        if chamfer:
            out["vae_chamfer"] = self._chamfer(enc, unit)
        if tokens:
            out["_tokens"] = lat
        return out

    def _chamfer(self, enc, unit: trimesh.Trimesh) -> float:
        """``vae_chamfer``: the marched VAE(input) against the input, as ``dg3dlab refine`` computes it."""
        return reconstruction_chamfer(self.vae, enc.z, enc.query_points, unit)


def refine_row(refine: Refine, coarse: trimesh.Trimesh, fine: trimesh.Trimesh, seed: int,
               n_points: int = DEFAULT_METRIC_POINTS) -> dict:
    """CD-L1 of the coarse input and of its refinement against the fine mesh (``n_points``
    samples, the metric conventions of eval-flow), their ratio and whether refinement hurts."""
    ref = Reference.of(fine, n_points, seed=seed)
    try:
        refined = refine(coarse)
    except EmptySurfaceError:
        refined = None
    before = metric_row(coarse, ref)["chamfer_l1"]
    after = metric_row(refined, ref)["chamfer_l1"]
    return {"cd_input": before, "cd_refined": after, "ratio": after / max(before, 1e-12),
            "hurt": bool(after > HURT_RATIO * before)}


class StageCache:
    """One JSON of rows per stage under ``folder``, valid for ``key`` (the models' digests); a
    rerun skips the rows it holds. Every file is written atomically."""

    def __init__(self, folder: Path, key: str):
        self.folder, self.key = Path(folder), key
        self.folder.mkdir(parents=True, exist_ok=True)

    def load(self, stage: str) -> dict:
        """The rows stored for ``stage`` under this key ({} when none)."""
        path = self.folder / f"{stage}.json"
        if path.is_file():
            data = json.loads(path.read_text())
            if data.get("key") == self.key:
                return data["rows"]
        return {}

    def save(self, stage: str, rows: dict) -> None:
        """Store the rows of ``stage``."""
        atomic_write_text(self.folder / f"{stage}.json", json.dumps({"key": self.key, "rows": rows}))

    def load_tokens(self) -> dict[str, np.ndarray]:
        """The training pairs' latent tokens stored so far (key → (M, C))."""
        path = self.folder / "train_tokens.npz"
        return dict(np.load(path)) if path.exists() else {}

    def save_tokens(self, tokens: dict[str, np.ndarray]) -> None:
        """Store the training pairs' latent tokens."""
        with atomic_path(self.folder / "train_tokens.npz") as tmp, open(tmp, "wb") as f:
            np.savez(f, **tokens)


def _say(progress: bool, text: str) -> None:
    if progress:
        print(text, flush=True)


def stage_train(pairs: PairDataset, scorer: Scorer, cache: StageCache, n: int,
                progress: bool = True) -> tuple[dict, np.ndarray]:
    """Every candidate on the first ``n`` training coarse shapes; ``latent_knn`` of the odd pairs
    against a bank of tokens of the even ones → (rows by position, the (K, C) bank)."""
    rows = cache.load("train")
    tokens = cache.load_tokens() if rows else {}
    t0 = time.perf_counter()
    for i in range(n):
        key = str(i)
        if key in rows and key in tokens:
            continue
        pair = pairs[i]
        out = scorer(pair.coarse_mesh, chamfer=(i % CHAMFER_EVERY == 1), tokens=True)
        tokens[key] = out.pop("_tokens")
        rows[key] = {"index": pair.index, "family": pair.family, **out}
        if i % 20 == 0 or i == n - 1:
            cache.save("train", rows)
            cache.save_tokens(tokens)
            _say(progress, f"  train {i + 1}/{n} ({time.perf_counter() - t0:.0f} s)")
    bank = np.concatenate([
        tokens[k][np.random.default_rng(r["index"]).choice(
            len(tokens[k]), min(BANK_TOKENS_PER_SHAPE, len(tokens[k])), replace=False)]   # (64, C)
        for k, r in rows.items() if r["index"] % 2 == 0])
    tree = cKDTree(bank)
    for k, r in rows.items():
        r.pop("latent_knn", None)
        if r["index"] % 2 == 1:
            r["latent_knn"] = float(tree.query(tokens[k])[0].mean())
    return rows, bank


#: One evaluated shape: (key, a function making (coarse mesh, fine mesh, its metadata)).
Item = tuple[str, Callable[[], tuple[trimesh.Trimesh, trimesh.Trimesh, dict]]]


def heldout_items(data_root, n: int | None = None) -> list[Item]:
    """The first ``n`` held-out pairs of ``data_root`` (None: all) as items keyed by pair index."""
    held = PairDataset(data_root, "heldout")

    def item(i: int) -> Item:
        def make():
            pair = held[i]
            return pair.coarse_mesh, pair.fine_mesh, {"index": pair.index, "family": pair.family}
        return str(held.indices[i]), make

    return [item(i) for i in range(len(held) if n is None else min(n, len(held)))]


def out_of_family_items(names: tuple[str, ...] | None = None) -> list[Item]:
    """The out-of-family meshes ``names`` (None: all), each normalised and degraded with the
    default degradation (seed 0) into its coarse input."""
    builders = out_of_family_builders()

    def item(name: str) -> Item:
        def make():
            fine, _ = normalize_mesh(builders[name]())
            return degrade(DEFAULT_DEGRADATION, fine, seed=0), fine, {"faces": len(fine.faces)}
        return name, make

    return [item(name) for name in (builders if names is None else names)]


def stage_eval(name: str, items: list[Item], scorer: Scorer, refine: Refine, cache: StageCache,
               n_points: int = DEFAULT_METRIC_POINTS, progress: bool = True) -> dict:
    """Every candidate score and the refinement's effect (:func:`refine_row`, seeded by the
    item's position) of each item → key → row; each row is cached as soon as it is made."""
    rows = cache.load(name)
    t0 = time.perf_counter()
    for k, (key, make) in enumerate(items):
        if key in rows:
            continue
        coarse, fine, meta = make()
        rows[key] = {**meta, **scorer(coarse), **refine_row(refine, coarse, fine, k, n_points)}
        cache.save(name, rows)
        r = rows[key]
        _say(progress, f"  {name} {k + 1}/{len(items)} {key}: CD {r['cd_input']:.4f} → "
                       f"{r['cd_refined']:.4f}, surface error {r['vae_surface_error']:.4f} "
                       f"({time.perf_counter() - t0:.0f} s)")
    return rows


def analyse(train: dict, heldout: dict, ood: dict, shipped: dict) -> dict:
    """Per candidate: its threshold, its AUROC for "hurts" and for out-of-family vs held-out, and
    how many shapes of each set it flags."""
    evaluated = list(heldout.values()) + list(ood.values())
    hurt = np.array([r["hurt"] for r in evaluated])
    is_ood = np.array([False] * len(heldout) + [True] * len(ood))
    ood_hurt = [r for r in ood.values() if r["hurt"]]
    out = {}
    for c in CANDIDATES:
        tr = [r[c] for r in train.values() if c in r]
        if not tr:
            continue
        thr = float(np.percentile(tr, PERCENTILE))
        s = np.array([r[c] for r in evaluated])
        out[c] = {
            "n_train": len(tr), "threshold": thr,
            "auroc_hurt": auroc(s, hurt), "auroc_ood_vs_heldout": auroc(s, is_ood),
            "ood_hurt_flagged": int(sum(r[c] > thr for r in ood_hurt)), "ood_hurt": len(ood_hurt),
            "ood_flagged": int(sum(r[c] > thr for r in ood.values())), "ood": len(ood),
            "heldout_flagged": int(sum(r[c] > thr for r in heldout.values())), "heldout": len(heldout),
            "shipped_flagged": sorted(k for k, r in shipped.items() if r[c] > thr),
        }
    return out


def choose(stats: dict) -> str:
    """The highest AUROC for 'hurts'; on a tie (± :data:`TIE`) the cheaper score. Where no AUROC
    is defined (every evaluated shape hurt, or none did) the cheapest score."""
    finite = {c: s["auroc_hurt"] for c, s in stats.items() if np.isfinite(s["auroc_hurt"])}
    if not finite:
        return min(stats, key=lambda c: COST[c])
    best = max(finite.values())
    ties = [c for c, a in finite.items() if a >= best - TIE]
    return min(ties, key=lambda c: (COST[c], -finite[c]))


def run_calibration(vae: VecSetVAE, refiner: Refiner, refine: Refine, data_root, out, cache_dir,
                    plan: CalibrationPlan = FULL, settings: RefineSettings = RefineSettings(),
                    command: str = "", commit: str = "", progress: bool = True) -> dict:
    """Run every stage of ``plan`` on the pairs of ``data_root`` (reusing what ``cache_dir`` holds),
    analyse, and write ``out/calibration.json`` and ``out/README.md`` (atomically) → the result
    dict (what calibration.json holds)."""
    t0 = time.perf_counter()
    cache = StageCache(Path(cache_dir) / plan.name, weights_digest(vae)[:16] + weights_digest(refiner)[:16])
    train_pairs = PairDataset(data_root, "train")
    n_train = len(train_pairs) if plan.n_train is None else min(plan.n_train, len(train_pairs))
    _say(progress, "1. training coarse shapes")
    train, bank = stage_train(train_pairs, Scorer(vae, refiner, settings), cache, n_train, progress)
    scorer = Scorer(vae, refiner, settings, bank)
    _say(progress, "2. held-out pairs")
    heldout = stage_eval("heldout", heldout_items(data_root, plan.n_heldout), scorer, refine, cache,
                         plan.metric_points, progress)
    _say(progress, "3. out-of-family meshes")
    ood = stage_eval("ood", out_of_family_items(plan.out_of_family), scorer, refine, cache,
                     plan.metric_points, progress)
    samples = list_samples()[:plan.n_shipped]
    shipped = {s.family: scorer(load_mesh(s.coarse)) for s in samples}
    stats = analyse(train, heldout, ood, shipped)
    result = {"command": command, "commit": commit,
              "minutes": (time.perf_counter() - t0) / 60, "cpus": torch.get_num_threads(),
              "hurt_ratio": HURT_RATIO, "percentile": PERCENTILE, "settings": asdict(settings),
              "chosen": choose(stats), "candidates": stats, "n_shipped": len(shipped),
              "train": train, "heldout": heldout, "ood": ood, "shipped": shipped}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "calibration.json", json.dumps(result, indent=1) + "\n")
    write_report(out / "README.md", result)
    return result


def calibration_from_result(result: dict, vae: VecSetVAE, data: str = ""
                            ) -> tuple[OODCalibration, str | None]:
    """The calibration a refiner ships from a :func:`run_calibration` result: the chosen score's
    training scores, thresholded at :data:`PERCENTILE` → (calibration, a note when the chosen
    score is one the library does not compute and :data:`~dg3dlab.refiner.ood.SCORE_NAME` stands
    in, else None)."""
    win = result["chosen"]
    name = win if win in SCORE_NAMES else SCORE_NAME
    note = None if win in SCORE_NAMES else (f"{win} won, but the library computes only "
                                            f"{', '.join(SCORE_NAMES)}; the calibration uses {name}")
    # every training pair has the surface scores; vae_chamfer only every CHAMFER_EVERY-th
    cal = calibration_of([r[name] for r in result["train"].values() if name in r], vae, PERCENTILE, data,
                         result["command"], name)
    return cal, note
