"""Procedural shape families with analytic signed distance functions.

Every family is a recognisable object made of a smooth/simple *base body* plus *fine
detail* (grooves, studs, threads, teeth, dimples, fins ...) whose size is 2-5 % of the
unit box by default, i.e. roughly 0.02-0.05 scene units: larger than one voxel of a 64^3
grid (so it is visible at the resolutions DetailGen3D works at) but exactly the kind of
thing a blurry low-resolution reconstruction erases. ``detail_scale`` multiplies those
detail sizes (depths, widths, pitches).

Families (default detail sizes)
-------------------------------
=============  ==========================================================================
vase           fluted belly (round flutes ~0.035 deep), ring grooves, lip bead
bolt           hex head + helical V-thread (pitch ~0.048, depth ~0.035)
gear           spur teeth (~0.045), raised hub ring, recessed web, keyway (axis z)
mug            raised vertical ribs (~0.038), rim/base grooves; torus handle on +x
studded_brick  toy brick: studs (~0.047 tall, optionally hollow), recessed underside
golf_ball      ~300 spherical dimples (~0.08 wide, ~0.03 deep)
heat_sink      parallel fins or square pins (~0.055 tall, ~0.035 thick, ~0.04 gaps)
barrel         raised hoops (~0.026), stave grooves (~0.02), recessed head, bung
crate          plank grooves (~0.026), raised edge battens (~0.026), hand holes
wheel          chevron tread + centre groove (~0.029), sidewall ribs, rim dish, lug holes
=============  ==========================================================================

Counts (teeth, flutes, ribs, dimples, fins) follow from the drawn sizes and spacings, so
they grow when ``detail_scale`` shrinks the detail.

Composed shapes
---------------
Beside the families, ``make_shape("composed", seed)`` (or :func:`composed_shape`) draws a
random CSG program: primitives, booleans, smooth blends, mirror symmetry, arrays and detail
operators at the same 2-5 % scale (:mod:`dg3dlab.data.shapes.composed`, ``docs/data.md``).
``Shape.params["program"]`` is the whole program as JSON and :func:`shape_from_program`
rebuilds the shape from it. ``make_shape("plain", seed)`` draws a detail-free program: one
solid of random proportions, or a composed body without its detail operators. ``"composed"``
and ``"plain"`` are in ``GENERATORS`` but not in ``FAMILIES``, so everything that cycles
through the families is unchanged.

Frame and size
--------------
* ``+y`` is up: objects stand on their base along y. The front faces ``+z`` (the prompt
  camera sits on +z looking at the origin).
* Every shape lies inside ``[-0.45, 0.45]^3`` (for ``detail_scale <= 2``) and its longest
  bounding-box side is at least 0.6.
* No structural part is thinner than ~0.04 (only the detail itself is).

SDF quality
-----------
Negative inside. Built from exact primitive SDFs (see :mod:`dg3dlab.data.sdf_ops`)
combined with min/max CSG, so the sign is exact and ``|grad sdf| = 1`` almost everywhere;
the value is the true Euclidean distance or a conservative bound near the surface.
Everything is vectorised float32 numpy, evaluated in cache-sized chunks.

Randomness
----------
``make_shape(family, seed)`` draws every continuous parameter (and integer counts) from
``np.random.default_rng(seed)`` -- never the global RNG -- and records them in
``Shape.params`` (JSON-serialisable), together with ``detail_scale``. The random draws do
not depend on ``detail_scale``, so the same seed with another ``detail_scale`` gives the
same object with finer/coarser detail.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from dg3dlab.data import sdf_ops as ops
from dg3dlab.data.shapes._common import _Draw
from dg3dlab.data.shapes.blocks import (_Crate, _draw_crate, _draw_gear, _draw_heat_sink,
                                        _draw_studded_brick, _draw_wheel, _Gear, _HeatSink,
                                        _StuddedBrick, _Wheel)
from dg3dlab.data.shapes.composed import _Composed, _draw_composed, _draw_plain, composed_program, plain_program
from dg3dlab.data.shapes.turned import (_Barrel, _Bolt, _draw_barrel, _draw_bolt, _draw_golf_ball,
                                        _draw_mug, _draw_vase, _GolfBall, _Mug, _Vase)

__all__ = ["FAMILIES", "COMPOSED", "PLAIN", "GENERATORS", "Shape", "make_shape", "random_shape",
           "composed_shape", "composed_program", "plain_program", "shape_from_program"]

FAMILIES: tuple[str, ...] = (
    "vase",
    "bolt",
    "gear",
    "mug",
    "studded_brick",
    "golf_ball",
    "heat_sink",
    "barrel",
    "crate",
    "wheel",
)

COMPOSED = "composed"
"""The generator of random CSG programs (:mod:`dg3dlab.data.shapes.composed`); not a family."""
PLAIN = "plain"
"""The generator of detail-free programs (:func:`plain_program`): plain solids and the composed
bodies without their detail; not a family."""
GENERATORS: tuple[str, ...] = FAMILIES + (COMPOSED, PLAIN)
"""Everything :func:`make_shape` draws: the ten families, the composed and the plain generator."""

_CHUNK = 1 << 16  # points per evaluation chunk (keeps temporaries in cache)
_MAX_DETAIL_SCALE = 2.0


# ======================================================================================
# public API
# ======================================================================================
@dataclass(frozen=True)
class Shape:
    """One procedural object: a family name plus the parameters drawn for it.

    ``sdf`` / ``coarse_sdf`` take points of shape ``(N, 3)`` (any ``(..., 3)`` works) in
    scene units and return float32 signed distances of shape ``(N,)`` (negative inside).
    ``coarse_sdf`` is the same object with *all* fine detail removed (the base body); it
    is meant for teaching and plots.
    """

    family: str
    params: dict = field(default_factory=dict)

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of the detailed object at ``points`` ``(N, 3)`` -> ``(N,)`` float32."""
        return self._evaluate(points, fine=True)

    def coarse_sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of the base body (no fine detail) -> ``(N,)`` float32."""
        return self._evaluate(points, fine=False)

    def _evaluate(self, points: np.ndarray, fine: bool) -> np.ndarray:
        if self.family not in _FAMILY_TABLE:
            raise ValueError(_unknown_family_message(self.family, GENERATORS))
        pts = np.asarray(points, dtype=np.float32)
        if pts.shape[-1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
        lead = pts.shape[:-1]
        flat = pts.reshape(-1, 3)
        model = _FAMILY_TABLE[self.family][1](self.params)
        out = np.empty(flat.shape[0], dtype=np.float32)
        for start in range(0, flat.shape[0], _CHUNK):
            stop = min(start + _CHUNK, flat.shape[0])
            p = ops.split_points(flat[start:stop])
            out[start:stop] = model(p, fine)
        return out.reshape(lead)


def make_shape(family: str, seed: int | np.random.Generator, detail_scale: float = 1.0) -> Shape:
    """Draw one ``family`` object (or a ``"composed"`` one) from ``seed`` (an int or a
    ``np.random.Generator``, which is advanced). ``detail_scale`` (0 < s <= 2) multiplies the
    fine-detail sizes."""
    if family not in _FAMILY_TABLE:
        raise ValueError(_unknown_family_message(family, GENERATORS))
    s = float(detail_scale)
    if not (math.isfinite(s) and 0.0 < s <= _MAX_DETAIL_SCALE):
        raise ValueError(f"detail_scale must be in (0, {_MAX_DETAIL_SCALE}], got {detail_scale!r}")
    rng = np.random.default_rng(seed)
    draw = _Draw(rng)
    _FAMILY_TABLE[family][0](draw)
    params = dict(draw.params)
    params["detail_scale"] = s
    return Shape(family=family, params=params)


def random_shape(
    seed: int | np.random.Generator, detail_scale: float = 1.0, families: Sequence[str] = FAMILIES
) -> Shape:
    """Pick a family uniformly from ``families`` with ``seed`` and draw an object of it."""
    fams = tuple(families)
    if not fams:
        raise ValueError("families must not be empty")
    for f in fams:
        if f not in _FAMILY_TABLE:
            raise ValueError(_unknown_family_message(f, GENERATORS))
    rng = np.random.default_rng(seed)
    family = fams[int(rng.integers(len(fams)))]
    return make_shape(family, rng, detail_scale)


def composed_shape(seed: int | np.random.Generator, detail_scale: float = 1.0) -> Shape:
    """A composed shape (random CSG program, :mod:`dg3dlab.data.shapes.composed`) drawn from
    ``seed``; the same as ``make_shape("composed", seed, detail_scale)``."""
    return make_shape(COMPOSED, seed, detail_scale)


def shape_from_program(program: dict, detail_scale: float = 1.0) -> Shape:
    """Rebuild a composed (or plain) shape from its recorded program (``shape.params["program"]``)."""
    s = float(detail_scale)
    if not (math.isfinite(s) and 0.0 < s <= _MAX_DETAIL_SCALE):
        raise ValueError(f"detail_scale must be in (0, {_MAX_DETAIL_SCALE}], got {detail_scale!r}")
    family = PLAIN if program.get("generator") == PLAIN else COMPOSED
    return Shape(family=family, params={"program": program, "detail_scale": s})


def _unknown_family_message(name: str, valid: Sequence[str]) -> str:
    return f"unknown shape family {name!r}; valid families: {', '.join(valid)}"


# ======================================================================================
# registry
# ======================================================================================
_FAMILY_TABLE: dict[str, tuple[Callable[[_Draw], None], Callable[[dict], Callable]]] = {
    "vase": (_draw_vase, _Vase),
    "bolt": (_draw_bolt, _Bolt),
    "gear": (_draw_gear, _Gear),
    "mug": (_draw_mug, _Mug),
    "studded_brick": (_draw_studded_brick, _StuddedBrick),
    "golf_ball": (_draw_golf_ball, _GolfBall),
    "heat_sink": (_draw_heat_sink, _HeatSink),
    "barrel": (_draw_barrel, _Barrel),
    "crate": (_draw_crate, _Crate),
    "wheel": (_draw_wheel, _Wheel),
    COMPOSED: (_draw_composed, _Composed),
    PLAIN: (_draw_plain, _Composed),
}
assert tuple(_FAMILY_TABLE) == GENERATORS
