"""Composed shapes: seeded random CSG programs beside the ten families.

A program is drawn in three steps, every choice from one ``np.random.Generator``:

1. an **archetype** body (probabilities in ``ARCHETYPE_WEIGHTS``): ``machined`` (a block, disc,
   hex prism, cone or extruded polygon with bosses, bores, pockets, slots, steps, flanges or
   lugs), ``turned`` (a random smooth profile of revolution, hollowed, with handles, knobs,
   feet), ``organic`` (ellipsoids and capsules in a smooth union: creatures, pebbles, stacks,
   mushrooms), ``assembly`` (tables, chairs, frames, wheels, arches: thin parts and holes
   through) or ``zeroverse`` (2-5 random primitives, randomly rotated, under union, smooth
   union, difference and intersection). Mirror symmetry is drawn with probability 0.6 where a
   body is not symmetric by construction; a quarter of the bodies turn about y.
2. 1-3 **detail** operators at the families' 2-5 % scale (:mod:`._details`): ring or line
   grooves and ribs, flutes, studs, blind holes, an engraved inscription, bumps or dimples.
3. **normalisation and checks** on grids: the body is centred and scaled so that its longest
   side is ``TARGET_SIDE`` (with every detail at ``detail_scale = 2``, so all scales fit in
   ``[-0.45, 0.45]^3``); a program is redrawn (from the same Generator) when it is empty,
   leaves the drawing window, would be scaled outside ``SCALE_RANGE``, has its base body in
   pieces, no part thicker than ``2 * MIN_CORE`` or much of it thinner than ~0.03, or when,
   details included, it is more than one piece ("dust") or holds a closed void at a 96^3
   grid. The reasons of the rejected attempts are recorded.

The program is plain JSON (``{"generator", "version", "archetype", "attempt", "rejected",
"tree"}``); :func:`dg3dlab.data.shapes.shape_from_program` rebuilds the shape from it alone.

**Plain** programs (:func:`plain_program`, generator ``"plain"``) are the same bodies with no
detail operator, and a ``primitive`` archetype beside them: one solid (a sphere, ellipsoid,
box, round box, cylinder, cone, capsule, torus, hex prism, extrusion, solid of revolution or
random convex polyhedron) of random proportions and orientation, sometimes two overlapping.
Their fine shape is as smooth as their base body, so a model trained on them sees inputs whose
right answer is to sharpen what is there and add nothing.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from dg3dlab.data import sdf_ops as ops
from dg3dlab.data.shapes._archetypes import build_machined, build_primitive, build_turned, build_zeroverse
from dg3dlab.data.shapes._assemblies import build_assembly, build_organic
from dg3dlab.data.shapes._csg import compile_tree, tree_ops
from dg3dlab.data.shapes._details import add_details
from dg3dlab.data.shapes._nodes import _Gen, move
from dg3dlab.geometry.grid import evaluate_grid_narrow_band

__all__ = ["ARCHETYPES", "ARCHETYPE_WEIGHTS", "PLAIN_ARCHETYPES", "PLAIN_ARCHETYPE_WEIGHTS", "PROGRAM_VERSION",
           "composed_program", "plain_program", "program_ops"]

PROGRAM_VERSION = 1
ARCHETYPES = ("machined", "turned", "organic", "assembly", "zeroverse")
ARCHETYPE_WEIGHTS = (0.24, 0.2, 0.2, 0.2, 0.16)
PLAIN_ARCHETYPES = ("primitive", "zeroverse", "organic", "turned", "machined")
PLAIN_ARCHETYPE_WEIGHTS = (0.45, 0.2, 0.15, 0.12, 0.08)
DETAIL_COUNT_WEIGHTS = (0.3, 0.45, 0.25)     # 1, 2 or 3 detail operators
YAW_PROBABILITY = 0.25
TARGET_SIDE = 0.86                           # longest side after normalisation (scene units)
SCALE_RANGE = (0.7, 1.6)                     # accepted normalisation factors (keeps details at scale)
PLAIN_SCALE_RANGE = (0.25, 4.0)              # ... of a plain program, which has no detail to keep
MAX_ATTEMPTS = 40
MIN_CORE = 0.03         # some part must hold a ball of this radius (survives sparse-view blur)
THIN_CORE = 0.012       # structural parts must hold a ball of about this radius ...
THIN_FRACTION = 0.05    # ... everywhere but this share of the volume
MIN_VOLUME = 0.006
CHECK_RESOLUTION = 96   # grid of the final one-piece check over [-0.46, 0.46]^3

_BUILDERS = {"machined": build_machined, "turned": build_turned, "organic": build_organic,
             "assembly": build_assembly, "zeroverse": build_zeroverse, "primitive": build_primitive}


def composed_program(seed: int | np.random.Generator, max_attempts: int = MAX_ATTEMPTS) -> dict:
    """Draw one composed program (a JSON-able dict) from ``seed`` (an int or a Generator,
    which is advanced); rejected attempts are redrawn from the same Generator."""
    return _draw_program(seed, "composed", ARCHETYPES, ARCHETYPE_WEIGHTS, True, SCALE_RANGE, max_attempts)


def plain_program(seed: int | np.random.Generator, max_attempts: int = MAX_ATTEMPTS) -> dict:
    """Draw one plain program: a body of :data:`PLAIN_ARCHETYPES` with no detail operator (the
    same checks and normalisation as :func:`composed_program`)."""
    return _draw_program(seed, "plain", PLAIN_ARCHETYPES, PLAIN_ARCHETYPE_WEIGHTS, False, PLAIN_SCALE_RANGE,
                         max_attempts)


def _draw_program(seed, generator: str, archetypes: tuple[str, ...], weights: tuple[float, ...],
                  details: bool, scale_range: tuple[float, float], max_attempts: int) -> dict:
    g = _Gen(np.random.default_rng(seed))
    rejected: list[str] = []
    for attempt in range(max_attempts):
        archetype = g.choice(archetypes, weights)
        body, style = _BUILDERS[archetype](g)
        if details:
            body = add_details(g, body, style, 1 + int(g.rng.choice(3, p=DETAIL_COUNT_WEIGHTS)))
        tree = body.tree
        if g.chance(YAW_PROBABILITY):
            tree = move(tree, rot=(0.0, g.angle(), 0.0))
        tree, reason = normalise_and_check(tree, scale_range)
        if reason is None:
            return {"generator": generator, "version": PROGRAM_VERSION, "archetype": archetype,
                    "attempt": attempt, "rejected": rejected, "tree": tree}
        rejected.append(f"{archetype}: {reason}")
    raise RuntimeError(f"no acceptable {generator} program in {max_attempts} attempts: {rejected}")


def program_ops(program: dict) -> set[str]:
    """Every op of a program's tree (details as ``detail:<kind>``) and ``archetype:<name>``."""
    return tree_ops(program["tree"]) | {f"archetype:{program['archetype']}"}


# ---------------------------------------------------------------------------- checks
def _grid(resolution: int, bound: float) -> tuple[tuple[np.ndarray, ...], float]:
    axis = np.linspace(-bound, bound, resolution, dtype=np.float32)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    return (x.ravel(), y.ravel(), z.ravel()), float(axis[1] - axis[0])


def _values(tree: dict, resolution: int, bound: float, fine: bool = True, detail_scale: float = 1.0):
    pts, h = _grid(resolution, bound)
    f = compile_tree(tree, detail_scale)
    out = np.concatenate([f(tuple(c[s:s + 65536] for c in pts), fine) for s in range(0, len(pts[0]), 65536)])
    return out.reshape((resolution,) * 3), h


def _frame(tree: dict, scale_range: tuple[float, float] = SCALE_RANGE) -> tuple[dict | None, str | None]:
    """Centre and scale ``tree`` (details at scale 2) so its longest side is ``TARGET_SIDE``
    (a factor outside ``scale_range`` rejects it)."""
    f, h = _values(tree, 40, 0.6, detail_scale=2.0)
    if not (f < 0).any():
        return None, "empty"
    shell = np.concatenate([a.ravel() for a in (f[[0, -1]], f[:, [0, -1]], f[:, :, [0, -1]])])
    if (shell <= 0.5 * h).any():
        return None, "leaves the window"
    idx = np.argwhere(f <= 0.87 * h) * h - 0.6          # cells that may hold surface
    lo, hi = idx.min(0) - 0.5 * h, idx.max(0) + 0.5 * h
    scale = TARGET_SIDE / float((hi - lo).max())
    if not scale_range[0] <= scale <= scale_range[1]:
        return None, f"scale {scale:.2f} out of range"
    centre = [float(-0.5 * (a + b)) for a, b in zip(lo, hi)]
    return {"op": "scale", "s": float(scale), "child": move(tree, centre)}, None


def _components(inside: np.ndarray) -> np.ndarray:
    labels, n = ndimage.label(inside, structure=np.ones((3, 3, 3)))
    return np.bincount(labels.ravel())[1:] if n else np.zeros(0, int)


def structure_problem(tree: dict, resolution: int = 56, bound: float = 0.46) -> str | None:
    """Why a normalised tree's base body (details dropped) is unfit, or ``None``: too small,
    in pieces, without a thick part, or with too much of it too thin to mesh."""
    fc, h = _values(tree, resolution, bound, fine=False)
    inside = fc < 0
    if inside.sum() * h ** 3 < MIN_VOLUME:
        return "too small"
    if (_components(inside) >= 4).sum() != 1:
        return "disconnected"
    if fc.min() > -MIN_CORE:
        return "no thick part"
    core = fc < -THIN_CORE
    thick = ndimage.distance_transform_edt(~core) * h <= THIN_CORE + 0.87 * h
    if (inside & ~thick).sum() > THIN_FRACTION * inside.sum():
        return "too thin"
    return None


def surface_problem(tree: dict, resolution: int = CHECK_RESOLUTION, bound: float = 0.46) -> str | None:
    """Why a normalised tree (details included) would not mesh into one closed surface at
    about the pairs' resolution, or ``None``: more than one piece ("dust", 6-connected
    inside cells) or a closed void inside. Exact values near the surface only
    (:func:`evaluate_grid_narrow_band`)."""
    f = compile_tree(tree)
    values, _ = evaluate_grid_narrow_band(lambda q: f(ops.split_points(q), True), resolution, bound)
    inside = values < 0
    if ndimage.label(inside)[1] != 1:
        return "dust"
    if ndimage.label(~inside, structure=np.ones((3, 3, 3)))[1] != 1:
        return "internal void"
    return None


def normalise_and_check(tree: dict, scale_range: tuple[float, float] = SCALE_RANGE) -> tuple[dict, str | None]:
    """The normalised tree and ``None``, or the tree as given and the reason to redraw it."""
    framed, reason = _frame(tree, scale_range)
    if framed is None:
        return tree, reason
    reason = structure_problem(framed) or surface_problem(framed)
    return (framed, None) if reason is None else (tree, reason)


class _Composed:
    """The SDF model of a composed shape from its ``Shape.params``."""

    def __init__(self, params: dict):
        self.field = compile_tree(params["program"]["tree"], float(params["detail_scale"]))

    def __call__(self, p, fine: bool) -> np.ndarray:
        return self.field(p, fine)


def _draw_composed(d) -> None:
    """Family-table draw function: records the program drawn from the recording wrapper's
    Generator."""
    d.params["program"] = composed_program(d.rng)


def _draw_plain(d) -> None:
    """Family-table draw function of the plain generator (:func:`plain_program`)."""
    d.params["program"] = plain_program(d.rng)

