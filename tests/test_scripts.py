"""scripts/ holds the project's tooling and research/ its probes: every one runs here (tooling at
least its --help or a dry run, every probe its --help and a tiny run on small models), none imports
a private name of dg3dlab, and the dg3dlab commands the shell scripts run parse with today's
spellings."""

from __future__ import annotations

import ast
import re
import runpy
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS, RESEARCH = ROOT / "scripts", ROOT / "research"
TOOLING = {"build_book.py", "time_notebooks.py", "restamp_ablation.py", "make_checkpoints.sh", "system_deps.sh"}
PROBES = {"anchor_ceiling.py", "check_narrow_band.py", "field_jumps.py", "image_prompt_use.py",
          "vae_levers.py", "lecture_vae.sh"}


def private_names(source: str) -> list[str]:
    """``from dg3dlab… import _x``, ``import dg3dlab…._x`` and ``<dg3dlab module>._x`` in ``source``."""
    found, modules = [], set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "dg3dlab":
            found += [f"{node.module}.{a.name}" for a in node.names if a.name.startswith("_")]
            found += [node.module] if any(p.startswith("_") for p in node.module.split(".")) else []
            modules |= {a.asname or a.name for a in node.names}
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "dg3dlab":
                    found += [a.name] if any(p.startswith("_") for p in a.name.split(".")) else []
                    modules.add(a.asname or a.name.split(".")[0])
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            base = node.value
            while isinstance(base, ast.Attribute):
                base = base.value
            if isinstance(base, ast.Name) and base.id in modules:
                found.append(f"{base.id}….{node.attr}")
    return found


def test_the_private_name_check_can_fail():
    assert private_names("from dg3dlab.refiner.train import _batch, flow_loss") == ["dg3dlab.refiner.train._batch"]
    assert private_names("import dg3dlab.bench.models as m\nm._vae_step_fn()") == ["m…._vae_step_fn"]
    assert private_names("from dg3dlab import _compat") == ["dg3dlab._compat"]
    assert private_names("from dg3dlab.refiner import train\ntrain.flow_loss(x.__class__)") == []


def test_scripts_hold_tooling_and_research_holds_the_probes():
    assert {p.name for p in SCRIPTS.iterdir() if p.is_file()} == TOOLING
    assert {p.name for p in RESEARCH.iterdir() if p.is_file()} == PROBES | {"README.md"}
    readme = (RESEARCH / "README.md").read_text()
    assert all(f"`{name}`" in readme for name in PROBES)


def test_no_script_or_probe_imports_a_private_name():
    hits = {p.name: private_names(p.read_text()) for folder in (SCRIPTS, RESEARCH) for p in folder.glob("*.py")}
    shell = {p.name: re.findall(r"dg3dlab(?:\.\w+)*\._\w+", p.read_text())
             for folder in (SCRIPTS, RESEARCH) for p in folder.glob("*.sh")}
    assert not any(hits.values()) and not any(shell.values()), (hits, shell)


@pytest.mark.parametrize("script", sorted(n for n in TOOLING | PROBES if n.endswith(".py")))
def test_every_python_script_explains_itself(script, monkeypatch, capsys):
    path = SCRIPTS / script if script in TOOLING else RESEARCH / script
    monkeypatch.setattr(sys, "argv", [str(path), "--help"])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(path), run_name="__main__")
    assert exit_info.value.code == 0 and "usage:" in capsys.readouterr().out


def _dry_run(script: Path, tmp_path) -> list[str]:
    env = {"PATH": "/usr/bin:/bin", "DG": "dg3dlab", "PAIRS": str(tmp_path / "no-pairs-yet")}
    run = subprocess.run(["bash", str(script), "--dry-run"], capture_output=True, text=True, env=env,
                         cwd=tmp_path, timeout=60)
    assert run.returncode == 0, run.stderr
    return run.stdout.splitlines()


@pytest.mark.parametrize("script", ["scripts/make_checkpoints.sh", "research/lecture_vae.sh"])
def test_shell_scripts_explain_themselves_and_their_commands_parse(script, tmp_path):
    """--help prints the header; --dry-run prints the commands, and each dg3dlab one parses with the
    spellings --help shows (no hidden alias)."""
    import argparse

    from dg3dlab.cli import build_parser

    path = ROOT / script
    helped = subprocess.run(["bash", str(path), "--help"], capture_output=True, text=True, timeout=60)
    assert helped.returncode == 0 and "--dry-run" in helped.stdout and "set -euo" not in helped.stdout
    assert subprocess.run(["bash", str(path), "--bogus"], capture_output=True, timeout=60).returncode == 2
    commands = [shlex.split(line)[1:] for line in _dry_run(path, tmp_path) if line.startswith("dg3dlab ")]
    assert len(commands) >= 2
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for words in commands:
        build_parser().parse_args(words)          # exits 2 on a bad option or value
        shown = {o for a in sub.choices[words[0]]._actions if a.help is not argparse.SUPPRESS
                 for o in a.option_strings}
        assert {w for w in words if w.startswith("--")} <= shown, words
    assert not list(tmp_path.iterdir())           # a dry run writes nothing


def test_system_deps_script_is_a_no_op_when_nothing_is_missing():
    run = subprocess.run(["bash", str(SCRIPTS / "system_deps.sh")], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr


def _stored_row(folder: Path, code: str, chamfer: float, seconds: float) -> Path:
    """A result.json as ``ablate`` writes it, keyed to code digest ``code``, in ``folder``."""
    import json
    from dataclasses import asdict

    from dg3dlab.experiments.ablation import ABLATION_PRESETS, row_identity

    cfg = ABLATION_PRESETS["smoke"]
    suite = {"config": asdict(cfg), "vae_sha256": "ab" * 32, "features": "FD-HOG",
             "data": {"root": "/pairs", "seed": 0, "config_digest": "c", "n": 8},
             "eval": {"root": "/pairs", "seed": 0, "config_digest": "c", "n": 8, "split": "heldout"},
             "code_version": code}
    result = {"row": "full", "seed": 0, "metrics": {"chamfer_l1": chamfer}, "seconds": seconds,
              "identity": row_identity(suite, cfg, "full")}
    path = folder / "runs" / "full-s0" / "result.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(result, indent=1))
    (folder / "ablation.json").write_text(json.dumps({"code_version": code}, indent=1))
    return path


def test_restamp_carries_over_only_rows_a_rerun_reproduced(tmp_path, capsys):
    """A rerun equal in every number (its timings aside) restamps the committed rows with the
    current key; one number off and nothing is written."""
    import json

    from dg3dlab.experiments.ablation import code_version

    restamp = runpy.run_path(str(SCRIPTS / "restamp_ablation.py"))["main"]
    committed = _stored_row(tmp_path / "committed", "old-digest", 0.0123, 40.0)
    before = committed.read_text()
    _stored_row(tmp_path / "off", code_version(), 0.0124, 41.0)
    assert restamp(["--rerun", str(tmp_path / "off"), "--against", str(tmp_path / "committed"),
                    "--restamp", str(tmp_path / "committed")]) == 1
    assert "'metrics' differs" in capsys.readouterr().err and committed.read_text() == before

    fresh = _stored_row(tmp_path / "rerun", code_version(), 0.0123, 41.0)
    assert restamp(["--rerun", str(tmp_path / "rerun"), "--against", str(tmp_path / "committed"),
                    "--restamp", str(tmp_path / "committed")]) == 0
    stored, rerun = json.loads(committed.read_text()), json.loads(fresh.read_text())
    assert stored["identity"] == rerun["identity"] and stored["identity"]["code_version"] == code_version()
    assert stored["metrics"] == {"chamfer_l1": 0.0123} and stored["seconds"] == 40.0   # numbers kept
    summary = json.loads((tmp_path / "committed" / "ablation.json").read_text())
    assert summary["code_version"] == code_version()

    other = _stored_row(tmp_path / "other-code", "another-digest", 0.0123, 40.0)   # not what was compared
    kept = other.read_text()
    assert restamp(["--rerun", str(tmp_path / "rerun"), "--against", str(tmp_path / "rerun"),
                    "--restamp", str(tmp_path / "other-code")]) == 1
    assert "not restamped" in capsys.readouterr().err and other.read_text() == kept


# ---------------------------------------------------------------- the probes, on small models

def _run(probe: str, monkeypatch, *argv) -> None:
    monkeypatch.setattr(sys, "argv", [probe, *map(str, argv)])
    runpy.run_path(str(RESEARCH / probe), run_name="__main__")


@pytest.fixture(scope="module")
def smoke_refiner(smoke_vae, smoke_pairs, tmp_path_factory):
    from dataclasses import replace

    from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS
    from dg3dlab.refiner.train import train_flow

    cfg = replace(FLOW_TRAIN_PRESETS["smoke"], steps=2, eval_every=2, checkpoint_every=2)
    out = tmp_path_factory.mktemp("refiner") / "refiner.pt"
    return train_flow(out, smoke_vae[0], smoke_pairs, cfg, dit_preset="smoke", progress=False).checkpoint


def test_anchor_ceiling_runs(smoke_vae, smoke_pairs, monkeypatch, capsys):
    _run("anchor_ceiling.py", monkeypatch, "--vae", smoke_vae[1], "--data", smoke_pairs, "--shapes", 1,
         "--resolution", 16, "--points", 2000)
    out = capsys.readouterr().out
    assert out.startswith("1 held-out pairs; mean distance fine anchor") and "coarse input" in out
    assert "perfect flow" in out and "1.000 × coarse" in out


def test_check_narrow_band_runs(smoke_vae, smoke_pairs, monkeypatch, capsys):
    _run("check_narrow_band.py", monkeypatch, "--vae", smoke_vae[1], "--data", smoke_pairs,
         "--every", 10, "--resolution", 16)
    assert "latents (1 held-out pairs, fine + coarse), 16^3" in capsys.readouterr().out


def test_check_narrow_band_crossing_corners_are_those_marching_cubes_reads():
    import numpy as np

    probe = runpy.run_path(str(RESEARCH / "check_narrow_band.py"))
    grid = np.ones((4, 4, 4))
    grid[0, 0, 0] = -1.0                     # one inside corner: only the cell at the origin crosses
    corners = probe["crossing_corners"](grid)
    assert corners.sum() == 8 and corners[:2, :2, :2].all()


def test_field_jumps_runs_and_refuses_a_global_decoder(smoke_vae, smoke_pairs, tmp_path, monkeypatch, capsys):
    import json

    from dg3dlab.data.samples import default_vae_checkpoint

    results = tmp_path / "field_jumps.json"
    _run("field_jumps.py", monkeypatch, "--vae", default_vae_checkpoint(), "--data", smoke_pairs,
         "--shapes", 1, "--points", 500, "--results", results)
    stored = json.loads(results.read_text())[str(default_vae_checkpoint())]
    assert stored["n_switched"] + stored["n_same"] == 500 and stored["command"].startswith("python research/")
    assert "of steps change the 16 nearest" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="a global decoder reads every token"):
        _run("field_jumps.py", monkeypatch, "--vae", smoke_vae[1], "--data", smoke_pairs, "--results", results)


def test_image_prompt_use_runs(smoke_vae, smoke_pairs, smoke_refiner, monkeypatch, capsys):
    _run("image_prompt_use.py", monkeypatch, "--refiner", smoke_refiner, "--vae", smoke_vae[1],
         "--data", smoke_pairs)
    out = capsys.readouterr().out
    assert "1. refined latent error / coarse latent error" in out and "blank (white) prompt" in out
    assert "2. mean |gate| per block" in out and "block 0:" in out


def test_vae_levers_test_time_runs(smoke_vae, smoke_pairs, tmp_path, monkeypatch, capsys):
    import json

    setting = "as trained (4 096 points, 256 tokens)"
    _run("vae_levers.py", monkeypatch, "--test-time", "--vae", smoke_vae[1], "--data", smoke_pairs,
         "--shapes", 1, "--settings", setting, "--results", tmp_path)
    rows = json.loads((tmp_path / "test_time.json").read_text())["rows"]
    assert [r["setting"] for r in rows] == [setting] and rows[0]["eval"]["n_shapes"] == 1
    assert capsys.readouterr().out.startswith(f"{setting}: IoU ")
