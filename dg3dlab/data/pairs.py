"""Coarse–fine training pairs: generation, compact on-disk cache, fixed split.

A pair (paper §3.3) is a fine shape, its coarse partner in the same frame, surface points with
normals of both, SDF samples of both (uniform in the volume + near the surface) and a front-view
prompt image of the fine shape. ``generate_pairs`` writes one compressed ``.npz`` per pair
(atomically), so a re-run reuses finished pairs and an interrupted run resumes.
"""

from __future__ import annotations

import json
import os
import time
import zipfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import trimesh

from dg3dlab.core.atomic import atomic_path, atomic_write_text
from dg3dlab.data.config import PairConfig
from dg3dlab.core.errors import DataError
from dg3dlab.geometry.grid import sdf_to_mesh
from dg3dlab.geometry.io import normalize_mesh
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.geometry.sdf import MeshSDF, SDFFunction
from dg3dlab.data.degrade import degrade, degradation_params
from dg3dlab.data.shapes import COMPOSED, FAMILIES, PLAIN, Shape, make_shape

PAIR_FORMAT_VERSION = 1


@dataclass
class Pair:
    """One coarse–fine pair in the unit box (all arrays float32 unless noted).

    fine_points, fine_normals, coarse_points, coarse_normals: (N, 3)
    fine_sdf_points, coarse_sdf_points: (S, 3); fine_sdf, coarse_sdf: (S,) signed distances
    image: (H, W, 3) uint8 front view of the fine shape
    """

    index: int
    family: str
    split: str
    params: dict
    fine_mesh: trimesh.Trimesh
    coarse_mesh: trimesh.Trimesh
    fine_points: np.ndarray
    fine_normals: np.ndarray
    coarse_points: np.ndarray
    coarse_normals: np.ndarray
    fine_sdf_points: np.ndarray
    fine_sdf: np.ndarray
    coarse_sdf_points: np.ndarray
    coarse_sdf: np.ndarray
    image: np.ndarray
    meta: dict = field(default_factory=dict)


class UnitBoxSDF:
    """The SDF of a procedural shape after normalising it to the unit box.

    x_unit = (x - center)·scale  ⇒  sdf_unit(p) = scale · sdf(p / scale + center).
    A class (not a closure) so it pickles into worker processes.
    """

    def __init__(self, shape: Shape, center, scale: float):
        self.shape, self.center, self.scale = shape, np.asarray(center, np.float32), float(scale)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, np.float32) / self.scale + self.center
        return (self.scale * self.shape.sdf(p)).astype(np.float32)


def pair_seed(seed: int, index: int) -> np.random.Generator:
    """The generator of pair ``index`` in a dataset of seed ``seed`` (independent of n)."""
    return np.random.default_rng([seed, index])


def pair_split(seed: int, index: int, heldout_fraction: float) -> str:
    """'heldout' or 'train' — fixed by (seed, index), so growing a dataset keeps the split."""
    return "heldout" if np.random.default_rng([seed, index, 1]).random() < heldout_fraction else "train"


def pair_family(index: int, families: tuple[str, ...] = FAMILIES) -> str:
    """Families cycle with the index so every family is equally represented."""
    return families[index % len(families)]


def pair_generator(seed: int, index: int, composed_share: float = 0.0, plain_share: float = 0.0) -> str:
    """The generator of pair ``index``: one uniform draw u fixed by (seed, index), independent of
    n, gives ``"composed"`` when u < ``composed_share``, ``"plain"`` when u < ``composed_share +
    plain_share``, else the family :func:`pair_family` gives. A family or composed pair is the
    same shape whatever the shares, so a mixed folder's family pairs (and its split) are those of
    the families-only folder with the same seed."""
    if composed_share > 0 or plain_share > 0:
        u = np.random.default_rng([seed, index, 2]).random()
        if u < composed_share:
            return COMPOSED
        if u < composed_share + plain_share:
            return PLAIN
    return pair_family(index)


def pair_generators(config: PairConfig) -> list[str]:
    """The generators a folder made with ``config`` draws from: the ten families, ``"composed"``
    when ``config.composed_share`` > 0 and ``"plain"`` when ``config.plain_share`` > 0."""
    return (list(FAMILIES) + ([COMPOSED] if config.composed_share > 0 else [])
            + ([PLAIN] if config.plain_share > 0 else []))


def near_sample_blocks(n_uniform: int, n_near: int, n_sigmas: int) -> list[np.ndarray]:
    """Indices into a pair's SDF samples of each σ's near-surface block (in ``near_sigmas`` order):
    :func:`sdf_samples` lays out ``n_uniform`` uniform samples, then one block per σ."""
    return [n_uniform + ix for ix in np.array_split(np.arange(n_near), n_sigmas)]


def sdf_samples(sdf: SDFFunction, surface: np.ndarray, n_uniform: int, n_near: int,
                sigmas: tuple[float, ...], bound: float, rng: np.random.Generator):
    """(S, 3) sample positions and (S,) signed distances: uniform + near-surface Gaussian."""
    uniform = rng.uniform(-bound, bound, (n_uniform, 3))
    per_sigma = near_sample_blocks(0, n_near, len(sigmas))
    near = [surface[rng.integers(0, len(surface), len(ix))] + rng.normal(0, s, (len(ix), 3))
            for ix, s in zip(per_sigma, sigmas)]
    pts = np.clip(np.concatenate([uniform, *near]), -bound, bound).astype(np.float32)
    return pts, np.asarray(sdf(pts), np.float32)


def front_image(mesh: trimesh.Trimesh, resolution: int) -> np.ndarray:
    """(H, W, 3) uint8 grey-shaded front view — the prompt image."""
    from dg3dlab.geometry.render import front_camera, render_mesh

    return render_mesh(mesh, front_camera(resolution=resolution)).rgb()


def make_fine(family: str, rng: np.random.Generator, config: PairConfig):
    """A procedural fine shape in the unit box: (shape, mesh, normalisation, unit-box SDF)."""
    shape = make_shape(family, rng, detail_scale=config.detail_scale)
    raw = sdf_to_mesh(shape.sdf, config.fine_resolution)
    fine, norm = normalize_mesh(raw)
    return shape, fine, norm, UnitBoxSDF(shape, norm.center, norm.scale)


def make_pair(index: int, seed: int, config: PairConfig, family: str | None = None) -> Pair:
    """Build pair ``index`` of the dataset with seed ``seed``. Deterministic in (seed, index)."""
    rng = pair_seed(seed, index)
    family = family or pair_generator(seed, index, config.composed_share, config.plain_share)
    shape, fine, norm, fine_sdf_fn = make_fine(family, rng, config)
    coarse = degrade(config.degradation, fine, fine_sdf_fn, seed=int(rng.integers(2 ** 31)))
    fs = sample_surface(fine, config.n_surface_points, rng)
    cs = sample_surface(coarse, config.n_surface_points, rng)
    fine_q, fine_d = sdf_samples(fine_sdf_fn, fs.points, config.n_sdf_uniform, config.n_sdf_near,
                                 config.near_sigmas, config.sdf_bound, rng)
    coarse_q, coarse_d = sdf_samples(MeshSDF(coarse), cs.points, config.n_sdf_uniform,
                                     config.n_sdf_near, config.near_sigmas, config.sdf_bound, rng)
    return Pair(
        index=index, family=family, split=pair_split(seed, index, config.heldout_fraction),
        params=dict(shape.params), fine_mesh=fine, coarse_mesh=coarse,
        fine_points=fs.points, fine_normals=fs.normals,
        coarse_points=cs.points, coarse_normals=cs.normals,
        fine_sdf_points=fine_q, fine_sdf=fine_d, coarse_sdf_points=coarse_q, coarse_sdf=coarse_d,
        image=front_image(fine, config.image_resolution),
        meta={"seed": seed, "config": asdict(config), "config_digest": config.digest(),
              "degradation": {"name": config.degradation,
                              "params": degradation_params(config.degradation)},
              "normalization": {"center": list(norm.center), "scale": norm.scale},
              "format": PAIR_FORMAT_VERSION},
    )


# ------------------------------------------------------------------ storage

def save_pair(pair: Pair, path: str | os.PathLike) -> Path:
    """Write a pair as one compressed .npz, atomically. Normals and SDF values in fp16."""
    header = {"index": pair.index, "family": pair.family, "split": pair.split,
              "params": pair.params, "meta": pair.meta}
    arrays = {
        "header": np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
        "fine_vertices": np.asarray(pair.fine_mesh.vertices, np.float32),
        "fine_faces": np.asarray(pair.fine_mesh.faces, np.int32),
        "coarse_vertices": np.asarray(pair.coarse_mesh.vertices, np.float32),
        "coarse_faces": np.asarray(pair.coarse_mesh.faces, np.int32),
        "fine_points": pair.fine_points.astype(np.float32),
        "fine_normals": pair.fine_normals.astype(np.float16),
        "coarse_points": pair.coarse_points.astype(np.float32),
        "coarse_normals": pair.coarse_normals.astype(np.float16),
        "fine_sdf_points": pair.fine_sdf_points.astype(np.float32),
        "fine_sdf": pair.fine_sdf.astype(np.float16),
        "coarse_sdf_points": pair.coarse_sdf_points.astype(np.float32),
        "coarse_sdf": pair.coarse_sdf.astype(np.float16),
        "image": pair.image.astype(np.uint8),
    }
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
    return path


def load_pair(path: str | os.PathLike) -> Pair:
    """Read a pair written by :func:`save_pair`; a corrupt file raises DataError."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        header = json.loads(a["header"].tobytes().decode())
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: corrupt or unreadable pair file ({type(exc).__name__})") from None
    f32 = lambda k: a[k].astype(np.float32)  # noqa: E731
    return Pair(
        index=header["index"], family=header["family"], split=header["split"],
        params=header["params"], meta=header["meta"],
        fine_mesh=trimesh.Trimesh(a["fine_vertices"], a["fine_faces"], process=False),
        coarse_mesh=trimesh.Trimesh(a["coarse_vertices"], a["coarse_faces"], process=False),
        fine_points=f32("fine_points"), fine_normals=f32("fine_normals"),
        coarse_points=f32("coarse_points"), coarse_normals=f32("coarse_normals"),
        fine_sdf_points=f32("fine_sdf_points"), fine_sdf=f32("fine_sdf"),
        coarse_sdf_points=f32("coarse_sdf_points"), coarse_sdf=f32("coarse_sdf"),
        image=a["image"],
    )


def pair_path(out_dir: str | os.PathLike, index: int) -> Path:
    """Where pair ``index`` is stored under ``out_dir``: ``pairs/pair_<index:05d>.npz``."""
    return Path(out_dir) / "pairs" / f"pair_{index:05d}.npz"


def _is_complete(path: Path, config: PairConfig) -> bool:
    """A finished pair made with this config (a corrupt or stale file counts as missing)."""
    if not path.exists():
        return False
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(z["header"].tobytes().decode())
            z["image"]  # touch one more member: its CRC is checked on read
        return header["meta"]["config_digest"] == config.digest()
    except Exception:
        return False


def _build_and_save(index: int, seed: int, config: PairConfig, out_dir: str) -> tuple[int, float]:
    t0 = time.perf_counter()
    save_pair(make_pair(index, seed, config), pair_path(out_dir, index))
    return index, time.perf_counter() - t0


@dataclass
class PairsReport:
    """What :func:`generate_pairs` did."""

    out_dir: str
    n: int
    generated: int
    reused: int
    seconds: float
    train: list[int]
    heldout: list[int]

    @property
    def pairs_per_second(self) -> float:
        """Pairs generated per wall-clock second (NaN when no time was spent)."""
        return self.generated / self.seconds if self.seconds > 0 else float("nan")


def generate_pairs(out_dir: str | os.PathLike, n: int, seed: int = 0,
                   config: PairConfig = PairConfig(), workers: int = 1,
                   progress: bool = True, only_split: str | None = None) -> PairsReport:
    """Make pairs 0..n-1 under ``out_dir`` (resumable) and write ``out_dir/manifest.json``.

    ``only_split`` ('train' or 'heldout') makes just that split's pairs — e.g. to evaluate a
    shipped checkpoint on its held-out shapes without rebuilding the training set.
    """
    out_dir = Path(out_dir)
    (out_dir / "pairs").mkdir(parents=True, exist_ok=True)
    splits = {i: pair_split(seed, i, config.heldout_fraction) for i in range(n)}
    wanted = [i for i in range(n) if only_split is None or splits[i] == only_split]
    todo = [i for i in wanted if not _is_complete(pair_path(out_dir, i), config)]
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=len(wanted), initial=len(wanted) - len(todo), desc="pairs", unit="pair")
    if workers <= 1 or len(todo) <= 1:
        for i in todo:
            _build_and_save(i, seed, config, str(out_dir))
            if bar is not None:
                bar.update(1)
    else:
        # spawn: workers start clean (no inherited torch/BLAS threads); each writes its own file.
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(_build_and_save, i, seed, config, str(out_dir)) for i in todo]
            for fut in as_completed(futures):
                fut.result()
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - t0
    report = PairsReport(str(out_dir), n, len(todo), len(wanted) - len(todo), seconds,
                         [i for i in range(n) if splits[i] == "train"],
                         [i for i in range(n) if splits[i] == "heldout"])
    manifest_path = out_dir / "manifest.json"
    if only_split is not None:
        # The folder may hold the other split too (from an earlier full run): derive it from
        # the files themselves rather than from whatever manifest was there before.
        others = (i for i in range(n) if splits[i] != only_split)
        if all(_is_complete(pair_path(out_dir, i), config) for i in others):
            only_split = None
    manifest = {"n": n, "seed": seed, "only_split": only_split, "config": asdict(config),
                "config_digest": config.digest(),
                "format": PAIR_FORMAT_VERSION, "families": pair_generators(config),
                "split": {"train": report.train, "heldout": report.heldout}}
    atomic_write_text(manifest_path, json.dumps(manifest, indent=1))
    return report


def read_pair_manifest(root: str | os.PathLike) -> dict:
    """The ``manifest.json`` of a pair folder made by :func:`generate_pairs`; a one-line
    :class:`DataError` for a folder that is missing, a file, or holds no usable manifest."""
    root = Path(root)
    path = root / "manifest.json"
    if root.exists() and not root.is_dir():
        raise DataError(f"{root} is a file, not a pair folder")
    if not path.is_file():
        raise DataError(f"{root}: no pairs here (no manifest.json) — make them with "
                        f"`dg3dlab pairs --out {root}`")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as exc:   # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise DataError(f"{path}: not a pair manifest ({type(exc).__name__})") from None
    split = manifest.get("split") if isinstance(manifest, dict) else None
    if not (isinstance(split, dict) and {"train", "heldout"} <= set(split)
            and isinstance(manifest.get("n"), int)):
        raise DataError(f"{path}: not a pair manifest (no pair count or train / held-out split)")
    return manifest


class PairDataset:
    """The pairs of a directory made by :func:`generate_pairs`, optionally one split."""

    def __init__(self, root: str | os.PathLike, split: str | None = None, limit: int | None = None):
        """``limit``: only pairs with index < limit (a run that asked for fewer pairs than the
        folder holds sees exactly its own pairs and split)."""
        self.root = Path(root)
        self.manifest = read_pair_manifest(self.root)
        if split is None:
            only = self.manifest.get("only_split")
            self.indices = (list(range(self.manifest["n"])) if only is None
                            else list(self.manifest["split"][only]))
        elif split in ("train", "heldout"):
            only = self.manifest.get("only_split")
            if only is not None and only != split:
                raise DataError(f"{self.root}: only the {only!r} pairs were generated here")
            self.indices = list(self.manifest["split"][split])
        else:
            raise ValueError(f"split must be 'train', 'heldout' or None, not {split!r}")
        if limit is not None:
            self.indices = [i for i in self.indices if i < limit]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> Pair:
        return load_pair(pair_path(self.root, self.indices[i]))
