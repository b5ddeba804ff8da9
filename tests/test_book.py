"""`make book`: every notebook executed into an offline HTML page, linked from an index.

Every notebook is executed here, once: the book is built (smoke mode, ``scripts/build_book.py --smoke`` in a child process, into a
temporary folder) and read three ways: the index links every notebook with its title and run
time; each page has its notebook's title, an inlined figure and no http(s) script, stylesheet or
import; and in headless Chromium (the DevTools-over-a-pipe driver of tests/test_viewer_browser.py)
each page loads, requests nothing but ``file:`` / ``data:`` / ``blob:``, and its first picture is
not blank. The browser part skips where no Chromium is installed unless
``DG3DLAB_REQUIRE_BROWSER=1``. A failing notebook stops a build with one line naming the cell.
"""

from __future__ import annotations

import base64
import html
import importlib.util
import io
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dg3dlab.viz.headless import egl_available
from test_viewer_browser import _ink, browser  # noqa: F401  (``browser``: the Chromium fixture)

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "build_book.py"
_spec = importlib.util.spec_from_file_location("build_book", SCRIPT)
build_book = sys.modules.setdefault("build_book", importlib.util.module_from_spec(_spec))
_spec.loader.exec_module(build_book)

NOTEBOOKS = build_book.notebook_paths()
LOCAL = ("file:", "data:", "blob:", "about:")
# What would fetch from the network; plain hyperlinks (<a href>) may point anywhere.
FETCHES = {
    "<script src=http…>": re.compile(r"""<script\b[^>]*\bsrc\s*=\s*["']?\s*(?:https?:)?//""", re.I),
    "<link href=http…>": re.compile(r"""<link\b[^>]*\bhref\s*=\s*["']?\s*(?:https?:)?//""", re.I),
    "@import url(http…)": re.compile(r"""@import\s+(?:url\()?\s*["']?\s*(?:https?:)?//""", re.I),
    "import(http…)": re.compile(r"""\bimport\s*\(\s*["'`]\s*(?:https?:)?//""", re.I),
    "<img src=http…>": re.compile(r"""<img\b[^>]*\bsrc\s*=\s*["']?\s*(?:https?:)?//""", re.I),
}
needs_egl = pytest.mark.skipif(not egl_available() and os.environ.get("DG3DLAB_REQUIRE_EGL") != "1",
                               reason="libEGL cannot be loaded: no headless OpenGL for the 3-D pictures")


def _child_env() -> dict:
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "JPY_SESSION_NAME")}


@pytest.fixture(scope="module")
def book(tmp_path_factory) -> Path:
    """The book, built once in smoke mode; its progress lines are checked here."""
    out = tmp_path_factory.mktemp("book") / "book"
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, str(SCRIPT), "--smoke", "--out", str(out)], cwd=REPO,
                         env=_child_env(), capture_output=True, text=True, timeout=900)
    seconds = time.perf_counter() - t0
    assert run.returncode == 0, f"build failed (rc={run.returncode}):\n{run.stdout[-4000:]}\n{run.stderr[-4000:]}"
    print(f"smoke book built in {seconds:.0f} s:\n{run.stdout}")
    progress = [line for line in run.stdout.splitlines() if re.search(r"\d\.\d s \(smoke\)$", line)]
    assert [line.split()[0] for line in progress] == [p.stem for p in NOTEBOOKS], run.stdout
    assert not [p for p in out.parent.iterdir() if p.name != "book"], "temporary folders left behind"
    return out


def test_there_are_notebooks_and_no_solutions_in_the_book():
    assert len(NOTEBOOKS) >= 8
    assert all(p.parent == REPO / "notebooks" for p in NOTEBOOKS)


@pytest.mark.slow
@needs_egl
def test_index_links_every_notebook_with_title_and_time(book):
    index = (book / "index.html").read_text(encoding="utf-8")
    rows = re.findall(r"<tr>(.*?)</tr>", index, re.S)
    for nb in NOTEBOOKS:
        row = next((r for r in rows if f'href="{nb.stem}.html"' in r), None)
        assert row is not None, f"index.html does not link {nb.stem}.html"
        assert html.escape(build_book.notebook_title(nb)) in row
        assert re.search(r">\d+\.\d s<", row), row
    manifest = json.loads((book / "book.json").read_text())
    assert manifest["mode"] == "smoke"
    assert [p["notebook"] for p in manifest["pages"]] == [nb.name for nb in NOTEBOOKS]


@pytest.mark.slow
@needs_egl
@pytest.mark.parametrize("nb", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_page_has_title_figures_and_fetches_nothing(book, nb):
    page = (book / f"{nb.stem}.html").read_text(encoding="utf-8")
    title = build_book.notebook_title(nb)
    assert f"<title>{html.escape(title, quote=False)}</title>" in page
    assert re.search(r"""<img\b[^>]*\bsrc=["']data:image/""", page), "no inlined figure"
    # No cell wrote to stderr (a warning box in a student's notebook): the CSS names the class,
    # an output element carries it as an attribute in double quotes.
    boxes = [m.start() for m in re.finditer(r'data-mime-type="application/vnd\.jupyter\.stderr"', page)]
    assert not boxes, f"stderr output: {re.sub(r'<[^>]+>', '', page[boxes[0]:boxes[0] + 600])[:300]!r}"
    for what, pattern in FETCHES.items():
        hit = pattern.search(page)
        assert hit is None, f"{what}: {page[hit.start():hit.end() + 80]!r}"
    source = json.loads(nb.read_text(encoding="utf-8"))
    prose = "".join("".join(c["source"]) for c in source["cells"] if c["cell_type"] == "markdown")
    if re.search(r"\$[^$\s][^$]*\$", prose):
        assert "<math" in page, "the notebook's math is not rendered as MathML"


OUTPUT_PX = 818   # a notebook output's width in JupyterLab at 1280 px with the file browser open (scroll bar beside)


@pytest.mark.slow
@needs_egl
@pytest.mark.parametrize("nb", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_every_picture_fits_a_laptop_screen(book, nb):
    # A wider picture is scaled down in the lab, its text with it (docs/notebooks.md);
    # tests/test_live_lab.py measures the live layout, 3-D views included.
    page = (book / f"{nb.stem}.html").read_text(encoding="utf-8")
    sources = re.findall(r"""<img\b[^>]*\bsrc=["']data:image/png;base64,([^"']+)["']""", page)
    assert sources, "no picture"
    widths = [Image.open(io.BytesIO(base64.b64decode(src))).size[0] for src in sources]
    assert max(widths) <= OUTPUT_PX, f"picture widths {widths} px: wider than a {OUTPUT_PX}-px output"


def _picture(src: str) -> np.ndarray:
    """RGB of a data: URI image, composited on white."""
    assert src.startswith("data:image/"), src[:80]
    data = base64.b64decode(src.split(",", 1)[1])
    img = Image.open(io.BytesIO(data)).convert("RGBA")
    white = Image.new("RGBA", img.size, "white")
    return np.asarray(Image.alpha_composite(white, img).convert("RGB")).astype(int)


PAGE_FACTS = """(() => {
  const imgs = [...document.images];
  const first = document.querySelector('.jp-OutputArea-output img') || imgs[0];
  return {title: document.title, images: imgs.length,
          decoded: imgs.filter(i => i.complete && i.naturalWidth > 0).length,
          first: first ? first.src : null, math: document.querySelectorAll('math').length,
          links: [...document.querySelectorAll('a[href$=".html"]')].map(a => a.getAttribute('href'))};
})()"""


@pytest.mark.slow
@needs_egl
def test_pages_load_offline_in_a_browser_and_show_pictures(book, browser):  # noqa: F811
    problems = []
    for name in ["index"] + [nb.stem for nb in NOTEBOOKS]:
        url = (book / f"{name}.html").as_uri()
        s = browser.open(url)
        browser.wait_until(s, f"location.href === {json.dumps(url)} && document.readyState === 'complete'")
        browser.pump(0.5)
        facts = browser.evaluate(s, PAGE_FACTS)
        mine = [e for e in browser.events if e.get("sessionId") == s]
        requests = [e["params"]["request"]["url"] for e in mine if e.get("method") == "Network.requestWillBeSent"]
        away = [u[:100] for u in requests if not u.startswith(LOCAL)]
        errors = [e["params"] for e in mine if e.get("method") == "Runtime.exceptionThrown"]
        if not requests or requests[0] != url:
            problems.append(f"{name}: first request {requests[:1]} is not the page")
        if away or errors:
            problems.append(f"{name}: requests off file/data/blob {away}, exceptions {str(errors)[:300]}")
        if name == "index":
            missing = {f"{nb.stem}.html" for nb in NOTEBOOKS} - set(facts["links"])
            if missing:
                problems.append(f"index: no link to {sorted(missing)}")
            continue
        nb = next(p for p in NOTEBOOKS if p.stem == name)
        if facts["title"] != build_book.notebook_title(nb):
            problems.append(f"{name}: title {facts['title']!r}")
        if not facts["images"] or facts["decoded"] != facts["images"]:
            problems.append(f"{name}: {facts['decoded']} of {facts['images']} images decoded")
            continue
        ink = _ink(_picture(facts["first"])).mean()
        if ink < 0.01:
            problems.append(f"{name}: the first picture is blank ({ink:.1%} ink)")
    assert not problems, "\n".join(problems)


def test_a_failing_notebook_stops_the_build_with_one_line(tmp_path):
    import nbformat
    from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

    folder = tmp_path / "notebooks"
    folder.mkdir()
    spec = {"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}}
    nbformat.write(new_notebook(cells=[new_markdown_cell("# 00 · Fine"), new_code_cell("x = 1")],
                                metadata=spec), folder / "00_fine.ipynb")
    nbformat.write(new_notebook(cells=[new_markdown_cell("# 01 · Broken"), new_code_cell("y = 2"),
                                       new_code_cell("# divide\n1 / 0")], metadata=spec),
                   folder / "01_broken.ipynb")
    out = tmp_path / "book"
    out.mkdir()
    (out / "index.html").write_text("the previous book")
    run = subprocess.run([sys.executable, str(SCRIPT), "--smoke", "--notebooks", str(folder),
                          "--out", str(out)], cwd=REPO, env=_child_env(), capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 1
    assert run.stderr.strip() == ('build_book: 01_broken.ipynb: cell 3 of 3 ("# divide…") failed: '
                                  'ZeroDivisionError: division by zero'), run.stderr
    assert run.stdout.split()[0] == "00_fine"                        # its progress line came first
    assert (out / "index.html").read_text() == "the previous book"   # the old book is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["book", "notebooks"]
