"""environment.yml (conda/Binder) and pyproject.toml must list the same dependencies."""

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


def _name_and_spec(requirement: str) -> tuple[str, str]:
    m = re.match(r"^\s*([A-Za-z0-9_.\-]+)\s*(.*)$", requirement)
    return m.group(1).lower().replace("_", "-"), m.group(2).replace(" ", "")


def test_environment_yml_matches_pyproject():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = dict(_name_and_spec(r) for r in project["dependencies"])
    for extra in ("dev",):
        wanted.update(_name_and_spec(r) for r in project["optional-dependencies"][extra])
    env = yaml.safe_load((ROOT / "environment.yml").read_text())
    pip_section = next(d["pip"] for d in env["dependencies"] if isinstance(d, dict))
    listed = dict(_name_and_spec(r) for r in pip_section if not r.startswith("-"))
    # torch is pinned exactly in the environment (the CPU build), with a range in pyproject
    assert listed.pop("torch") == "==2.13.0"
    wanted.pop("torch")
    assert listed == wanted
    assert "-e ." in pip_section
    # Binder / conda users get the CPU build of torch, not PyPI's CUDA wheel
    assert "--extra-index-url https://download.pytorch.org/whl/cpu" in pip_section
    assert pip_section.index("--extra-index-url https://download.pytorch.org/whl/cpu") < \
        pip_section.index("torch==2.13.0")


def test_makefile_installs_pinned_torch_first():
    makefile = (ROOT / "Makefile").read_text()
    torch_at = makefile.index("$(TORCH)\n")
    assert "TORCH  := torch==2.13.0" in makefile
    assert torch_at < makefile.index("-e '.[dev]'")


def test_console_script_has_help_for_every_subcommand():
    from dg3dlab.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"pairs", "degrade", "compare", "curation-table", "samples", "demo", "info"} <= set(sub.choices)
    for name in sub.choices:
        out = subprocess.run([sys.executable, "-m", "dg3dlab.cli", name, "--help"],
                             capture_output=True, text=True)
        assert out.returncode == 0 and "usage: dg3dlab " + name in out.stdout
