"""The page ``dg3dlab calibrate-ood`` writes beside its ``calibration.json``
(``results/ood/README.md``): how the out-of-distribution score was chosen, each candidate's
figures, and every evaluated shape's row — all read from the result dict alone, so
``--report-only`` rewrites the page from a stored ``calibration.json``."""

from __future__ import annotations

from pathlib import Path

from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.refiner.ood import SCORE_NAME, SCORE_NAMES

RERUN = "dg3dlab calibrate-ood --out results/ood"   # the command that remakes the page


def shipped_score(result: dict) -> str:
    """The score the installed calibration uses: the chosen one when ``dg3dlab refine`` computes
    it, else :data:`~dg3dlab.refiner.ood.SCORE_NAME` (as ``calibration_from_result`` does)."""
    return result["chosen"] if result["chosen"] in SCORE_NAMES else SCORE_NAME


def installed_path(result: dict) -> str | None:
    """Where the run installed its calibration (its ``--install`` argument), None if nowhere."""
    words = result["command"].split()
    return words[words.index("--install") + 1] if "--install" in words[:-1] else None


def detection_figures(result: dict) -> dict:
    """The shipped score's detection figures (:func:`shipped_score`): hurt out-of-family meshes
    flagged, shipped samples and held-out pairs flagged, and which hurt meshes it missed."""
    win = shipped_score(result)
    st = result["candidates"][win]
    thr = st["threshold"]
    hurt = {k: r for k, r in result["ood"].items() if r["hurt"]}
    return {"hurt_flagged": st["ood_hurt_flagged"], "hurt": st["ood_hurt"],
            "fraction": st["ood_hurt_flagged"] / max(st["ood_hurt"], 1),
            "missed": sorted(k for k, r in hurt.items() if r[win] <= thr),
            "flagged_not_hurt": sorted(k for k, r in result["ood"].items() if not r["hurt"] and r[win] > thr),
            "shipped_flagged": st["shipped_flagged"], "heldout_flagged": st["heldout_flagged"]}


def _method(result: dict) -> list[str]:
    """The title, where the figures come from and how each candidate was thresholded."""
    st, win = result["candidates"], result["chosen"]
    hurt_h = sum(r["hurt"] for r in result["heldout"].values())
    return [
        "# Out-of-distribution score of `dg3dlab refine`", "",
        f"Made by `{result['command']}` (commit {result['commit']}, {result['minutes']:.0f} min on "
        f"{result['cpus']} CPU cores). `{RERUN}` reruns it, reusing its cache (`--cache`, default "
        f"`runs/ood-calibration/`), and `{RERUN} --report-only` rewrites this page from "
        "[`calibration.json`](calibration.json), which holds every figure below and every shape's "
        "scores.", "",
        f"Refinement *hurts* when the refined Chamfer-L1 to the fine mesh exceeds {result['hurt_ratio']} × "
        f"the input's (100 k points). Evaluated: the {len(result['heldout'])} held-out pairs (in "
        f"distribution; {hurt_h} hurt) and {len(result['ood'])} out-of-family meshes "
        f"(`dg3dlab.experiments.out_of_family`; {st[win]['ood_hurt']} hurt), each fine mesh degraded "
        "with `sparse_view` (seed 0) and the coarse one refined like `dg3dlab refine IN -o OUT` "
        "(default settings, prompt rendered from the input). "
        f"Each candidate's threshold: the {result['percentile']:g}th percentile of its score on the "
        f"{st['vae_surface_error']['n_train']} training pairs' coarse shapes (`vae_chamfer`: {st['vae_chamfer']['n_train']} "
        f"of them; `latent_knn`: the {st['latent_knn']['n_train']} odd ones, scored against a token bank "
        "of the even ones).", ""]


def _candidates(result: dict) -> list[str]:
    """One table row per candidate, the best AUROC for 'hurts' first."""
    st, win = result["candidates"], result["chosen"]
    lines = ["| candidate | AUROC (hurts) | AUROC (out-of-family vs held-out) | threshold | hurt "
             "out-of-family flagged | held-out flagged | shipped samples flagged |",
             "|---|---|---|---|---|---|---|"]
    for c in sorted(st, key=lambda c: -st[c]["auroc_hurt"]):
        s = st[c]
        lines.append(f"| `{c}`{' (chosen)' if c == win else ''} | {s['auroc_hurt']:.3f} | "
                     f"{s['auroc_ood_vs_heldout']:.3f} | {s['threshold']:.4g} | "
                     f"{s['ood_hurt_flagged']} / {s['ood_hurt']} | {s['heldout_flagged']} / {s['heldout']} | "
                     f"{len(s['shipped_flagged'])} / {result['n_shipped']}"
                     + (f" ({', '.join(s['shipped_flagged'])})" if s["shipped_flagged"] else "") + " |")
    return lines


def _reading(result: dict) -> list[str]:
    """Which score predicts a bad refinement, and what the chosen one detects."""
    st, win = result["candidates"], result["chosen"]
    w, found = st[win], detection_figures(result)
    vae_side = [c for c in sorted(st, key=lambda c: -st[c]["auroc_hurt"]) if c.startswith("vae_")]
    spread = st[vae_side[0]]["auroc_hurt"] - st[vae_side[-1]]["auroc_hurt"]
    name, where = shipped_score(result), installed_path(result)
    ships = (f"The threshold {st[name]['threshold']:.4f} ships in `{where}`." if where else
             f"Its threshold is {st[name]['threshold']:.4f}.")
    if name != win:
        ships = (f"`dg3dlab refine` computes only {', '.join(f'`{c}`' for c in SCORE_NAMES)}, "
                 f"so the calibration it reads uses `{name}`: "
                 + ships[0].lower() + ships[1:] + " The detection figures and the table below are "
                 f"`{name}`'s: what a user sees.")
    return [
        "", f"**Which predicts it.** The three scores of how well the VAE reconstructs the input "
        + (f"rank alike (AUROC within {spread:.3f} of each other)" if spread < 0.02 else
           f"differ (AUROC {st[vae_side[-1]]['auroc_hurt']:.3f} to {st[vae_side[0]]['auroc_hurt']:.3f}, "
           f"`{vae_side[0]}` best)")
        + "; the refiner-side ones do not "
        f"predict a bad refinement (`velocity` {st['velocity']['auroc_hurt']:.3f}, `latent_knn` "
        f"{st['latent_knn']['auroc_hurt']:.3f}: chance is 0.5). Rule, fixed before the run: the "
        "highest AUROC wins, and within 0.005 the cheaper score (the two surface-error statistics "
        f"cost the same). Chosen: `{win}`; at its threshold it warns on "
        f"{len(w['shipped_flagged'])} shipped sample(s) and {w['heldout_flagged']} held-out "
        f"pair(s), where `vae_surface_error` warns on "
        f"{len(st['vae_surface_error']['shipped_flagged'])} shipped sample(s) and "
        f"{st['vae_surface_error']['heldout_flagged']} held-out pair(s). {ships}", "",
        f"**Detection.** The warning fires on {found['hurt_flagged']} of the {found['hurt']} "
        f"out-of-family meshes whose refinement hurts ({100 * found['fraction']:.0f} %), on "
        f"{len(found['shipped_flagged'])} of the {result['n_shipped']} shipped samples and on "
        f"{found['heldout_flagged']} of the {len(result['heldout'])} held-out pairs. Missed: "
        f"{', '.join(found['missed']) or 'none'}; flagged although refinement did not hurt: "
        f"{', '.join(found['flagged_not_hurt']) or 'none'}. With {found['hurt']} hurt meshes one "
        f"more or one fewer warning moves that rate by {100 / max(found['hurt'], 1):.0f} points; "
        "the held-out pairs come from the same generator as the training ones.", ""]


def _shapes(result: dict) -> list[str]:
    """Every out-of-family mesh's and shipped sample's row under the shipped score."""
    win = shipped_score(result)
    thr = result["candidates"][win]["threshold"]
    lines = ["| out-of-family mesh | input CD-L1 | refined CD-L1 | ratio | hurts | score | warns |",
             "|---|---|---|---|---|---|---|"]
    for k, r in result["ood"].items():
        lines.append(f"| {k} | {r['cd_input']:.4f} | {r['cd_refined']:.4f} | {r['ratio']:.2f} | "
                     f"{'yes' if r['hurt'] else 'no'} | {r[win]:.4f} | {'yes' if r[win] > thr else 'no'} |")
    lines += ["", "| shipped sample | score | warns |", "|---|---|---|"]
    for k, r in result["shipped"].items():
        lines.append(f"| {k} | {r[win]:.4f} | {'yes' if r[win] > thr else 'no'} |")
    return lines


def report_text(result: dict) -> str:
    """The page's Markdown, from a calibration result dict."""
    return "\n".join(_method(result) + _candidates(result) + _reading(result) + _shapes(result) + [""])


def write_report(path, result: dict) -> Path:
    """Write the page for ``result`` to ``path`` (atomically) → the path."""
    atomic_write_text(path, report_text(result))
    return Path(path)
