"""Does an input look like the shapes the models were trained on? The out-of-distribution score of
``dg3dlab refine``.

**The scores** (:data:`SCORE_NAMES`; a calibration names the one it thresholds). Each encodes the
input's unit-box surface samples exactly as the refiner's starting point is encoded (the coarse
latent z0 and its anchors) and asks how well the VAE describes the input:

* ``vae_surface_error_p90`` / ``vae_surface_error`` — query the decoded SDF at 4 096 surface
  samples of the input and take the 90th percentile / the mean of |SDF| (unit-box units). No
  marching cubes: a fraction of a second on a CPU.
* ``vae_chamfer`` — march the VAE's reconstruction of the input (at 64³, whatever the
  refinement's resolution) and take its Chamfer-L1 to the input (:func:`reconstruction_chamfer`):
  one more decode, about a second.

The VAE describes a shape like its training shapes with a field that is near zero on the shape's
surface; on a shape unlike them the field misses the surface, and every state of the flow is
decoded by that same VAE.

**The calibration** holds the score of the training pairs' coarse shapes, computed along the
user's path (normalise, sample, encode, score: :func:`score_mesh`), and a threshold at a fixed
percentile of them (the 99th). It is a small JSON file beside the refiner checkpoint
(``<refiner>.ood.json``: :func:`calibration_path`), keyed by the VAE's weights digest, since the
score reads the VAE only, and it names its score. ``dg3dlab calibrate-ood``
(:mod:`dg3dlab.experiments.ood_calibration`) writes it and measures, on held-out pairs and on meshes
from outside the families, how well each candidate score predicts a refinement that makes the shape
worse (``results/ood/README.md``): the VAE's own reconstruction error does; the refiner's velocity
and the latent's distance to training latents do not.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import trimesh

from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.core.checkpoint import weights_digest
from dg3dlab.data.pairs import PairDataset
from dg3dlab.data.samples import default_refiner_checkpoint, families_refiner_checkpoint
from dg3dlab.geometry.grid import EmptySurfaceError
from dg3dlab.geometry.io import normalize_mesh
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.metrics import compare_meshes
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.vae.autoencoding import decode_mesh, encode_surface
from dg3dlab.vae.model import VecSetVAE

SCORE_NAME = "vae_surface_error_p90"   # the score used without a calibration naming one
SCORE_POINTS = 4096            # decoder queries per score
CALIBRATION_SUFFIX = ".ood.json"
DEFAULT_PERCENTILE = 99.0
QUANTILES = (0.5, 0.9, 0.95, 0.99, 1.0)


@dataclass(frozen=True)
class OODCalibration:
    """The training distribution of the score and the threshold beyond which an input is out of
    distribution: ``threshold`` = the ``percentile``-th percentile of the scores of ``n_shapes``
    training coarse shapes (``quantiles``: a few more of them; ``mean``, ``std``), valid for the
    VAE whose weights digest is ``vae_sha256``; ``command``: what made it."""

    score: str
    threshold: float
    percentile: float
    n_shapes: int
    mean: float
    std: float
    quantiles: dict = field(default_factory=dict)
    vae_sha256: str = ""
    data: str = ""
    command: str = ""

    def as_dict(self) -> dict:
        """The calibration as a JSON-ready dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> OODCalibration:
        """A calibration from :meth:`as_dict`'s form; ValueError when fields are missing or wrong."""
        try:
            cal = cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})
            if not np.isfinite(float(cal.threshold)):
                raise ValueError("the threshold is not a finite number")
            if cal.score not in SCORE_NAMES:
                raise ValueError(f"unknown score {cal.score!r}")
        except (TypeError, ValueError, KeyError) as exc:
            raise ValueError(f"not an OOD calibration ({exc})") from None
        return cal

    def z_score(self, score: float) -> float:
        """How many training standard deviations ``score`` lies above the training mean."""
        return (score - self.mean) / max(self.std, 1e-12)


@dataclass
class OODCheck:
    """One input's score against a calibration: ``threshold`` None when none applies (``note``
    says why); :attr:`out_of_distribution` is True only beyond a threshold."""

    score: float
    threshold: float | None
    name: str = SCORE_NAME
    note: str = ""
    z_score: float | None = None

    @property
    def out_of_distribution(self) -> bool:
        """True when a threshold applies and the score exceeds it."""
        return self.threshold is not None and self.score > self.threshold

    def as_json(self) -> dict:
        """The check as a JSON-ready dict (``threshold`` null when unavailable)."""
        return {"name": self.name, "score": self.score, "threshold": self.threshold,
                "z_score": self.z_score, "out_of_distribution": self.out_of_distribution,
                "calibration": self.note}

    def warning(self) -> str | None:
        """The one line to show a user when the input is out of distribution (else None)."""
        if not self.out_of_distribution:
            return None
        return (f"warning: this input looks unlike the shapes the classroom models were trained on "
                f"(out-of-distribution score {self.score:.4f} > threshold {self.threshold:.4f}); "
                f"the refined mesh is likely worse than the input")

    def describe(self) -> str:
        """A short text: the score, the threshold (or why there is none) and the verdict."""
        if self.threshold is None:
            return f"out-of-distribution score {self.score:.4f} (no threshold: {self.note})"
        verdict = "out of distribution" if self.out_of_distribution else "in distribution"
        return f"out-of-distribution score {self.score:.4f}, threshold {self.threshold:.4f}: {verdict}"


@torch.no_grad()
def surface_distances(vae: VecSetVAE, z: torch.Tensor, anchors: torch.Tensor | None,
                      points: np.ndarray, n_points: int = SCORE_POINTS, seed: int = 0) -> np.ndarray:
    """|decoded SDF| (n,) of a latent z (1, M, C) (+ its anchors (1, M, 3)) at ``n_points`` of the
    surface samples ``points`` (N, 3) it encodes, chosen with ``seed`` (all of them if fewer)."""
    points = np.asarray(points, np.float32)
    rng = np.random.default_rng([seed, 1])
    idx = rng.choice(len(points), n_points, replace=False) if len(points) > n_points else slice(None)
    return np.abs(vae.sdf_function(z, anchors)(points[idx]))


def _mean(d: np.ndarray) -> float:
    return float(d.mean())


def _p90(d: np.ndarray) -> float:
    return float(np.quantile(d, 0.9))


# The surface scores: statistics of surface_distances (no marching cubes).
SCORES = {"vae_surface_error": _mean, "vae_surface_error_p90": _p90}
#: The scores that march the VAE's reconstruction of the input first (one decode, about a second
#: at 64³ on a CPU): ``vae_chamfer``, its Chamfer-L1 to the input.
DECODED_SCORES = ("vae_chamfer",)
#: Every score a calibration may name, and ``dg3dlab refine`` computes.
SCORE_NAMES = (*SCORES, *DECODED_SCORES)
CHAMFER_POINTS = 20_000        # samples per surface of the vae_chamfer score
CHAMFER_RESOLUTION = RefineSettings().resolution   # its marching-cubes grid (64: the calibration's)
EMPTY_DECODE_CHAMFER = 0.5     # vae_chamfer of a reconstruction with no surface (half the unit box)


def surface_error(vae: VecSetVAE, z: torch.Tensor, anchors: torch.Tensor | None,
                  points: np.ndarray, n_points: int = SCORE_POINTS, seed: int = 0,
                  name: str = SCORE_NAME) -> float:
    """The score ``name`` (a key of :data:`SCORES`: the mean, or the 90th percentile, of
    :func:`surface_distances`, unit-box units) of a latent against the surface it encodes."""
    return SCORES[name](surface_distances(vae, z, anchors, points, n_points, seed))


@torch.no_grad()
def reconstruction_chamfer(vae: VecSetVAE, z: torch.Tensor, anchors: torch.Tensor | None,
                           unit: trimesh.Trimesh) -> float:
    """``vae_chamfer``: Chamfer-L1 (unit-box units) of the VAE's reconstruction of the input — z
    (1, M, C) at its anchors (1, M, 3), marched at :data:`CHAMFER_RESOLUTION`³ within the default
    narrow band, whatever resolution the refinement itself uses, so that a score always meets its
    calibration's — against the input's unit-box mesh ``unit`` (:data:`CHAMFER_POINTS` samples
    each, seed 0); :data:`EMPTY_DECODE_CHAMFER` when the reconstruction has no surface."""
    try:
        recon = decode_mesh(vae, z, CHAMFER_RESOLUTION, anchors, RefineSettings().narrow_band)
    except EmptySurfaceError:
        return EMPTY_DECODE_CHAMFER
    return float(compare_meshes(recon, unit, n_points=CHAMFER_POINTS, seed=0).chamfer_l1)


def input_score(vae: VecSetVAE, z: torch.Tensor, anchors: torch.Tensor | None,
                unit: trimesh.Trimesh | None, points: np.ndarray,
                settings: RefineSettings = RefineSettings(), name: str = SCORE_NAME) -> float:
    """The score ``name`` (one of :data:`SCORE_NAMES`) of an input's encoding z (1, M, C) with its
    anchors (1, M, 3): a surface score reads the decoded field at the unit-box surface samples
    ``points`` (N, 3); ``vae_chamfer`` marches the reconstruction and compares it with the
    unit-box mesh ``unit``. ValueError for an unknown name, or ``vae_chamfer`` without a mesh."""
    if name in SCORES:
        return surface_error(vae, z, anchors, points, seed=settings.seed, name=name)
    if name in DECODED_SCORES:
        if unit is None:
            raise ValueError(f"the {name} score compares a reconstruction with the input mesh: "
                             "give the mesh, not only its samples")
        return reconstruction_chamfer(vae, z, anchors, unit)
    raise ValueError(f"unknown score {name!r}; choose from {', '.join(SCORE_NAMES)}")


def score_points(vae: VecSetVAE, points: np.ndarray, normals: np.ndarray,
                 settings: RefineSettings = RefineSettings(), name: str = SCORE_NAME,
                 unit: trimesh.Trimesh | None = None) -> float:
    """The score ``name`` of unit-box surface samples (N, 3) + normals (and, for ``vae_chamfer``,
    the unit-box mesh ``unit`` they come from), encoded as
    :func:`dg3dlab.refiner.sampling.refine_latent` encodes them (``settings.seed``)."""
    enc = encode_surface(vae, points, normals, seed=settings.seed)
    return input_score(vae, enc.z, enc.query_points, unit, points, settings, name)


def score_mesh(vae: VecSetVAE, mesh: trimesh.Trimesh,
               settings: RefineSettings = RefineSettings(), name: str = SCORE_NAME) -> float:
    """The score ``name`` of a mesh in any frame along the user's path of
    :func:`dg3dlab.pipeline.refine_mesh`: normalise, sample ``settings.n_points``, encode, score."""
    unit, _ = normalize_mesh(mesh)
    surface = sample_surface(unit, settings.n_points, seed=settings.seed)
    return score_points(vae, surface.points, surface.normals, settings, name, unit)


def calibrate(vae: VecSetVAE, data_root, split: str | None = "train",
              settings: RefineSettings = RefineSettings(), percentile: float = DEFAULT_PERCENTILE,
              max_shapes: int | None = None, progress: bool = False, command: str = "",
              name: str = SCORE_NAME) -> tuple[OODCalibration, list[dict]]:
    """Score ``name`` of the coarse shape of every pair of ``split`` (:func:`score_mesh`) → (the
    calibration with its threshold at ``percentile``, the rows {index, family, score})."""
    dataset = PairDataset(data_root, split)
    n = len(dataset) if max_shapes is None else min(max_shapes, len(dataset))
    items = range(n)
    if progress:
        from tqdm.auto import tqdm
        items = tqdm(items, desc="ood-calibrate", unit="shape")
    rows = []
    for i in items:
        pair = dataset[i]
        rows.append({"index": pair.index, "family": pair.family,
                     "score": score_mesh(vae, pair.coarse_mesh, settings, name)})
    return calibration_of([r["score"] for r in rows], vae, percentile, str(data_root), command,
                          name), rows


def calibration_of(scores, vae: VecSetVAE | None = None, percentile: float = DEFAULT_PERCENTILE,
                   data: str = "", command: str = "", name: str = SCORE_NAME) -> OODCalibration:
    """A calibration from the scores of training shapes: the threshold at their ``percentile``."""
    s = np.asarray(scores, np.float64)
    if not len(s) or not np.isfinite(s).all():
        raise ValueError("a calibration needs one or more finite scores")
    return OODCalibration(name, float(np.percentile(s, percentile)), float(percentile), int(len(s)),
                          float(s.mean()), float(s.std()),
                          {f"q{round(q * 100):d}": float(np.quantile(s, q)) for q in QUANTILES},
                          weights_digest(vae) if vae is not None else "", data, command)


def calibration_path(refiner_checkpoint) -> Path:
    """Where the calibration of a refiner checkpoint lives: ``<name>.ood.json`` beside it."""
    p = Path(refiner_checkpoint)
    return p.with_name(p.stem + CALIBRATION_SUFFIX)


def save_calibration(calibration: OODCalibration, path) -> Path:
    """Write a calibration as JSON (atomically) → the path."""
    atomic_write_text(path, json.dumps(calibration.as_dict(), indent=1) + "\n")
    return Path(path)


def load_calibration(path, vae: VecSetVAE | None = None) -> tuple[OODCalibration | None, str]:
    """The calibration in ``path`` if it exists, parses and was made for ``vae`` (its weights
    digest) → (calibration, where it came from), else (None, why not)."""
    path = Path(path)
    if not path.is_file():
        return None, f"no calibration file {path.name}"
    try:
        cal = OODCalibration.from_dict(json.loads(path.read_text()))
    except (OSError, ValueError) as exc:
        return None, f"{path.name} is unreadable ({type(exc).__name__})"
    if vae is not None and cal.vae_sha256 and cal.vae_sha256 != weights_digest(vae):
        return None, f"{path.name} was calibrated for another VAE"
    return cal, str(path)


def find_calibration(vae: VecSetVAE, refiner_checkpoint=None) -> tuple[OODCalibration | None, str]:
    """The calibration for ``vae``: beside ``refiner_checkpoint`` if given and there, else a
    shipped one made for this VAE (beside the default refiner, ``refiner_classroom_mix.ood.json``,
    or beside the families-only one, ``refiner_classroom.ood.json``) → (calibration or None, its
    path or why there is none)."""
    notes = []
    candidates = [refiner_checkpoint] if refiner_checkpoint is not None else []
    candidates += [default_refiner_checkpoint(), families_refiner_checkpoint()]
    for ckpt in candidates:
        cal, note = load_calibration(calibration_path(ckpt), vae)
        if cal is not None:
            return cal, note
        notes.append(note)
    return None, "; ".join(dict.fromkeys(notes))


def check_score(score: float, calibration: OODCalibration | None, note: str = "") -> OODCheck:
    """A score against a calibration (None: no threshold, ``note`` says why)."""
    if calibration is None:
        return OODCheck(float(score), None, SCORE_NAME, note or "no calibration")
    return OODCheck(float(score), float(calibration.threshold), calibration.score, note,
                    calibration.z_score(score))


def auroc(scores, labels) -> float:
    """Area under the ROC curve of ``scores`` (N,) ranking the positives of ``labels`` (N,) bool
    above the negatives (ties count one half); NaN when one class is empty."""
    s = np.asarray(scores, np.float64)
    y = np.asarray(labels, bool)
    pos, neg = s[y], s[~y]
    if not len(pos) or not len(neg):
        return float("nan")
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return float((greater + 0.5 * ties) / (len(pos) * len(neg)))


def resolve_calibration(vae: VecSetVAE, calibration="auto", refiner_checkpoint=None
                        ) -> tuple[OODCalibration | None, str]:
    """The calibration to check an input against → (calibration or None, where it came from or
    why there is none). ``calibration``: "auto" (beside ``refiner_checkpoint`` if given, else the
    shipped one, if made for ``vae``: :func:`find_calibration`), an :class:`OODCalibration`, a
    ``.ood.json`` file, a refiner checkpoint (the calibration beside it, else the shipped one), or
    None (no threshold)."""
    if calibration is None:
        return None, "none given"
    if isinstance(calibration, OODCalibration):
        return calibration, "given"
    if isinstance(calibration, str) and calibration == "auto":
        return find_calibration(vae, refiner_checkpoint)
    path = Path(calibration)
    if path.name.endswith(CALIBRATION_SUFFIX):
        return load_calibration(path, vae)
    return find_calibration(vae, path)
