"""The user's pipeline: a coarse mesh (+ an image) → a refined mesh, in the input's own frame.

load + validate → normalise to the unit box → sample the surface → encode with FPS query points
(the coarse latent z0) → integrate the flow from z0 → decode (anchors: the coarse query points)
→ marching cubes → undo the normalisation. Also the held-out evaluation of a refiner.

Without an image, a refiner trained with image prompts gets one rendered from the *input mesh
itself* with the training camera (front view, grey shading): the prompt then carries only what
the coarse shape shows. Pass ``image=`` to use a real prompt.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch
import trimesh

from .autoencoding import decode_mesh, encode_surface
from .data.pairs import PairDataset, front_image
from .errors import ImageError
from .flow import Trajectory
from .geometry.grid import DEFAULT_NARROW_BAND, EmptySurfaceError
from .geometry.io import normalize_mesh
from .geometry.sampling import sample_surface
from .evaluate import metric_row, metrics_table, summarise
from .metrics import DEFAULT_METRIC_POINTS, Reference
from .models.vae import VecSetVAE
from .refiner import Refiner, sample_latents



@dataclass(frozen=True)
class RefineSettings:
    """Inference knobs. steps: Euler/Heun steps; guidance: CFG scale (1 = conditional only);
    noise_level: integer DDPM level added to z0 first (0 = off; the paper's option is 100)."""

    steps: int = 10
    guidance: float = 1.0
    noise_level: int = 0
    sampler: str = "euler"
    resolution: int = 64
    n_points: int = 20_000
    seed: int = 0
    narrow_band: float | None = DEFAULT_NARROW_BAND   # exact decoder queries near the surface only (None: all)


@dataclass
class RefineResult:
    refined: trimesh.Trimesh          # in the input's frame and scale
    refined_unit: trimesh.Trimesh     # in the unit box
    input_unit: trimesh.Trimesh       # the normalised input
    trajectory: Trajectory            # flow states (K+1, 1, M, C[+3]) (Refiner.to_state)
    query_points: np.ndarray          # (M, 3) the tokens' coarse anchors (unit box)
    image: np.ndarray | None          # the prompt used (H, W, 3) uint8
    image_source: str                 # "given", "rendered from the input" or "none"
    seconds: dict = field(default_factory=dict)
    refined_query_points: np.ndarray | None = None   # (M, 3) where the refined tokens were decoded


def load_image(path) -> np.ndarray:
    """An image file → (H, W, 3) uint8; anything unreadable gives one-line :class:`ImageError`."""
    from pathlib import Path

    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise ImageError(f"{path}: no image file here")
    try:
        with Image.open(path) as im:   # reads the header only: the size is checked before decoding
            width, height = im.size
            if min(width, height) < 8 or max(width, height) > 8192:
                raise ImageError(f"{path}: image size {width}×{height} is outside 8…8192 pixels")
            img = np.asarray(im.convert("RGB"))
    except Image.DecompressionBombError:   # a header claiming billions of pixels
        raise ImageError(f"{path}: image size is far beyond 8192×8192 pixels") from None
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise ImageError(f"{path}: not a readable image ({type(exc).__name__})") from None
    return img


def prompt_image(refiner: Refiner, mesh_unit: trimesh.Trimesh, image: np.ndarray | None
                 ) -> tuple[np.ndarray | None, str]:
    if not refiner.uses_image:
        return None, "none"
    if image is not None:
        img = np.asarray(image)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=-1)
        return img[..., :3].astype(np.uint8), "given"
    return front_image(mesh_unit, 128), "rendered from the input"


@torch.no_grad()
def refine_latent(refiner: Refiner, vae: VecSetVAE, points: np.ndarray, normals: np.ndarray,
                  image: np.ndarray | None, settings: RefineSettings = RefineSettings(),
                  progress: bool = False) -> tuple[Trajectory, torch.Tensor]:
    """Unit-box surface samples (N, 3) + normals → (trajectory of flow states, coarse anchors
    (1, M, 3)); ``refiner.from_state(state, anchors)`` gives a state's latent and its anchors."""
    dev = next(vae.parameters()).device
    enc = encode_surface(vae, points, normals, seed=settings.seed)
    images = None if image is None else torch.from_numpy(np.ascontiguousarray(image))[None].to(dev)
    traj = sample_latents(refiner, refiner.to_state(enc.z), images, settings.steps, settings.guidance,
                          settings.noise_level, settings.sampler, seed=settings.seed,
                          progress=progress, anchors=enc.query_points)
    return traj, enc.query_points


def refine_mesh(refiner: Refiner, vae: VecSetVAE, mesh: trimesh.Trimesh,
                image: np.ndarray | None = None, settings: RefineSettings = RefineSettings(),
                progress: bool = False) -> RefineResult:
    """Refine a (validated) mesh in any frame; the result comes back in the same frame."""
    seconds = {}
    t0 = time.perf_counter()
    unit, norm = normalize_mesh(mesh)
    surface = sample_surface(unit, settings.n_points, seed=settings.seed)
    img, source = prompt_image(refiner, unit, image)
    seconds["prepare"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    traj, anchors = refine_latent(refiner, vae, surface.points, surface.normals, img, settings,
                                  progress)
    seconds["flow"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    z, moved = refiner.from_state(traj.final, anchors)
    refined_unit = decode_mesh(vae, z, settings.resolution, moved, settings.narrow_band)
    seconds["decode"] = time.perf_counter() - t0
    return RefineResult(norm.inverse_mesh(refined_unit), refined_unit, unit, traj,
                        anchors[0].cpu().numpy(), img, source, seconds, moved[0].cpu().numpy())


# ------------------------------------------------------------------ held-out evaluation

@dataclass
class FlowEvalReport:
    n_shapes: int
    refined: dict
    coarse: dict
    vae_coarse: dict
    per_family: dict = field(default_factory=dict)
    failures: int = 0
    settings: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        return {"n_shapes": self.n_shapes, "refined": self.refined, "coarse": self.coarse,
                "vae_coarse": self.vae_coarse, "per_family": self.per_family,
                "failures": self.failures, "settings": self.settings}

    def table(self) -> str:
        ratio = self.refined["chamfer_l1"] / max(self.coarse["chamfer_l1"], 1e-12)
        return metrics_table(self.n_shapes, self.failures,
                             {n: getattr(self, n) for n in ("refined", "coarse", "vae_coarse")},
                             f"CD(refined) / CD(coarse) = {ratio:.3f}")


def evaluate_flow(refiner: Refiner, vae: VecSetVAE, data_root, split: str = "heldout",
                  settings: RefineSettings = RefineSettings(), max_shapes: int | None = None,
                  n_points: int = DEFAULT_METRIC_POINTS, progress: bool = True) -> FlowEvalReport:
    """Refined vs fine, coarse vs fine and VAE(coarse) vs fine on the pairs of ``split``.

    Each coarse shape goes through exactly the user's path (:func:`refine_latent` on its stored
    surface samples, with the pair's prompt image): FPS query points on the coarse cloud, no
    knowledge of the fine shape. Decoding uses ``settings.narrow_band`` (exact queries near the
    surface only: ~5× faster than dense, and the dense grid's mesh on the measured shapes); the
    ``vae_coarse`` row is thus a cross-check against ``evaluate_vae``'s dense VAE(coarse).
    """
    dataset = PairDataset(data_root, split)
    n = len(dataset) if max_shapes is None else min(max_shapes, len(dataset))
    items = range(n)
    if progress:
        from tqdm.auto import tqdm
        items = tqdm(items, desc="eval-flow", unit="shape")
    rows: dict[str, list] = {"refined": [], "coarse": [], "vae_coarse": []}
    families, failures = [], 0
    for i in items:
        pair = dataset[i]
        fine = Reference.of(pair.fine_mesh, n_points, seed=i)   # shared by the three rows
        image = pair.image if refiner.uses_image else None
        s = replace(settings, seed=pair.index)
        traj, anchors = refine_latent(refiner, vae, pair.coarse_points, pair.coarse_normals, image, s)
        meshes = {}
        for name, state in (("refined", traj.final), ("vae_coarse", traj.states[0])):
            try:
                z, at = refiner.from_state(state, anchors)
                meshes[name] = decode_mesh(vae, z, s.resolution, at, s.narrow_band)
            except EmptySurfaceError:
                meshes[name] = None
                failures += 1
        meshes["coarse"] = pair.coarse_mesh
        for name, m in meshes.items():
            rows[name].append(metric_row(m, fine))
        families.append(pair.family)

    summary, per_family = summarise(rows, families)
    return FlowEvalReport(n, summary["refined"], summary["coarse"], summary["vae_coarse"],
                          per_family, failures, asdict(settings))
