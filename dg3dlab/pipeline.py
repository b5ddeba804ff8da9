"""The user's pipeline: a coarse mesh (+ an image) → a refined mesh, in the input's own frame.

load + validate → normalise to the unit box → sample the surface → encode with FPS query points
(the coarse latent z0) → integrate the flow from z0 → decode (anchors: the coarse query points)
→ marching cubes → undo the normalisation.

Without an image, a refiner trained with image prompts gets one rendered from the *input mesh
itself* with the training camera (front view, grey shading): the prompt then carries only what
the coarse shape shows. Pass ``image=`` to use a real prompt.

Every refinement also scores its input (:mod:`dg3dlab.refiner.ood`): how well the VAE describes
the normalised input, against the same score on the training shapes. Beyond the calibrated
threshold the input looks unlike the shapes the models were trained on and the refined mesh is
likely worse than the input (``RefineResult.ood``; ``dg3dlab refine`` prints a warning).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from dg3dlab.core.errors import ImageError
from dg3dlab.geometry.io import normalize_mesh
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.flow import Trajectory
from dg3dlab.refiner.model import Refiner
from dg3dlab.refiner.ood import SCORE_NAME, OODCheck, check_score, input_score
from dg3dlab.refiner.ood import resolve_calibration as resolve_calibration   # re-exported
from dg3dlab.refiner.sampling import encode_samples, prompt_image, refine_latent
from dg3dlab.vae.autoencoding import decode_mesh
from dg3dlab.vae.model import VecSetVAE


@dataclass
class RefineResult:
    """What :func:`refine_mesh` returns: the refined mesh (input frame and unit box), the normalised
    input, the flow's trajectory, the tokens' anchors, the prompt used, seconds per stage and the
    input's out-of-distribution check (:class:`~dg3dlab.refiner.ood.OODCheck`)."""

    refined: trimesh.Trimesh          # in the input's frame and scale
    refined_unit: trimesh.Trimesh     # in the unit box
    input_unit: trimesh.Trimesh       # the normalised input
    trajectory: Trajectory            # flow states (K+1, 1, M, C[+3]) (Refiner.to_state)
    query_points: np.ndarray          # (M, 3) the tokens' coarse anchors (unit box)
    image: np.ndarray | None          # the prompt used (H, W, 3) uint8
    image_source: str                 # "given", "rendered from the input" or "none"
    seconds: dict = field(default_factory=dict)
    refined_query_points: np.ndarray | None = None   # (M, 3) where the refined tokens were decoded
    ood: OODCheck | None = None                       # the input's score against the calibration


def load_image(path) -> np.ndarray:
    """An image file → (H, W, 3) uint8; anything unreadable gives one-line :class:`ImageError`."""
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


def refine_mesh(refiner: Refiner, vae: VecSetVAE, mesh: trimesh.Trimesh,
                image: np.ndarray | None = None, settings: RefineSettings = RefineSettings(),
                progress: bool = False, calibration="auto") -> RefineResult:
    """Refine a (validated) mesh in any frame; the result comes back in the same frame.

    ``calibration`` (:func:`~dg3dlab.refiner.ood.resolve_calibration`: default the shipped one)
    sets the threshold of the input's out-of-distribution score, reported in ``RefineResult.ood``;
    refinement goes on whatever the score. The input is encoded once: the score reads the
    encoding the flow starts from."""
    seconds = {}
    t0 = time.perf_counter()
    unit, norm = normalize_mesh(mesh)
    surface = sample_surface(unit, settings.n_points, seed=settings.seed)
    img, source = prompt_image(refiner, unit, image, settings.prompt_size)
    enc = encode_samples(vae, surface.points, surface.normals, settings)
    cal, note = resolve_calibration(vae, calibration)
    name = cal.score if cal is not None else SCORE_NAME
    score = input_score(vae, enc.z, enc.query_points, unit, surface.points, settings, name)
    ood = check_score(score, cal, note)
    seconds["prepare"] = time.perf_counter() - t0   # normalise, sample, prompt, encode, OOD score
    t0 = time.perf_counter()
    traj, anchors = refine_latent(refiner, vae, surface.points, surface.normals, img, settings,
                                  progress, encoded=enc)
    seconds["flow"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    z, moved = refiner.from_state(traj.final, anchors)
    refined_unit = decode_mesh(vae, z, settings.resolution, moved, settings.narrow_band)
    seconds["decode"] = time.perf_counter() - t0
    return RefineResult(norm.inverse_mesh(refined_unit), refined_unit, unit, traj,
                        anchors[0].cpu().numpy(), img, source, seconds, moved[0].cpu().numpy(), ood)
