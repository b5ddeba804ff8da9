"""The Table 2 comparison: directions from intervals, the paper's directions, the CLI's errors."""

from __future__ import annotations

import json

import pytest

from dg3dlab.cli import main
from dg3dlab.experiments.table2 import agreement, compare, direction, figure, paper_direction, write_table2


def _iv(estimate, low, high):
    return {"estimate": estimate, "low": low, "high": high, "excludes_zero": low > 0 or high < 0,
            "n_shapes": 40}


def _summary(protocol, deltas):
    """A minimal ablation.json: rows with Δ CD-L1 / Δ KID intervals against full."""
    rows = [{"name": "full", "seeds": [0, 1, 2], "vs_full": {}}]
    for name, (cd, kid) in deltas.items():
        rows.append({"name": name, "seeds": [0, 1, 2], "vs_full": {"chamfer_l1": cd, "kid": kid}})
    return {"protocol": protocol, "vae_sha256": "ab" * 32, "seeds": [0, 1, 2], "code_version": "x",
            "evaluation": {"root": "test", "n_shapes": 40},
            "efficiency": {"ratios": {"cross-attn/full": 3.0}, "ratio_lower_bounds": {"no-tm/full": 5.0}},
            "rows": rows}


def test_direction_follows_the_interval_and_the_metric_sense():
    assert direction(_iv(0.003, 0.002, 0.004), "chamfer_l1") == "worse"    # higher CD is worse
    assert direction(_iv(-0.003, -0.004, -0.002), "chamfer_l1") == "better"
    assert direction(_iv(0.001, -0.001, 0.003), "chamfer_l1") == "tie"     # interval holds 0
    assert direction(_iv(0.1, 0.05, 0.2), "fscore") == "better"            # higher F is better
    assert direction(None, "kid") == "n/a"


def test_paper_directions_are_table_2s():
    # Table 2: full 19.32; no-noise-aug 17.98 is the one row better than full.
    assert paper_direction("no-noise-aug") == "better"
    assert {paper_direction(r) for r in ("coarse", "no-tm", "no-image", "cross-attn", "sort", "no-train")} \
        == {"worse"}
    assert paper_direction("full") == "" and paper_direction("diffusion") == ""


def test_compare_and_agreement_over_two_protocols(tmp_path):
    worse, tie = _iv(0.003, 0.002, 0.004), _iv(0.0, -0.001, 0.001)
    paper = _summary("paper", {"coarse": (worse, worse), "cross-attn": (worse, tie)})
    local = _summary("local", {"coarse": (worse, worse), "cross-attn": (tie, tie), "diffusion": (worse, worse)})
    table = {e["row"]: e for e in compare({"paper": paper, "local": local})}
    assert list(table) == ["coarse", "cross-attn", "diffusion"]          # full is the reference
    assert agreement("worse", table["coarse"]["protocols"]["paper"]) == "yes"
    assert agreement("worse", table["cross-attn"]["protocols"]["paper"]) == "partly"
    assert agreement("worse", table["cross-attn"]["protocols"]["local"]) == "no"
    assert "paper" not in table["diffusion"]["protocols"]
    for label, s in (("paper", paper), ("local", local)):
        (tmp_path / label).mkdir()
        (tmp_path / label / "ablation.json").write_text(json.dumps(s))
    text = write_table2({"paper": tmp_path / "paper", "local": tmp_path / "local"}, tmp_path / "t2")
    assert "| `cross-attn` | 23.92 | worse | +0.0030 [+0.0020, +0.0040]" in text
    assert "cross-attn/full = 3.00" in text and "no-tm/full > 5.00" in text
    assert (tmp_path / "t2" / "table2.png").stat().st_size > 10_000


def test_figure_draws_any_metric_one_marker_per_protocol_and_row():
    worse, tie, better = _iv(0.003, 0.002, 0.004), _iv(0.0, -0.001, 0.001), _iv(-0.2, -0.3, -0.1)
    paper = _summary("paper", {"coarse": (worse, worse), "cross-attn": (tie, tie)})
    local = _summary("local", {"coarse": (worse, worse), "cross-attn": (worse, tie)})
    for s in (paper, local):   # an F@0.01 interval too: a metric table2.md does not compare
        for r in s["rows"][1:]:
            r["vs_full"]["fscore"] = better
    fig = figure({"paper": paper, "local": local}, "fscore")
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["coarse  (paper: worse)", "cross-attn  (paper: worse)"]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["paper", "local"]
    assert "F@0.01" in ax.get_xlabel() and "> 0 is better" in ax.get_xlabel()
    markers = [c.lines[0].get_xdata() for c in ax.containers]
    assert [list(x) for x in markers] == [[-0.2, -0.2], [-0.2, -0.2]]
    assert ax.get_xscale() == "symlog"
    cd = figure({"paper": paper}, "chamfer_l1").axes[0]
    assert "> 0 is worse" in cd.get_xlabel()
    # linear within the median half-width of the intervals shown (0.001 for both rows)
    assert cd.xaxis.get_transform().linthresh == pytest.approx(0.001)


@pytest.mark.parametrize("argv, message", [
    (["--from", "results"], "LABEL=FOLDER"),
    (["--from", "paper=/no/such/folder"], "is not a folder"),
])
def test_cli_refuses_bad_sources(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        main(["table2", *argv, "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_cli_says_when_a_folder_has_no_table(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["table2", "--from", f"paper={tmp_path / 'empty'}", "--out", str(tmp_path / "o")]) != 0
    assert "no ablation.json" in capsys.readouterr().err
