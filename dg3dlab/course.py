"""Checks for the notebooks' "Try it" prompts: ``check_<notebook>_<name>(answer, …)`` returns a
:class:`CheckResult` that prints as one line, "✓ 03.3 OT cost: exponent 2.1 is in [1.5, 3.5]" or
"✗ 03.3 OT cost: expected a dict {M: seconds} with at least 3 sizes, got None".

A check computes its reference independently of the answer — it reruns the quantity with the library on
the notebook's own inputs (passed after the answer), or tests against a closed form or a known bound —
accepts any correct answer within a tolerance, and refuses None, a wrong type, shape or value with a
one-line reason. It never raises: an error while checking is a failing result saying what went wrong.
Worked answers for instructors live apart from the notebooks, in ``notebooks/solutions/``.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy import stats

from dg3dlab.core.errors import Dg3dError
from dg3dlab.data.degrade import SPARSE_VIEWS, degrade
from dg3dlab.geometry.grid import DEFAULT_NARROW_BAND, EmptySurfaceError
from dg3dlab.geometry.io import load_mesh
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.metrics import compare_meshes, point_metrics
from dg3dlab.refiner.matching import match_tokens
from dg3dlab.refiner.sampling import sample_latents
from dg3dlab.refiner.toy import ToyConfig, sample_pairs, train_toy
from dg3dlab.vae.autoencoding import decode_mesh

@dataclass(frozen=True)
class CheckResult:
    """The verdict of one check: ``passed``, a one-line ``message`` and the ``prompt`` it is about
    ("03.3 OT cost"). Prints as "✓ prompt: message" or "✗ prompt: message"; true when passed."""

    passed: bool
    message: str
    prompt: str = ""

    def __str__(self) -> str:
        return f"{'✓' if self.passed else '✗'} {self.prompt}: {self.message}"

    def __bool__(self) -> bool:
        return bool(self.passed)


class _Refused(Exception):
    """An answer a check refuses; the exception's text is the one-line message."""


def _need(ok, message: str) -> None:
    """Refuse with ``message`` unless ``ok``."""
    if not ok:
        raise _Refused(message)


def _check(prompt: str):
    """A check body (answer, …) → success message; a refusal or any error becomes a failing result."""
    def wrap(body):
        @functools.wraps(body)
        def check(answer=None, *args, **kwargs) -> CheckResult:
            try:
                passed, message = True, body(answer, *args, **kwargs)
            except _Refused as exc:
                passed, message = False, str(exc)
            except Exception as exc:   # a check reports, it never raises
                passed, message = False, f"the check could not run on these inputs ({type(exc).__name__}: {exc})"
            return CheckResult(passed, " ".join(str(message).split()), prompt)
        return check
    return wrap


def _shown(x) -> str:
    text = repr(x)
    return "None" if x is None else f"{type(x).__name__} {text if len(text) <= 50 else text[:47] + '…'}"


def _number(x, expected: str, lo: float = -math.inf, hi: float = math.inf, integer: bool = False) -> float:
    """A plain number in [lo, hi], else a refusal saying what was expected and what came."""
    try:
        arr = None if x is None or isinstance(x, (bool, str, bytes, Mapping)) else np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != ():
        raise _Refused(f"expected {expected}, got {_shown(x) if arr is None else f'an array of shape {arr.shape}'}")
    v = float(arr)
    _need(not integer or not math.isfinite(v) or v == round(v), f"expected {expected}, got {v:g} (not a whole number)")
    _need(math.isfinite(v) and lo <= v <= hi, f"expected {expected}, got {v:g}")
    return v


def _table(answer, expected: str, keys: tuple[str, ...] | None = None, min_items: int = 1,
           lo: float = 0.0, key_range: tuple[int, int] = (1, 10**6)) -> dict:
    """A dict answer → {key: float ≥ lo}: the named ``keys``, or whole-number keys in ``key_range``."""
    _need(isinstance(answer, Mapping) and answer, f"expected {expected}, got {_shown(answer)}")
    if keys is not None:
        _need(all(k in answer for k in keys), f"expected {expected}; missing {[k for k in keys if k not in answer]}")
        return {k: _number(answer[k], f"a number ≥ {lo:g} for {k!r}", lo) for k in keys}
    out = {}
    for k, v in answer.items():
        key = int(_number(k, f"{expected} (keys: whole numbers from {key_range[0]} to {key_range[1]})",
                          *key_range, integer=True))
        out[key] = _number(v, f"a number ≥ {lo:g} for key {key}", lo)
    _need(len(out) >= min_items, f"expected {expected}, got only {len(out)} entr{'y' if len(out) == 1 else 'ies'}")
    return dict(sorted(out.items()))


def _close(got: float, want: float, rel: float, atol: float) -> bool:
    return abs(got - want) <= atol + rel * abs(want)


def _flow_inputs(refiner, state, prompt, anchors, needs: str):
    """The notebook's flow inputs as tensors: start state (1, M, C), prompt (1, H, W, 3), anchors."""
    _need(refiner is not None and state is not None,
          f"pass the notebook's refiner and start state ({needs}) so the check can rerun the flow")

    def batch(x, dtype, ndim):   # numpy or torch → a torch tensor with a batch axis
        x = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else x
        x = None if x is None else torch.from_numpy(np.array(x, dtype=dtype))
        return x[None] if x is not None and x.ndim == ndim else x
    return batch(state, np.float32, 2), batch(prompt, np.uint8, 3), batch(anchors, np.float32, 2)


def _final_state(refiner, z0, images, anchors, steps: int, guidance: float = 1.0) -> torch.Tensor:
    return sample_latents(refiner, z0, images, steps, guidance, anchors=anchors).final


@_check("00.2 Euler steps")
def check_00_euler_steps(answer, refiner=None, state=None, prompt=None, anchors=None,
                         guidance: float = 1.0, tolerance: float = 0.05, reference_steps: int = 50):
    """Checks that ``answer`` is the fewest Euler steps K whose final flow state lies within
    ``tolerance`` (5 %) of the ``reference_steps``-step one, relative to how far that flow moved
    (‖z_K − z_50‖ / ‖z_50 − z_0‖), and that no fewer steps do: the flow is rerun from the
    notebook's start state (``state=traj.states[0]``, ``prompt=result.image``,
    ``anchors=result.query_points``, ``guidance=GUIDANCE``)."""
    k = int(_number(answer, f"the fewest Euler steps, a whole number from 1 to {reference_steps}",
                    1, reference_steps, integer=True))
    z0, images, anch = _flow_inputs(refiner, state, prompt, anchors, "refiner=models.refiner, state=traj.states[0]")
    ref = _final_state(refiner, z0, images, anch, reference_steps, guidance)
    scale = max(float((ref - z0).norm()), 1e-12)

    def error(n: int) -> float:
        return float((_final_state(refiner, z0, images, anch, n, guidance) - ref).norm()) / scale

    e = error(k)
    _need(e <= 1.02 * tolerance, f"with {k} step(s) the final state is {e:.1%} of the flow's move away from the "
          f"{reference_steps}-step one, more than {tolerance:.0%}: more steps are needed")
    for n in range(1, k):   # the error need not fall monotonically: every smaller count must miss
        _need((e_n := error(n)) > 0.98 * tolerance, f"{n} step(s) already reach {e_n:.1%} (≤ {tolerance:.0%}): "
              f"fewer than {k} suffice")
    return f"{k} step(s) reach {e:.1%} of the {reference_steps}-step result (≤ {tolerance:.0%}) and no fewer do"


def _degraded_metrics(fine, fine_sdf, seed: int, n_points: int, name: str, **params):
    """compare_meshes of ``degrade(name, fine, …)`` against ``fine`` (exact occupancy from ``fine_sdf``)."""
    _need(fine is not None, "pass the notebook's fine mesh and SDF (fine, fine_sdf, seed=INDEX) to degrade it")
    coarse = degrade(name, fine, fine_sdf, seed=seed, **params)
    inside = None if fine_sdf is None else (lambda q: fine_sdf(q) < 0)
    return compare_meshes(coarse, fine, n_points=n_points, seed=seed, gt_inside=inside)


@_check("01.2 a camera from below")
def check_01_bottom_view(answer, fine=None, fine_sdf=None, seed: int = 0, n_points: int = 20_000):
    """Checks a dict {"without": IoU, "with": IoU} of the sparse-view coarse shape against the fine
    one, with the five default views and with a sixth from below (``views=SPARSE_VIEWS + ((1,
    False),)``): both recomputed with ``degrade`` and ``compare_meshes`` (``seed``, ``n_points``,
    exact occupancy from ``fine_sdf``) within 0.03."""
    table = _table(answer, 'a dict {"without": IoU, "with": IoU} (five views, and six with the bottom one)',
                   keys=("without", "with"))
    want = {name: _degraded_metrics(fine, fine_sdf, seed, n_points, "sparse_view", views=views).iou
            for name, views in (("without", SPARSE_VIEWS), ("with", SPARSE_VIEWS + ((1, False),)))}
    for name, got in table.items():
        _need(_close(got, want[name], 0.0, 0.03), f"IoU {name} the bottom view is {want[name]:.3f} here, not {got:.3g}")
    return (f"IoU {want['without']:.3f} → {want['with']:.3f} with a camera from below "
            f"({want['with'] - want['without']:+.3f}: what only the bottom view sees is carved out)")


@_check("01.3 stronger smoothing")
def check_01_taubin_iterations(answer, fine=None, fine_sdf=None, seed: int = 0, n_points: int = 20_000):
    """Checks that ``answer`` Taubin iterations bring the F@0.01 of ``degrade("taubin", …)`` down to
    the sparse-view degradation's (within 0.02) and that 80 % of them do not yet: the crossing, to
    about 20 %; all three F-scores recomputed with ``compare_meshes``."""
    n = int(_number(answer, "a number of Taubin iterations, a whole number from 1 to 10 000", 1, 10_000, integer=True))
    target = _degraded_metrics(fine, fine_sdf, seed, n_points, "sparse_view").fscore
    f_n = _degraded_metrics(fine, fine_sdf, seed, n_points, "taubin", iterations=n).fscore
    _need(f_n <= target + 0.02, f"after {n} iterations Taubin's F@0.01 is {f_n:.3f}, still above the sparse "
          f"view's {target:.3f}: more are needed")
    fewer = max(1, round(0.8 * n))
    f_fewer = _degraded_metrics(fine, fine_sdf, seed, n_points, "taubin", iterations=fewer).fscore if fewer < n else 1.0
    _need(f_fewer > target - 0.02, f"{fewer} iterations already give F@0.01 {f_fewer:.3f} ≤ {target:.3f}: "
          f"fewer than {n} suffice")
    return f"{n} iterations bring Taubin's F@0.01 to {f_n:.3f} (sparse view {target:.3f}; {fewer} leave {f_fewer:.3f})"


@_check("02.5 resolution vs model error")
def check_02_resolution_curve(answer, model=None, latent=None, anchors=None, reference=None,
                              n_points: int = 20_000, seed: int = 0):
    """Checks a dict {resolution: CD-L1 to the fine mesh} for 3 or more decode resolutions (8–256):
    each value must match a recomputation — ``latent`` decoded at that resolution (narrow band),
    Chamfer-L1 against ``reference`` on ``n_points`` samples as ``compare_meshes`` draws them —
    within 0.0005 + 15 %."""
    table = _table(answer, "a dict {resolution: CD-L1} with at least 3 resolutions", min_items=3, key_range=(8, 256))
    _need(model is not None and latent is not None and reference is not None,
          "pass model, latent=z, anchors and reference=fine so the check can decode")
    ref = sample_surface(reference, n_points, seed=seed + 1)
    for res, got in table.items():
        try:
            mesh = decode_mesh(model, latent, res, anchors, DEFAULT_NARROW_BAND)
        except EmptySurfaceError:
            raise _Refused(f"this latent decodes to no surface at {res}³") from None
        s = sample_surface(mesh, n_points, seed=seed)
        want = point_metrics(s.points, s.normals, ref.points, ref.normals)["chamfer_l1"]
        _need(_close(got, want, 0.15, 0.0005), f"at {res}³ the decode is {want:.4f} from the fine mesh (CD-L1), "
              f"not {got:.4g}")
    (r1, c1), (r2, c2) = list(table.items())[-2:]
    change = c2 / c1 - 1 if c1 > 0 else 0.0
    return (f"CD-L1 matches at {', '.join(f'{r}³' for r in table)}; from {r1}³ to {r2}³ it changes by "
            f"{change:+.1%}"
            + (" — flat: what is left is the VAE's own error" if abs(change) < 0.1 else ""))


@_check("03.3 OT cost")
def check_03_ot_cost(answer, low: float = 1.5, high: float = 3.5):
    """Checks a dict {M: seconds} of ``match_tokens(…, "ot")`` timings for 3 or more sizes spanning
    a factor of 4 or more: the exponent k of a least-squares fit seconds ∝ M^k must lie in
    [``low``, ``high``] — the Hungarian algorithm costs between M² and M³ in practice (O(M³) at worst)."""
    table = _table(answer, "a dict {M: seconds} with at least 3 sizes", min_items=3, lo=1e-9, key_range=(2, 10**5))
    m, s = np.array(list(table), float), np.array(list(table.values()))
    _need(m.max() >= 4 * m.min(), f"the sizes span only ×{m.max() / m.min():.1f}: time M over ×4 or more "
          "(256 … 2048)")
    k = float(np.polyfit(np.log(m), np.log(s), 1)[0])
    _need(low <= k <= high, f"exponent {k:.2f} is outside [{low}, {high}]: time the matching alone "
          "(Match.seconds) at M ≥ 256, where the Hungarian step dominates")
    return f"exponent {k:.2f} is in [{low}, {high}]"


@_check("03.4 sort by x")
def check_03_sort_by_x(answer, fine_points=None, coarse_points=None, n_tokens=None, oversample: int = 4,
                       seed: int = 0):
    """Checks a dict {"x": d, "morton": d}: the mean partner distance ‖X0_fine[i] − X0_coarse[i]‖
    when both FPS query sets are sorted by their x coordinate, and along the Morton curve (strategy
    ``sort``); both recomputed with ``match_tokens`` on the same clouds, within 3 %."""
    table = _table(answer, 'a dict {"x": mean partner distance, "morton": mean partner distance}',
                   keys=("x", "morton"))
    _need(fine_points is not None and coarse_points is not None and n_tokens is not None,
          "pass fine_points=fs.points, coarse_points=cs.points and n_tokens=M so the check can match")
    match = match_tokens(fine_points, coarse_points, int(n_tokens), "sort", oversample=oversample, seed=seed)
    f, c = match.fine_queries, match.coarse_queries
    want = {"x": float(np.linalg.norm(f[np.argsort(f[:, 0])] - c[np.argsort(c[:, 0])], axis=1).mean()),
            "morton": match.mean_distance}
    for name, got in table.items():
        _need(_close(got, want[name], 0.03, 1e-4), f"sorted by {name}, partners are {want[name]:.4f} apart on "
              f"average, not {got:.4g}")
    return (f"sorted by x, partners are {want['x']:.3f} apart on average; along the Morton curve "
            f"{want['morton']:.3f}"
            + (" — one coordinate leaves the other two free" if want["x"] > want["morton"] else ""))


@_check("04.2 shuffled pairs")
def check_04_shuffled_pairs(answer, config: ToyConfig | None = None, steps: int = 20, n_points: int = 600):
    """Checks ``answer`` = the path straightness (``Trajectory.straightness()``, ``steps`` Euler steps
    from ``n_points`` coarse points of ``sample_pairs(…, np.random.default_rng(1))``) of the toy data
    flow trained on shuffled pairs: the toy is retrained with ``config`` (default
    ``ToyConfig(steps=300, shuffle_pairs=True)``) and must agree within 0.05."""
    got = _number(answer, "a path straightness, a number in [0, 1]", 0, 1)
    cfg = ToyConfig(steps=300, shuffle_pairs=True) if config is None else config
    _need(isinstance(cfg, ToyConfig) and cfg.shuffle_pairs,
          f"expected config to be a ToyConfig with shuffle_pairs=True, got {_shown(cfg)}")
    coarse, _ = sample_pairs(n_points, cfg, np.random.default_rng(1))
    want = train_toy("data", cfg).sample(coarse, steps).straightness()
    _need(abs(got - want) <= 0.05, f"the data flow on shuffled pairs ({cfg.steps} training steps) has "
          f"straightness {want:.3f}, not {got:.3g}")
    return (f"straightness {got:.3f} (recomputed {want:.3f}); matched pairs give ≈ 1 — with random "
            "partners the flow learns averaged directions and its paths bend")


@_check("05.3 one step is enough?")
def check_05_step_convergence(answer, refiner=None, state=None, prompt=None, anchors=None,
                              reference_steps: int = 25):
    """Checks a dict {K: ‖z_K − z_25‖ / ‖z_25 − z_0‖} for 2 or more step counts K: the distance of
    the K-step final flow state to the 25-step one, relative to how far that flow moved; each value
    is recomputed with ``sample_latents`` from the notebook's start state (``state=z``, guidance 1,
    no noise) and must agree within 0.01 + 5 %."""
    table = _table(answer, f"a dict {{K: ‖z_K − z_{reference_steps}‖ / ‖z_{reference_steps} − z_0‖}} "
                   "for 2 or more step counts K", min_items=2, key_range=(1, reference_steps))
    z0, images, anch = _flow_inputs(refiner, state, prompt, anchors, "refiner, state=z, prompt, anchors")
    ref = _final_state(refiner, z0, images, anch, reference_steps)
    scale = max(float((ref - z0).norm()), 1e-12)
    for k, got in table.items():
        want = float((_final_state(refiner, z0, images, anch, k) - ref).norm()) / scale
        _need(_close(got, want, 0.05, 0.01), f"for K = {k} the flow gives {want:.3f}, not {got:.3g}")
    shown = ", ".join(f"{k}: {v:.3f}" for k, v in table.items())
    return f"{{{shown}}} match the flow rerun to {reference_steps} steps"


@_check("05.4 a worse prompt")
def check_05_flipped_prompt(answer, refiner=None, state=None, prompt=None, anchors=None):
    """Checks ``answer`` = ‖v(prompt[::-1]) − v(prompt)‖ / ‖v(prompt)‖: how much an upside-down
    prompt changes the velocity at t = 0 over all tokens (guidance 1), recomputed with
    ``refiner.velocity`` from the notebook's start state ``state=z``; within 0.002 + 5 %."""
    got = _number(answer, "a relative change ‖v(flipped) − v(prompt)‖ / ‖v(prompt)‖, a number ≥ 0", 0)
    _need(prompt is not None, "pass the prompt image (prompt) so the check can flip it")
    z0, image, anch = _flow_inputs(refiner, state, prompt, anchors, "refiner, state=z, prompt, anchors")
    with torch.no_grad():
        v, v_flip = (refiner.velocity(z0, torch.zeros(len(z0)), refiner.encode_images(img, anch), z0, 1.0, anch)
                     for img in (image, image.flip(1)))
    want = float((v_flip - v).norm() / v.norm().clamp_min(1e-12))
    _need(_close(got, want, 0.05, 0.002), f"the upside-down prompt changes the velocity by {want:.4f} of its norm, "
          f"not {got:.4g}")
    return f"the upside-down prompt changes the velocity at t = 0 by {want:.1%}" + (
        " — the refiner barely looks at its image" if want < 0.05 else "")


def _per_seed(summary, metric: str, rows) -> tuple[np.ndarray, np.ndarray]:
    """The per-seed values of ``metric`` for the two ``rows`` of an ablation summary (dict or file)."""
    if not isinstance(summary, Mapping):
        where = ("pass summary= the ablation.json of a committed results/ablation-* folder (notebook 06 "
                 "names it) or of your own `dg3dlab ablate` run")
        _need(summary is not None, f"no ablation summary given; {where}")
        path = Path(summary)
        _need(path.is_file(), f"no ablation summary at {path}; {where}")
        summary = json.loads(path.read_text())
    by_name = {r["name"]: r for r in summary["rows"]}
    _need(len(rows) == 2 and all(r in by_name for r in rows), f"rows must name two rows of the summary, got {rows}")
    a, b = (np.asarray(by_name[r]["metrics"][metric]["per_seed"], float) for r in rows)
    return a, b


@_check("06.1 is a difference real?")
def check_06_ttest(answer, summary=None, metric: str = "fd", rows=("full", "no-tm")):
    """Checks ``answer`` = the p-value of a two-sample t-test between the per-seed ``metric`` values
    of two ablation rows (default: FD of ``full`` and ``no-tm``) of ``summary``, an ``ablation.json``
    path or its dict (notebook 06 passes the committed paper-protocol one): recomputed with
    ``scipy.stats.ttest_ind``; Student's or Welch's p within 0.001 + 2 %."""
    got = _number(answer, "a p-value, a number in [0, 1]", 0, 1)
    a, b = _per_seed(summary, metric, rows)
    student, welch = (float(stats.ttest_ind(a, b, equal_var=eq).pvalue) for eq in (True, False))
    _need(any(math.isfinite(p) and _close(got, p, 0.02, 0.001) for p in (student, welch)),
          f"scipy gives p = {student:.4f} (Student) or {welch:.4f} (Welch) for {metric} of {rows[0]} vs "
          f"{rows[1]} over {len(a)} + {len(b)} seeds, not {got:.4g}")
    verdict = "below 0.05: larger than the seed spread" if student < 0.05 else "not below 0.05 with so few seeds"
    return f"p = {got:.4f} (Student {student:.4f}, Welch {welch:.4f}) — {verdict}"


@_check("06.1 how large must it be?")
def check_06_min_difference(answer, summary=None, metric: str = "fd", rows=("full", "no-tm"), alpha: float = 0.05):
    """Checks ``answer`` = the smallest difference of means that a two-sided two-sample t-test at
    level ``alpha`` calls significant, given the per-seed spread of two rows of ``summary`` (as
    :func:`check_06_ttest`): t_{1−α/2, n₁+n₂−2} · s_pooled · √(1/n₁ + 1/n₂) (or Welch's form),
    within 10 %."""
    got = _number(answer, f"a difference of means in {metric} units, a number > 0", 1e-12)
    a, b = _per_seed(summary, metric, rows)
    (n1, s1), (n2, s2) = (len(a), a.var(ddof=1)), (len(b), b.var(ddof=1))
    pooled = ((n1 - 1) * s1 + (n2 - 1) * s2) / (n1 + n2 - 2) * (1 / n1 + 1 / n2)
    va, vb = s1 / n1, s2 / n2
    welch_df = (va + vb) ** 2 / max(va ** 2 / (n1 - 1) + vb ** 2 / (n2 - 1), 1e-300)
    student, welch = (float(stats.t.ppf(1 - alpha / 2, df) * math.sqrt(var))
                      for df, var in ((n1 + n2 - 2, pooled), (welch_df, va + vb)))
    _need(any(_close(got, want, 0.10, 0.0) for want in (student, welch)),
          f"with these {n1} + {n2} seeds a difference must exceed {student:.4g} (Student; Welch {welch:.4g}) "
          f"to be significant at {alpha:g}, not {got:.4g}")
    observed = abs(a.mean() - b.mean())
    return (f"a difference must exceed {student:.3g} (Welch {welch:.3g}); the observed {observed:.3g} "
            f"{'does' if observed > student else 'does not'}")


@_check("07.3 break it")
def check_07_broken_file(answer, path=None):
    """Checks what ``dg3dlab refine`` did with a broken mesh file: ``answer`` is ``{"exit_code": int,
    "message": str}`` (or the ``subprocess.CompletedProcess`` of the call): the exit code must be
    non-zero and stderr one line ``dg3dlab: error: …`` without a traceback; given ``path`` (the
    broken file) the line must carry the error :func:`~dg3dlab.geometry.io.load_mesh` raises for it."""
    expected = 'a dict {"exit_code": int, "message": str} (the exit code and stderr of dg3dlab refine)'
    if hasattr(answer, "returncode"):
        answer = {"exit_code": answer.returncode, "message": answer.stderr}
    _need(isinstance(answer, Mapping) and {"exit_code", "message"} <= set(answer),
          f"expected {expected}, got {_shown(answer)}")
    code = int(_number(answer["exit_code"], "an exit code, a whole number", -255, 255, integer=True))
    message = answer["message"].decode(errors="replace") if isinstance(answer["message"], bytes) else answer["message"]
    _need(isinstance(message, str) and message.strip(),
          f"expected the message dg3dlab printed on stderr (a str), got {_shown(message)}")
    _need(code != 0, "exit code 0 means success: a broken file must make dg3dlab refine fail (non-zero)")
    lines = message.strip().splitlines()
    _need(len(lines) == 1 and "Traceback" not in message, f"expected one line on stderr, got {len(lines)}"
          + (" with a traceback" if "Traceback" in message else ""))
    _need(lines[0].startswith("dg3dlab: error: "),
          f"expected a line starting 'dg3dlab: error: ', got {lines[0][:60]!r}")
    if path is not None:
        try:
            load_mesh(path)
            raise _Refused(f"{Path(path).name} loads as a valid mesh: break it first (NaN vertices, an empty file …)")
        except Dg3dError as exc:
            _need(str(exc) in lines[0], f"load_mesh says {str(exc)[:80]!r} for this file; the line printed differs")
    return f"exit code {code} and one line: {lines[0][:90]}"


def print_checks(checks: Mapping, inputs: Mapping) -> list[CheckResult]:
    """Run worked solutions against their checks and print one line each with the seconds spent:
    ``checks`` {check name in this module: (solve(inputs) → answer, the input names the check
    takes)}; returns the results."""
    import time

    results = []
    for name, (solve, keys) in checks.items():
        t0 = time.perf_counter()
        answer = solve(inputs)
        t1 = time.perf_counter()
        result = globals()[name](answer, **{k: inputs[k] for k in keys})
        print(f"{result}  (solution {t1 - t0:.1f} s, check {time.perf_counter() - t1:.1f} s)")
        results.append(result)
    return results
