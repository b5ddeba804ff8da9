"""The paper's Table 2 beside ours under each decoder protocol: one row per ablation, its direction
against ``full`` in the paper and in every ablation folder given, with our intervals.

The paper gives one FID per row (no interval); a row is "worse" there when its FID is above
``full``'s. Ours: a row is "worse" / "better" than ``full`` only when the 95 % bootstrap interval
of its difference (``vs_full`` in ablation.json: over shapes and each row's seeds, or what the
interval's ``resampled`` says) excludes 0, else "tie".
Written by ``dg3dlab table2`` as table2.md and table2.png.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from dg3dlab.core.atomic import atomic_path, atomic_write_text
from dg3dlab.core.errors import UsageError
from dg3dlab.experiments.report import LOWER_IS_BETTER, PAPER_FID, REFERENCE_ROW
from dg3dlab.experiments.versus import NO_INTERVAL
from dg3dlab.metrics import LABELS

# The metrics whose direction is compared with the paper's FID: the geometry one we trust most
# and the image one closest to FID (KID over the same 20 views, unbiased at small N).
COMPARED = ("chamfer_l1", "kid")
SHORT = {**LABELS, "kid": "KID", "fd": "FD"}


def direction(interval: dict | None, key: str) -> str:
    """"worse", "better" or "tie" of a row against ``full`` from its Δ interval (row − full);
    "unresolved" where the interval is a point (one shape, one run a side); "n/a" without one."""
    if not interval or interval.get("low") is None:
        return "n/a"
    if interval.get("resolvable") is False:
        return "unresolved"
    if not interval["excludes_zero"]:
        return "tie"
    higher = interval["estimate"] > 0
    return "worse" if higher == (key in LOWER_IS_BETTER) else "better"


def paper_direction(row: str) -> str:
    """The paper's Table 2: "worse" / "better" than full by FID, "" where the paper has no row."""
    if row not in PAPER_FID or row == REFERENCE_ROW:
        return ""
    return "worse" if PAPER_FID[row] > PAPER_FID[REFERENCE_ROW] else "better"


def load_summary(folder) -> dict:
    """The ablation.json of an ablation folder (a :class:`UsageError` if there is none)."""
    path = Path(folder) / "ablation.json"
    if not path.is_file():
        raise UsageError(f"{folder}: no ablation.json (run `dg3dlab ablate --out {folder}` first)")
    return json.loads(path.read_text())


def compare(summaries: dict[str, dict], keys: tuple[str, ...] = COMPARED) -> list[dict]:
    """One dict per row (the union of every summary's rows, first summary's order): the paper's
    FID and direction, and per protocol name the Δ intervals and directions of ``keys``."""
    order = []
    for s in summaries.values():
        order += [r["name"] for r in s["rows"] if r["name"] not in order]
    table = []
    for name in order:
        if name == REFERENCE_ROW:
            continue
        entry = {"row": name, "paper_fid": PAPER_FID.get(name), "paper": paper_direction(name),
                 "protocols": {}}
        for label, s in summaries.items():
            row = next((r for r in s["rows"] if r["name"] == name), None)
            if row is None:
                continue
            vs = row.get("vs_full") or {}
            entry["protocols"][label] = {
                "seeds": len(row["seeds"]),
                **{key: {"interval": vs.get(key), "direction": direction(vs.get(key), key)}
                   for key in keys}}
        table.append(entry)
    return table


def agreement(paper: str, ours: dict) -> str:
    """"yes" when every compared metric goes the paper's way, "no" when none does, else "partly"."""
    if not paper:
        return ""
    hits = [ours[k]["direction"] == paper for k in COMPARED
            if ours[k]["interval"] and ours[k]["direction"] not in ("unresolved", "n/a")]
    if not hits:
        return "n/a"
    return "yes" if all(hits) else "no" if not any(hits) else "partly"


def resampled_text(summaries: dict[str, dict], keys: tuple[str, ...] = COMPARED) -> str:
    """What the compared intervals resampled, from their ``resampled`` records: e.g. "CD-L1: shapes
    and seeds; KID: shapes and seeds or none (the render features are not kept)" ("shapes" for an
    interval that records nothing, made before intervals resampled seeds)."""
    parts = []
    for key in keys:
        seen = []
        for s in summaries.values():
            for r in s["rows"]:
                iv = (r.get("vs_full") or {}).get(key)
                what = iv.get("resampled", "shapes") if iv else None
                if what and what not in seen:
                    seen.append(what)
        if seen:
            parts.append(f"{SHORT.get(key, key)}: {' or '.join(seen)}")
    return "; ".join(parts) or "shapes"


def _kept_note(summaries: dict[str, dict]) -> str:
    """", …" naming the metrics whose Δ has no interval in some table (render features not kept), or ""."""
    kept = sorted({SHORT.get(k, k) for s in summaries.values() for r in s["rows"]
                   for k, iv in (r.get("vs_full") or {}).items() if iv.get("resampled") == NO_INTERVAL})
    if not kept:
        return ""
    return (f"; a {' or '.join(kept)} Δ without an interval is the difference of the seed means (an interval "
            "over shapes and seeds needs each run's render features, which are not kept with the results): "
            "its direction is n/a and it does not count in \"as paper?\"")


def _interval_text(interval: dict | None, digits: int) -> str:
    if not interval:
        return "–"
    if interval.get("low") is None:
        return f"{interval['estimate']:+.{digits}f} (no interval)"
    return (f"{interval['estimate']:+.{digits}f} [{interval['low']:+.{digits}f}, "
            f"{interval['high']:+.{digits}f}]")


def markdown(summaries: dict[str, dict]) -> str:
    """table2.md: the comparison table, the steps-to-match ratios and where each table comes from."""
    table = compare(summaries)
    labels = list(summaries)
    head = ["row", "paper FID (full 19.32)", "paper vs full"]
    for label in labels:
        head += [f"{label}: Δ CD-L1 vs full", f"{label}: Δ KID vs full", f"{label}: vs full",
                 f"{label}: as paper?"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in table:
        cells = [f"`{e['row']}`", "" if e["paper_fid"] is None else f"{e['paper_fid']:.2f}", e["paper"]]
        for label in labels:
            p = e["protocols"].get(label)
            if p is None:
                cells += ["–"] * 4
                continue
            dirs = "/".join(p[k]["direction"] for k in COMPARED)
            cells += [_interval_text(p["chamfer_l1"]["interval"], 4), _interval_text(p["kid"]["interval"], 5),
                      dirs, agreement(e["paper"], p)]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Directions: CD-L1/KID of the row against `full` — worse or better only where the 95 % "
              "percentile-bootstrap interval of the difference excludes 0, else tie. What the intervals "
              f"resample, per metric — {resampled_text(summaries)}. The shapes are the same for both rows, "
              "and where seeds are resampled each row's are drawn on their own"
              f"{_kept_note(summaries)}. The paper's column is its "
              "Table 2 FID (350 Objaverse objects, one run, no interval) against its `full` (19.32), "
              "quoted for direction only. \"as paper?\": yes when both of our metrics go the paper's "
              "way, partly when one does, no when neither does.", ""]
    for label, s in summaries.items():
        ev = s.get("evaluation") or {}
        eff = s.get("efficiency") or {}
        ratios = ", ".join(f"{k} = {v:.2f}" for k, v in (eff.get("ratios") or {}).items() if v is not None)
        bounds = ", ".join(f"{k} > {v:.2f}" for k, v in (eff.get("ratio_lower_bounds") or {}).items())
        lines.append(f"- **{label}** (protocol {s.get('protocol') or 'as configured'}, VAE sha256 "
                     f"{s['vae_sha256'][:12]}, {len(s['seeds'])} seed(s), {ev.get('n_shapes')} shapes of "
                     f"{ev.get('root')}, code {s.get('code_version')}): steps to match coarse "
                     f"{ratios or '–'}{'; ' + bounds if bounds else ''}.")
    return "\n".join(lines) + "\n"


def figure(summaries: dict[str, dict], key: str = "chamfer_l1"):
    """A matplotlib Figure: each row's Δ ``key`` vs full (row − full, mean over seeds and shapes)
    with its 95 % interval (over what :func:`resampled_text` says), one marker per protocol, the
    paper's direction beside the row's name; a Δ without an interval (KID where the render features
    are not kept) is a hollow marker.

    ``key``: any metric of ``vs_full`` (chamfer_l1, chamfer_l2, fscore, fscore_02, iou,
    normal_consistency, kid). The x axis is symmetric-log, linear within the median interval
    half-width: differences the intervals cannot tell from 0 stay near 0, large ones stay on the page.
    """
    from matplotlib.figure import Figure

    table = compare(summaries, keys=(key,))
    labels = list(summaries)
    fig = Figure(figsize=(7.5, 0.45 * len(table) + 1.6))
    ax = fig.subplots()
    colours = ["#1b9e77", "#d95f02", "#7570b3", "#e7298a"]
    half_widths = []
    for j, label in enumerate(labels):
        every = [(i, e["protocols"][label][key]["interval"]) for i, e in enumerate(table)
                 if e["protocols"].get(label) and e["protocols"][label][key]["interval"]]
        offset = (j - (len(labels) - 1) / 2) * 0.25
        bare = [(i, iv) for i, iv in every if iv.get("low") is None]   # a Δ of seed means, no interval
        if bare:
            ax.plot([iv["estimate"] for _, iv in bare], [i + offset for i, _ in bare], "o", mfc="none",
                    color=colours[j % len(colours)], label=f"{label} (no interval)")
        shown = [(i, iv) for i, iv in every if iv.get("low") is not None]
        if not shown:
            continue
        ys = [i + offset for i, _ in shown]
        est = [iv["estimate"] for _, iv in shown]
        err = [[iv["estimate"] - iv["low"] for _, iv in shown], [iv["high"] - iv["estimate"] for _, iv in shown]]
        half_widths += [(iv["high"] - iv["low"]) / 2 for _, iv in shown]
        ax.errorbar(est, ys, xerr=err, fmt="o", color=colours[j % len(colours)], capsize=3, label=label)
    ax.axvline(0, color="black", lw=0.8)
    ax.set_yticks(range(len(table)),
                  [f"{e['row']}  (paper: {e['paper'] or '–'})" for e in table], fontsize=8)
    ax.invert_yaxis()
    positive = sorted(w for w in half_widths if w > 0)
    linthresh = positive[len(positive) // 2] if positive else None   # the median half-width
    if linthresh:
        ax.set_xscale("symlog", linthresh=linthresh, linscale=2)
    ax.margins(x=0.06)   # the outermost interval's cap inside the frame
    low, high = ax.get_xlim()
    if linthresh and low < 0:   # widen the left side to a labelled decade beyond the linear part
        ax.set_xlim(-(10.0 ** math.ceil(math.log10(max(-low, 1.5 * linthresh)))), high)
    sense = "> 0 is worse" if key in LOWER_IS_BETTER else "> 0 is better"
    over = resampled_text(summaries, (key,)).split(": ", 1)[-1]
    over = ("no interval: the render features are not kept" if over == NO_INTERVAL
            else f"95 % interval over {over}")
    ax.set_xlabel(f"Δ {SHORT.get(key, key)} vs full (row − full; {sense})  ·  {over}", fontsize=9)
    ax.set_title("Table 2: each row against full, under each decoder protocol", fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    return fig


def plot(summaries: dict[str, dict], path: Path, key: str = "chamfer_l1") -> None:
    """table2.png: :func:`figure` for ``key``, written atomically."""
    with atomic_path(path) as tmp:
        figure(summaries, key).savefig(tmp, dpi=110, format="png")


def write_table2(folders: dict[str, str | Path], out: Path, provenance: str = "") -> str:
    """table2.md / table2.json / table2.png in ``out`` from the ablation folders {label: folder};
    ``provenance`` (the command and commit that made it) ends the markdown. Returns the markdown."""
    summaries = {label: load_summary(f) for label, f in folders.items()}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text = markdown(summaries) + (f"\n{provenance}\n" if provenance else "")
    atomic_write_text(out / "table2.md", text)
    atomic_write_text(out / "table2.json", json.dumps(
        {"sources": {k: str(v) for k, v in folders.items()}, "provenance": provenance,
         "rows": compare(summaries)}, indent=1))
    plot(summaries, out / "table2.png")
    return text
