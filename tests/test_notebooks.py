"""The teaching notebooks are committed without outputs, plot into headless-safe widgets, and the
3-D viewer picks its backend as documented.

Every ``notebooks/*.ipynb`` is *executed* (smoke mode, once) by tests/test_book.py, which builds the
offline gallery from the executed notebooks and checks each page. Notebooks are found with a glob
rather than ``git ls-files`` so the tests also run from an sdist or a Binder copy without git.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import trimesh

from dg3dlab.viz.headless import egl_available

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted(p for p in (REPO / "notebooks").rglob("*.ipynb") if ".ipynb_checkpoints" not in p.parts)
NB_IDS = [p.relative_to(REPO / "notebooks").as_posix() for p in NOTEBOOKS]


def test_there_are_notebooks():
    assert NOTEBOOKS, "no notebooks/*.ipynb found"


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=NB_IDS)
def test_notebook_is_committed_without_outputs(notebook):
    nb = json.loads(notebook.read_text(encoding="utf-8"))
    dirty = [i for i, cell in enumerate(nb["cells"]) if cell["cell_type"] == "code"
             and (cell.get("outputs") or cell.get("execution_count") is not None)]
    assert not dirty, f"{notebook.name}: code cells {dirty} have outputs or execution counts; strip them"
    assert "widgets" not in nb.get("metadata", {}), f"{notebook.name}: saved widget state; strip it"


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=NB_IDS)
def test_notebook_plots_into_headless_safe_output_widgets(notebook):
    # A widget-capturing cell now and then stalls a headless nbclient run until the cell timeout
    # (03_token_matching: 120 s, and "forever" once, in 2 of 4 runs; 0 of 3 with widget_output).
    code = "".join(c["source"] if isinstance(c["source"], str) else "".join(c["source"])
                   for c in json.loads(notebook.read_text(encoding="utf-8"))["cells"]
                   if c["cell_type"] == "code")
    assert not re.search(r"widgets\.Output\(", code), f"{notebook.name}: use viz.viewer.widget_output()"
    assert not re.search(r"clear_output\(\s*wait\s*=\s*True", code), notebook.name


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=NB_IDS)
def test_notebook_figures_fit_a_laptop_screen(notebook):
    # JupyterLab at 1280 px with the file browser open has 818–833 px for an output; a wider
    # picture is scaled down with its text (tests/test_live_lab.py measures it in a live lab).
    code = "".join(c["source"] if isinstance(c["source"], str) else "".join(c["source"])
                   for c in json.loads(notebook.read_text(encoding="utf-8"))["cells"]
                   if c["cell_type"] == "code")
    widths = [float(w) for w in re.findall(r"figsize=\(\s*([0-9.]+)\s*[,*]", code)]
    assert all(w <= 8.0 for w in widths), f"{notebook.name}: figure widths {widths} in (≤ 8 at 100 dpi)"
    assert not re.search(r"figsize=\(\s*[0-9.]+\s*\*", code), f"{notebook.name}: a width that grows with a count"
    views = [int(w) for w in re.findall(r"window_size=\(\s*(\d+)", code)]
    assert all(w <= 800 for w in views), f"{notebook.name}: 3-D view widths {views} px (≤ 800)"


def test_widget_output_passes_output_through_when_headless(monkeypatch, capsys):
    from dg3dlab.viz import viewer

    monkeypatch.setenv("DG3DLAB_STATIC", "1")
    out = viewer.widget_output()
    with out:
        print("seen in the cell")
    out.clear_output()
    assert "seen in the cell" in capsys.readouterr().out and out.outputs == ()
    monkeypatch.setenv("DG3DLAB_STATIC", "0")
    monkeypatch.setenv("DG3DLAB_SMOKE", "0")
    monkeypatch.setattr(viewer, "pick_backend", lambda: "html")   # as in a live JupyterLab
    assert type(viewer.widget_output()).__name__ == "Output"


# ------------------------------------------------------------------------------ viewer

def test_pick_backend_is_static_under_smoke_and_static_flags(monkeypatch):
    from dg3dlab.viz import viewer

    monkeypatch.setattr(viewer, "_in_ipykernel", lambda: True)        # as if inside a live kernel
    monkeypatch.delenv("PYTEST_CURRENT_TEST", raising=False)
    monkeypatch.delenv("DG3DLAB_VIEWER", raising=False)
    monkeypatch.setenv("JPY_SESSION_NAME", "/lab/notebook.ipynb")
    for flag in ("DG3DLAB_SMOKE", "DG3DLAB_STATIC"):
        monkeypatch.setenv(flag, "1")
        assert viewer.pick_backend() == "static"
        monkeypatch.delenv(flag)
    assert viewer.pick_backend() == "k3d"
    monkeypatch.setenv("DG3DLAB_VIEWER", "k3d")      # a live lab in smoke mode (tests/test_live_lab.py)
    monkeypatch.setenv("DG3DLAB_SMOKE", "1")
    assert viewer.pick_backend() == "k3d"
    monkeypatch.setenv("DG3DLAB_STATIC", "1")        # ... but DG3DLAB_STATIC=1 wins over any choice
    assert viewer.pick_backend() == "static"


def test_pick_backend_rules(monkeypatch):
    from dg3dlab.viz import viewer

    for flag in ("DG3DLAB_SMOKE", "DG3DLAB_STATIC", "DG3DLAB_VIEWER"):
        monkeypatch.delenv(flag, raising=False)
    assert viewer.pick_backend() == "static"                         # plain pytest: no kernel
    monkeypatch.setattr(viewer, "_in_ipykernel", lambda: True)
    assert viewer.pick_backend() == "static"                         # ... and under pytest/nbmake
    monkeypatch.delenv("PYTEST_CURRENT_TEST", raising=False)
    monkeypatch.delenv("JPY_SESSION_NAME", raising=False)
    assert viewer.pick_backend() == "static"                         # nbclient / nbconvert: no server
    monkeypatch.setenv("JPY_SESSION_NAME", "/lab/notebook.ipynb")    # a kernel JupyterLab started
    assert viewer.pick_backend() == "k3d"
    monkeypatch.setenv("DG3DLAB_VIEWER", "nonsense")
    with pytest.raises(ValueError, match="DG3DLAB_VIEWER"):
        viewer.pick_backend()


@pytest.mark.skipif(not egl_available() and os.environ.get("DG3DLAB_REQUIRE_EGL") != "1",
                    reason="libEGL cannot be loaded: no headless OpenGL for VTK here")
def test_show_static_renders_rows_and_overlays_in_a_subprocess():
    code = textwrap.dedent("""
        import numpy as np, trimesh
        from dg3dlab.viz.viewer import show
        box = trimesh.creation.box((0.5, 0.4, 0.3)); sphere = trimesh.creation.icosphere(2, radius=0.25)
        for layout in ("row", "overlay"):
            pl = show([box, sphere], labels=["box", "sphere"], layout=layout, window_size=(240, 120),
                      backend="static")
            img = np.asarray(pl.last_image)
            pl.close()
            assert img.shape == (120, 240, 3), img.shape
            assert (img < 250).any(axis=2).mean() > 0.05, "nothing drawn"
            if layout == "row":   # one panel per mesh: both halves show something
                assert (img[:, :120] < 250).any() and (img[:, 120:] < 250).any()
        print("ok")
    """)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=180)
    assert out.returncode == 0, f"stdout:{out.stdout}\nstderr:{out.stderr[-3000:]}"
    assert out.stdout.strip().endswith("ok")


def test_show_and_export_reject_bad_arguments(tmp_path):
    from dg3dlab.viz.viewer import export_html, show

    box, sphere = trimesh.creation.box((0.5, 0.4, 0.3)), trimesh.creation.icosphere(2, radius=0.25)
    with pytest.raises(ValueError, match="layout"):
        export_html([box], tmp_path / "x.html", layout="grid")
    with pytest.raises(ValueError, match="labels"):
        export_html([box, sphere], tmp_path / "x.html", labels=["only one"])
    with pytest.raises(ValueError, match="backend"):
        show([box], backend="trame")
    with pytest.raises(TypeError):
        export_html(["not a mesh"], tmp_path / "x.html")
    assert not list(tmp_path.iterdir())
