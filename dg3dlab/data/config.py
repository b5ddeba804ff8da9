"""Configuration dataclasses with named presets.

Override any field with :func:`dataclasses.replace`:

>>> from dataclasses import replace
>>> cfg = replace(PAIR_PRESETS["classroom"], fine_resolution=160)
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

PRESET_NAMES = ("smoke", "classroom", "paper")


@dataclass(frozen=True)
class PairConfig:
    """How coarse–fine pairs are made and stored.

    n_surface_points: surface samples (with normals) per shape (paper N = 20480)
    n_sdf_uniform:    SDF samples uniform in [-sdf_bound, sdf_bound]³ per shape
    n_sdf_near:       SDF samples near the surface per shape (half at each σ of near_sigmas)
    near_sigmas:      Gaussian offsets (world units) of the near-surface samples
    fine_resolution:  marching-cubes grid of the fine mesh (128³ resolves 2 % detail by ~2 voxels)
    image_resolution: side of the front-view prompt image (pixels)
    detail_scale:     multiplies the procedural detail sizes (1 = 2–5 % of the box)
    degradation:      name in dg3dlab.data.degrade.DEGRADATIONS
    heldout_fraction: share of pairs in the fixed held-out split
    composed_share:   share of pairs whose fine shape is a composed one (``data.shapes.composed``:
                      random CSG programs) instead of one of the ten families; 0 = families only
    plain_share:      share of pairs whose fine shape is a plain one (``plain_program``: one solid
                      of random proportions or a composed body, no detail); drawn after the
                      composed share, so the composed pairs are those of the same folder without it
    """

    n_surface_points: int = 20480
    n_sdf_uniform: int = 16384
    n_sdf_near: int = 32768
    near_sigmas: tuple[float, float] = (0.005, 0.02)
    sdf_bound: float = 0.55
    fine_resolution: int = 128
    image_resolution: int = 128
    detail_scale: float = 1.0
    degradation: str = "sparse_view"
    heldout_fraction: float = 0.1
    composed_share: float = 0.0
    plain_share: float = 0.0

    def __post_init__(self):
        for name in ("composed_share", "plain_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {getattr(self, name)}")
        if self.composed_share + self.plain_share > 1.0:
            raise ValueError(f"composed_share + plain_share must be at most 1, got "
                             f"{self.composed_share} + {self.plain_share}")

    def digest(self) -> str:
        """Short hash identifying everything that changes a pair's content."""
        fields = asdict(self)
        for name in ("composed_share", "plain_share"):
            if fields[name] == 0.0:
                # folders made before the field existed keep their digest
                del fields[name]
        blob = json.dumps(fields, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:12]


PAIR_PRESETS: dict[str, PairConfig] = {
    "smoke": PairConfig(n_surface_points=2048, n_sdf_uniform=2048, n_sdf_near=2048,
                        fine_resolution=64, image_resolution=64),
    "classroom": PairConfig(),
    "paper": PairConfig(n_sdf_uniform=100_000, n_sdf_near=200_000, fine_resolution=256,
                        image_resolution=512),
}


def pair_preset(name: str) -> PairConfig:
    """The :class:`PairConfig` of preset ``name`` (smoke, classroom, paper); ValueError if unknown."""
    if name not in PAIR_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PAIR_PRESETS)}")
    return PAIR_PRESETS[name]
