"""Library plots leave the process's matplotlib state alone: no backend switch, no pyplot
figure registry, no rcParams change (a notebook's inline plots keep working after them)."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "dg3dlab"


def test_no_library_module_touches_global_matplotlib_state():
    offences = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            if any(n.startswith("matplotlib.pyplot") or n == "matplotlib.rcParams"
                   or n == "matplotlib.use" for n in names):
                offences.append(f"{path.name}:{node.lineno} imports pyplot / rcParams / use")
            if isinstance(node, ast.Attribute) and node.attr in ("use", "rcParams", "rc") \
                    and isinstance(node.value, ast.Name) and node.value.id in ("matplotlib", "mpl"):
                offences.append(f"{path.name}:{node.lineno} matplotlib.{node.attr}")
    assert not offences, offences


def test_a_library_plot_keeps_the_backend_and_rcparams(tmp_path):
    # in a fresh process whose backend the "notebook" chose, draw a library figure
    code = f"""
import matplotlib
matplotlib.use("svg")
import copy, sys
before = copy.deepcopy(dict(matplotlib.rcParams))
from dg3dlab.bench.common import BenchRow
from dg3dlab.bench.suite import plot_bench
rows = [BenchRow("fps", 0.004, "torch", 0.4, 2048).as_dict()]
plot_bench({{"rows": rows, "scaling": {{"M": {{"values": [64, 128], "seconds": [0.01, 0.02],
            "loglog_slope": 1.0}}}}}}, {str(tmp_path / "b.png")!r})
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
changed = [k for k, v in matplotlib.rcParams.items() if before[k] != v]
assert not changed, changed
assert "matplotlib.pyplot" not in sys.modules or not sys.modules["matplotlib.pyplot"].get_fignums()
"""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"
