"""The exported offline 3-D page really draws in a browser: headless Chromium, software WebGL.

Skipped where no Chromium is installed (Debian ``chromium``, installed by scripts/system_deps.sh),
unless ``DG3DLAB_REQUIRE_BROWSER=1`` (set by .ci/run), where a missing browser fails the test.
"""

from __future__ import annotations

import os
import shutil
import subprocess

import numpy as np
import pytest
import trimesh
from PIL import Image

from dg3dlab.viz.viewer import export_html

BROWSER = next((shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)


def _screenshot(page, png, extra=()):
    cmd = [BROWSER, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
           "--enable-unsafe-swiftshader", "--window-size=640,480", "--virtual-time-budget=4000",
           f"--screenshot={png}", *extra, page.as_uri()]
    subprocess.run(cmd, capture_output=True, timeout=120, check=True)
    return np.asarray(Image.open(png).convert("RGB")).astype(int)


@pytest.fixture
def browser():
    if BROWSER is None:
        if os.environ.get("DG3DLAB_REQUIRE_BROWSER") == "1":
            pytest.fail("no chromium found, and DG3DLAB_REQUIRE_BROWSER=1")
        pytest.skip("no chromium installed (Debian package `chromium`)")
    return BROWSER


def test_exported_scene_draws_the_mesh_with_webgl(browser, tmp_path):
    page = export_html([trimesh.creation.icosphere(3, radius=0.4)], tmp_path / "scene.html",
                       colors=["tomato"], labels=["sphere"])
    shot = _screenshot(page, tmp_path / "shot.png")
    red = (shot[..., 0] > shot[..., 1] + 40) & (shot[..., 0] > 120)
    assert red.mean() > 0.05, "the WebGL canvas shows no mesh"
    rows, cols = np.nonzero(red)
    # one round blob in the middle of the view, lit (several shades), not a flat fill
    assert abs(rows.mean() - shot.shape[0] / 2) < 60 and abs(cols.mean() - shot.shape[1] / 2) < 60
    assert abs((rows.max() - rows.min()) - (cols.max() - cols.min())) < 12
    assert len(np.unique(shot[red][:, 0] // 8)) > 4

    # negative control: the same page without WebGL shows only the (dark red) one-line error text
    blank = _screenshot(page, tmp_path / "blank.png", ["--disable-webgl", "--disable-3d-apis"])
    assert ((blank[..., 0] > blank[..., 1] + 40) & (blank[..., 0] > 120)).mean() < 0.01
    assert (blank < 250).any(axis=2).mean() < 0.02
