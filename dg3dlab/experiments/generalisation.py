"""How far the models carry beyond the ten families (``dg3dlab eval-shapes``): coarse input,
VAE(clean shape) and refined shape against the clean shape, per shape, for any set of shapes.

A **case** is a clean shape and its coarse partner in the unit box, with the prompt image the
refiner reads:

- a *pair set* (a folder made by ``dg3dlab pairs``): the stored fine and coarse meshes and the
  pair's own prompt (the clean shape's front view), as ``dg3dlab eval-flow`` measures them;
- a *mesh set* (:func:`simple_shapes`, the out-of-family meshes of
  :mod:`~dg3dlab.experiments.out_of_family`, or mesh files): each mesh normalised to the unit box
  and degraded with the default degradation (``sparse_view``, seed 0); the prompt is rendered from
  the coarse input, exactly as ``dg3dlab refine IN -o OUT`` does it without ``--image``.

Every case is measured three ways against the clean shape (Chamfer-L1 and F@0.01, the
conventions of :mod:`dg3dlab.metrics`):

- ``coarse``: the degraded input itself;
- ``vae_clean``: the VAE's reconstruction of the *clean* shape, along the refine path (the same
  surface sampling, encoding, decoder resolution and band) — the best the decoder can draw, so the
  ceiling of any refinement in its latent space;
- ``refined``: the caller's refinement of the coarse input (``dg3dlab eval-shapes``:
  :func:`~dg3dlab.pipeline.refine_mesh` with the default settings, and its out-of-distribution
  check).

:func:`evaluate_cases` caches each row as soon as it is made (a rerun resumes); :func:`summarise`
gives a set's figures with bootstrap intervals over shapes
(:func:`dg3dlab.viz.preview.save_shape_sheet` draws the picture sheets).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np
import trimesh

from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.core.checkpoint import weights_digest
from dg3dlab.core.errors import Dg3dError
from dg3dlab.data.degrade import DEFAULT_DEGRADATION, degrade
from dg3dlab.data.pairs import PairDataset
from dg3dlab.data.shapes import COMPOSED, FAMILIES
from dg3dlab.experiments.out_of_family import _box, _cyl, _sdf_mesh, _sphere
from dg3dlab.experiments.stats import Interval, ratio_of_means
from dg3dlab.geometry.grid import EmptySurfaceError
from dg3dlab.geometry.io import normalize_mesh
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.metrics import DEFAULT_METRIC_POINTS, Reference, metric_row
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.sampling import encode_samples
from dg3dlab.vae.autoencoding import decode_mesh
from dg3dlab.vae.model import VecSetVAE

FAMILIES_AND_COMPOSED = FAMILIES + (COMPOSED,)
HURT_RATIO = 1.2      # a refinement worse than this × the coarse input's CD-L1 "hurts"
MEASURES = ("coarse", "vae_clean", "refined")
ROW_VERSION = 2       # bump when a row's contents change: cached rows of another version are redone
                      # (2: the refined mesh measured in the input's frame, not re-normalised)

#: The refinement measured: a coarse mesh (in the clean shape's frame) and its prompt (None:
#: render one from the input) → (the refined mesh in that same frame — ``RefineResult.refined``,
#: not ``refined_unit``, which is re-normalised to the coarse input's own box and so off by as much
#: as the degradation moved the box — and its OOD check or None); raises EmptySurfaceError when
#: the refined field has no surface. ``dg3dlab eval-shapes`` passes ``dg3dlab refine``'s path.
Refine = Callable[[trimesh.Trimesh, "np.ndarray | None"], tuple[trimesh.Trimesh, object]]


def simple_shapes() -> dict[str, Callable[[], trimesh.Trimesh]]:
    """name → a builder of one of the 12 simple shapes a new user tries first (in its own frame):
    sphere, cube, cylinder, cone, capsule, torus, ellipsoid, annulus, octahedron, tetrahedron, two
    overlapping spheres, a box with a cylinder through it."""
    def polyhedron(vertices):
        return trimesh.convex.convex_hull(np.asarray(vertices, float))

    return {
        "sphere": lambda: trimesh.creation.icosphere(subdivisions=4, radius=0.5),
        "cube": lambda: trimesh.creation.box((0.8, 0.8, 0.8)),
        "cylinder": lambda: trimesh.creation.cylinder(radius=0.3, height=0.8, sections=96),
        "cone": lambda: trimesh.creation.cone(radius=0.4, height=0.7, sections=96),
        "capsule": lambda: trimesh.creation.capsule(height=0.5, radius=0.25, count=(48, 48)),
        "torus": lambda: trimesh.creation.torus(0.3, 0.12, major_sections=96, minor_sections=48),
        "ellipsoid": lambda: trimesh.creation.icosphere(4, 0.5).apply_scale((1.0, 0.6, 0.4)),
        "annulus": lambda: trimesh.creation.annulus(r_min=0.22, r_max=0.4, height=0.3, sections=96),
        "octahedron": lambda: polyhedron(np.vstack([np.eye(3), -np.eye(3)]) * 0.5),
        "tetrahedron": lambda: polyhedron([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]),
        "overlapping_spheres": lambda: _sdf_mesh(
            lambda p: np.minimum(_sphere(p, (-0.12, 0, 0), 0.25), _sphere(p, (0.15, 0.05, 0), 0.2))),
        "box_and_cylinder": lambda: _sdf_mesh(
            lambda p: np.minimum(_box(p, (0.3, 0.15, 0.2)), _cyl(p, 2, 0.1, 0.4))),
    }


@dataclass
class Case:
    """One evaluated shape: clean and coarse meshes in the unit box, the prompt (None: rendered
    from the coarse input), its group (a family, ``"composed"``, or the set's name) and, when the
    coarse input could not be made, why (``error``; both meshes then None)."""

    name: str
    group: str
    fine: trimesh.Trimesh | None
    coarse: trimesh.Trimesh | None
    image: np.ndarray | None = None
    error: str | None = None


def pair_cases(root: str | Path, split: str | None = None) -> Iterator[Case]:
    """The pairs of folder ``root`` (one ``split``, or None: every pair the folder holds), each
    with its stored coarse mesh and its own prompt image."""
    pairs = PairDataset(root, split)
    for i in range(len(pairs)):
        p = pairs[i]
        yield Case(f"{p.family}-{p.index:05d}", p.family, p.fine_mesh, p.coarse_mesh, p.image)


def mesh_cases(builders: dict[str, Callable[[], trimesh.Trimesh]], group: str,
               degradation: str = DEFAULT_DEGRADATION, seed: int = 0) -> Iterator[Case]:
    """Each built mesh normalised to the unit box and degraded (``degradation``, ``seed``) into
    its coarse input; a mesh the degradation cannot handle becomes a case with ``error`` set."""
    for name, build in builders.items():
        fine, _ = normalize_mesh(build())
        try:
            coarse = degrade(degradation, fine, seed=seed)
        except (Dg3dError, EmptySurfaceError) as exc:
            yield Case(name, group, None, None, error=str(exc))
            continue
        yield Case(name, group, fine, coarse)


def vae_reconstruction(vae: VecSetVAE, mesh: trimesh.Trimesh,
                       settings: RefineSettings = RefineSettings()) -> trimesh.Trimesh | None:
    """VAE(mesh) along the refine path: ``settings.n_points`` surface samples (seed
    ``settings.seed``), encoded with FPS query points, decoded at ``settings.resolution`` (None:
    an empty decode)."""
    surface = sample_surface(mesh, settings.n_points, seed=settings.seed)
    enc = encode_samples(vae, surface.points, surface.normals, settings)
    try:
        return decode_mesh(vae, enc.z, settings.resolution, enc.query_points, settings.narrow_band)
    except EmptySurfaceError:
        return None


def measure_case(case: Case, vae: VecSetVAE, refine: Refine, settings: RefineSettings,
                 n_points: int = DEFAULT_METRIC_POINTS, seed: int = 0) -> tuple[dict, dict]:
    """One case → (its row, its meshes). The row holds, for each of :data:`MEASURES`, CD-L1 and
    F@0.01 against the clean shape (``n_points`` samples, ``seed``), the ratios to the coarse
    input, whether refinement hurts (> :data:`HURT_RATIO` ×) and the OOD check; the meshes are
    coarse / vae_clean / refined / clean (None for an empty decode)."""
    row = {"name": case.name, "group": case.group, "version": ROW_VERSION}
    if case.error is not None:
        return {**row, "error": case.error}, {}
    ref = Reference.of(case.fine, n_points, seed=seed)
    try:
        refined, ood = refine(case.coarse, case.image)
    except EmptySurfaceError:
        refined, ood = None, None
    meshes = {"coarse": case.coarse, "vae_clean": vae_reconstruction(vae, case.fine, settings),
              "refined": refined, "clean": case.fine}
    for key in MEASURES:
        m = metric_row(meshes[key], ref)
        row[key] = {"chamfer_l1": m["chamfer_l1"], "fscore": m["fscore"], "empty": meshes[key] is None}
    cd = {k: row[k]["chamfer_l1"] for k in MEASURES}
    row["ratio"] = cd["refined"] / max(cd["coarse"], 1e-12)
    row["vae_ratio"] = cd["vae_clean"] / max(cd["coarse"], 1e-12)
    row["hurt"] = bool(row["ratio"] > HURT_RATIO)
    row["ood"] = None if ood is None else ood.as_json()
    row["prompt"] = "clean shape" if case.image is not None else "rendered from the input"
    return row, meshes


def evaluate_cases(cases: Iterable[Case], vae: VecSetVAE, refine: Refine, folder: str | Path,
                   refine_key: dict, settings: RefineSettings = RefineSettings(),
                   n_points: int = DEFAULT_METRIC_POINTS,
                   on_meshes: Callable[[str, dict], None] | None = None,
                   progress: bool = True) -> list[dict]:
    """Measure every case (:func:`measure_case`) → the rows, in order. ``folder/rows.json`` holds
    the rows made so far, keyed by the VAE's digest, ``refine_key`` (what identifies ``refine``:
    the refiner's digest, its calibration) and the settings, and is rewritten atomically after
    each case, so a rerun skips what it holds. ``on_meshes(name, meshes)`` sees each new case's
    meshes (e.g. to render the picture sheet's panels) before they are dropped."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    key = {"vae": weights_digest(vae)[:16], **refine_key, "settings": asdict(settings),
           "n_points": n_points, "version": ROW_VERSION}
    path = folder / "rows.json"
    held = {}
    if path.is_file():
        stored = json.loads(path.read_text())
        if stored.get("key") == key:
            held = {r["name"]: r for r in stored["rows"]}
    cases = list(cases)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=len(cases), desc=f"eval-shapes {folder.name}", unit="shape")
    rows = []
    for case in cases:
        if case.name not in held:
            t0 = time.perf_counter()
            row, meshes = measure_case(case, vae, refine, settings, n_points)
            row["seconds"] = round(time.perf_counter() - t0, 2)
            if on_meshes is not None and meshes:
                on_meshes(case.name, meshes)
            held[case.name] = row
            atomic_write_text(path, json.dumps({"key": key, "rows": list(held.values())}, indent=1))
        rows.append(held[case.name])
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return rows


@dataclass
class SetSummary:
    """A set's figures: shapes measured and failed, mean CD-L1 of each measure, the refined and
    VAE(clean) CD-L1 as ratios of means to the coarse input's (bootstrap 95 % intervals over
    shapes), the shares of shapes refinement improves (ratio ≤ 1) and hurts (> 1.2×), the share whose
    VAE(clean) is no further than the coarse input, the worst ratio, and the OOD warnings."""

    name: str
    n: int
    failed: int
    cd: dict
    refined_ratio: Interval
    vae_ratio: Interval
    improved: float
    hurt: float
    vae_within_coarse: float
    worst: tuple[str, float]
    warned: int
    warned_hurt: int
    n_hurt: int

    def as_json(self) -> dict:
        """The summary as a JSON-ready dict."""
        d = asdict(self)
        for k in ("refined_ratio", "vae_ratio"):
            d[k] = asdict(getattr(self, k))
        return d


def summarise(name: str, rows: list[dict]) -> SetSummary:
    """The :class:`SetSummary` of a set's rows (rows with an error are counted, not measured)."""
    ok = [r for r in rows if "error" not in r]
    if not ok:
        raise ValueError(f"{name}: no shape could be measured")
    cd = {k: np.array([r[k]["chamfer_l1"] for r in ok]) for k in MEASURES}
    ratio = cd["refined"] / cd["coarse"]
    worst = int(np.argmax(ratio))
    warned = [r for r in ok if r["ood"] and r["ood"].get("out_of_distribution")]
    return SetSummary(
        name=name, n=len(ok), failed=len(rows) - len(ok),
        cd={k: float(v.mean()) for k, v in cd.items()},
        refined_ratio=ratio_of_means(cd["refined"], cd["coarse"]),
        vae_ratio=ratio_of_means(cd["vae_clean"], cd["coarse"]),
        improved=float(np.mean(ratio <= 1.0)), hurt=float(np.mean(ratio > HURT_RATIO)),
        vae_within_coarse=float(np.mean(cd["vae_clean"] <= cd["coarse"])),
        worst=(ok[worst]["name"], float(ratio[worst])),
        warned=len(warned), warned_hurt=sum(r["hurt"] for r in warned),
        n_hurt=sum(r["hurt"] for r in ok))


def rows_table(rows: list[dict]) -> str:
    """A markdown table of a set's rows: CD-L1 and F@0.01 of each measure, the ratio, the OOD
    warning."""
    lines = ["| shape | coarse CD-L1 | VAE(clean) CD-L1 | refined CD-L1 | refined / coarse | "
             "coarse F@0.01 | VAE(clean) F | refined F | OOD warning |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['name']} | — | — | — | — | — | — | — | not measured: {r['error']} |")
            continue
        warn = r["ood"] and r["ood"].get("out_of_distribution")
        lines.append(
            f"| {r['name']} | {r['coarse']['chamfer_l1']:.4f} | {r['vae_clean']['chamfer_l1']:.4f} | "
            f"{r['refined']['chamfer_l1']:.4f} | {'**' if r['hurt'] else ''}{r['ratio']:.2f}×"
            f"{'**' if r['hurt'] else ''} | {r['coarse']['fscore']:.3f} | {r['vae_clean']['fscore']:.3f} | "
            f"{r['refined']['fscore']:.3f} | {'yes' if warn else 'no'} |")
    return "\n".join(lines)


def summary_table(summaries: list[SetSummary]) -> str:
    """A markdown table with one line per set."""
    lines = ["| set | shapes | coarse CD-L1 | VAE(clean) | refined | refined / coarse (95 % CI) | "
             "VAE(clean) / coarse | improved | hurt > 1.2× | worst | VAE(clean) ≤ coarse | "
             "hurt ones warned |",
             "|---|---:|---:|---:|---:|---|---|---:|---:|---|---:|---:|"]
    for s in summaries:
        failed = f" (+{s.failed} not measured)" if s.failed else ""
        lines.append(
            f"| {s.name} | {s.n}{failed} | {s.cd['coarse']:.4f} | {s.cd['vae_clean']:.4f} | "
            f"{s.cd['refined']:.4f} | {s.refined_ratio.format(3)} | {s.vae_ratio.format(3)} | "
            f"{s.improved:.0%} | {s.hurt:.0%} | {s.worst[0]} {s.worst[1]:.2f}× | "
            f"{s.vae_within_coarse:.0%} | {s.warned_hurt}/{s.n_hurt} |")
    return "\n".join(lines)


# ------------------------------------------------------------------ the sets

#: The named sets of ``dg3dlab eval-shapes`` → what each holds.
NAMED_SETS = {
    "heldout": "the 86 held-out pairs of the ten families (classroom pairs, seed 0, first 800)",
    "test": "the untouched in-family test split (40 classroom pairs, seed 7919)",
    "composed-test": "an untouched split of 40 composed shapes (classroom pairs, seed 7919, "
                     "composed share 1)",
    "simple": "12 simple shapes (simple_shapes), degraded with sparse_view",
    "out-of-family": "the 18 out-of-family meshes (experiments.out_of_family), degraded with "
                     "sparse_view",
}
COMPOSED_TEST = {"n": 40, "seed": 7919}
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")


def resolve_set(spec: str, workers: int = 1, quiet: bool = False,
                runs: str | Path | None = None) -> tuple[str, Callable[[], Iterator[Case]]]:
    """A set named on the command line → (its name, a function yielding its cases). ``spec`` is
    one of :data:`NAMED_SETS` (pair folders made under ``runs`` — default ``runs/`` — when
    missing), a pair folder (its held-out split when it has one, else all its pairs), a folder of
    mesh files, or one mesh file. A :class:`~dg3dlab.core.errors.DataError` when it is none."""
    from dataclasses import replace

    from dg3dlab.core.errors import DataError
    from dg3dlab.data.config import pair_preset
    from dg3dlab.data.pairs import read_pair_manifest
    from dg3dlab.data.resolve import RUNS, pair_folder
    from dg3dlab.experiments.out_of_family import out_of_family_builders
    from dg3dlab.geometry.io import load_mesh

    runs = Path(runs) if runs is not None else RUNS
    if spec == "heldout":
        return spec, lambda: pair_cases(
            pair_folder("classroom", 800, 0, workers=workers, quiet=quiet, only_split="heldout"),
            "heldout")
    if spec == "test":
        root = runs / "pairs-classroom-test-s7919"
        return spec, lambda: pair_cases(_pairs(root, 40, 7919, pair_preset("classroom"), workers, quiet))
    if spec == "composed-test":
        root = runs / f"pairs-composed-test-s{COMPOSED_TEST['seed']}"
        config = replace(pair_preset("classroom"), composed_share=1.0)
        return spec, lambda: pair_cases(_pairs(root, COMPOSED_TEST["n"], COMPOSED_TEST["seed"],
                                               config, workers, quiet))
    if spec == "simple":
        return spec, lambda: mesh_cases(simple_shapes(), "simple")
    if spec == "out-of-family":
        return spec, lambda: mesh_cases(out_of_family_builders(), "out-of-family")
    path = Path(spec)
    if (path / "manifest.json").is_file():
        manifest = read_pair_manifest(path)
        split = "heldout" if manifest["split"]["heldout"] and manifest.get("only_split") != "train" else None
        return path.name, lambda: pair_cases(path, split)
    files = (sorted(p for p in path.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
             if path.is_dir() else [path] if path.is_file() else [])
    if not files:
        raise DataError(f"{spec}: not a set — name one of {', '.join(NAMED_SETS)}, a pair folder, "
                        f"a folder of meshes ({', '.join(MESH_SUFFIXES)}) or a mesh file")
    group = path.name if path.is_dir() else path.stem
    return group, lambda: mesh_cases({p.stem: (lambda p=p: load_mesh(p)) for p in files}, group)


def _pairs(root: Path, n: int, seed: int, config, workers: int, quiet: bool) -> Path:
    """``root`` holding pairs 0..n-1 of (seed, config): reused when it does, else made."""
    from dg3dlab.data.pairs import generate_pairs, read_pair_manifest

    if (root / "manifest.json").is_file():
        held = read_pair_manifest(root)
        if held["n"] >= n and held.get("config_digest") == config.digest():
            return root
    generate_pairs(root, n, seed=seed, config=config, workers=workers, progress=not quiet)
    return root


def side_by_side(runs: dict[str, dict]) -> str:
    """A markdown table of several ``eval-shapes`` runs (label → the ``sets`` of its
    ``summary.json``), one line per set they share: the VAE(clean) and refined ratios to the coarse
    input (with intervals), the shares improved and hurt, each run beside the others."""
    labels = list(runs)
    shared = [name for name in runs[labels[0]] if all(name in r for r in runs.values())]

    def ratio(s, key):
        r = s[key]
        return f"{r['estimate']:.2f} [{r['low']:.2f}, {r['high']:.2f}]"

    head = " | ".join(f"{what}: {label}" for what in ("VAE(clean) / coarse", "refined / coarse",
                                                      "improved", "hurt > 1.2×") for label in labels)
    lines = [f"| set | shapes | coarse CD-L1 | {head} |",
             "|---|---:|---:|" + "---|" * (4 * len(labels))]
    for name in shared:
        first = runs[labels[0]][name]
        cells = ([ratio(runs[lb][name], "vae_ratio") for lb in labels]
                 + [ratio(runs[lb][name], "refined_ratio") for lb in labels]
                 + [f"{runs[lb][name]['improved']:.0%}" for lb in labels]
                 + [f"{runs[lb][name]['hurt']:.0%}" for lb in labels])
        lines.append(f"| {name} | {first['n']} | {first['cd']['coarse']:.4f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
