"""Build the executed gallery of the notebooks: a static, offline HTML site in out/book/.

    .venv/bin/python scripts/build_book.py [--smoke] [--out out/book]      (make book [SMOKE=1])

Every ``notebooks/*.ipynb`` (not ``notebooks/solutions/``) runs top to bottom with nbclient, with
``notebooks/`` as the working directory (as scripts/time_notebooks.py runs them), classroom mode
unless ``--smoke`` (``DG3DLAB_SMOKE=1``). Each becomes one HTML page (nbconvert's ``lab``
template) beside an ``index.html`` that links every page with its title and run time, and a
``book.json`` with the same facts. One progress line per notebook; a failing cell stops the build
with one line naming the notebook and the cell, exit status 1, and the previous book untouched:
the site is written to a temporary folder beside ``--out`` and renamed onto it at the end.

Offline by construction (docs/notebooks.md has the measurements):

* 3-D views are the viewer's static pictures (``DG3DLAB_STATIC=1``; smoke mode forces them
  anyway), figures are PNGs inlined as ``data:`` URIs, the CSS is inlined by nbconvert.
* The ``lab`` template's ``<script src>`` tags for require.js and MathJax, its mermaid loader and
  its widget-manager loader (all CDN URLs) are left out; math (``$…$``, ``$$…$$``) is turned into
  MathML at build time (latex2mathml), which browsers draw natively.
* Widgets (sliders) need a live kernel: their outputs become a one-line note.
* A page that still references an http(s) script, stylesheet, import or image fails the build.
"""

from __future__ import annotations

import argparse
import copy
import html
import json
import os
import re
import shutil
import sys
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = REPO / "notebooks"
DEFAULT_OUT = REPO / "out" / "book"
WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"
WIDGET_NOTE = ('<p class="book-widget"><em>An interactive control stands here: it needs a running '
               'kernel, so open the notebook in JupyterLab (<code>make lab</code>) to use it.</em></p>')

# The lab template without anything it would fetch: no require.js, MathJax, mermaid or widget
# manager (all from a CDN), plus a bar linking back to the index.
PAGE_TEMPLATE = """{%- extends 'index.html.j2' -%}
{%- block html_head_js -%}{%- endblock html_head_js -%}
{%- block jupyter_widgets -%}{%- endblock jupyter_widgets -%}
{%- block html_head_js_mathjax -%}{%- endblock html_head_js_mathjax -%}
{%- block html_head_js_mermaidjs -%}{%- endblock html_head_js_mermaidjs -%}
{%- block html_head_css -%}
<style type="text/css">
nav.book-nav { font: 14px/1.4 system-ui, sans-serif; padding: 8px 16px; margin-bottom: 8px;
               border-bottom: 1px solid #ddd; background: #fafafa; }
nav.book-nav a { margin-right: 1em; }
math[display="block"] { display: block; margin: 0.6em 0; }
p.book-widget { color: #555; }
</style>
{%- endblock html_head_css -%}
{%- block body_header -%}
{{ super() }}
{{ resources.book_nav }}
{%- endblock body_header -%}
"""

# What would make a page fetch something: a script, stylesheet, image or frame from http(s), a CSS
# @import or url(), a JavaScript import(). Plain hyperlinks (<a href>) are fine.
EXTERNAL = re.compile(
    r"""<(?:script|img|iframe|embed|source|audio|video)\b[^>]*\bsrc\s*=\s*["']?\s*(?:https?:)?//"""
    r"""|<link\b[^>]*\bhref\s*=\s*["']?\s*(?:https?:)?//"""
    r"""|@import\s+(?:url\()?\s*["']?\s*(?:https?:)?//"""
    r"""|url\(\s*["']?\s*(?:https?:)?//"""
    r"""|\bimport\s*\(\s*["'`]\s*(?:https?:)?//""", re.I)


class BookError(RuntimeError):
    """A notebook failed (or a page is not offline): the message is one line."""


@dataclass
class Page:
    """One executed notebook in the book."""

    notebook: str       # file name, e.g. 00_quickstart.ipynb
    page: str           # its HTML page, e.g. 00_quickstart.html
    title: str          # the first heading, as plain text
    seconds: float      # wall time of the run
    attempt: int        # runs it took (a lost kernel reply earns another)


# ------------------------------------------------------------------------------ notebooks

def read_notebook(path: Path):
    """``nbformat.read`` (version 4) without the warning about cells lacking ids: this copy gets
    them, the file is left as it is."""
    import nbformat
    from nbformat.validator import MissingIDFieldWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MissingIDFieldWarning)
        return nbformat.read(path, as_version=4)


def notebook_paths(folder: Path = NOTEBOOKS) -> list[Path]:
    """The notebooks of the book, in order: ``folder/*.ipynb`` (not sub-folders)."""
    return sorted(p for p in Path(folder).glob("*.ipynb") if p.is_file())


def plain_title(markdown_heading: str) -> str:
    """A heading's text without markdown: ``# 03 · Token $i$`` → ``03 · Token i``."""
    text = re.sub(r"^#+\s*", "", markdown_heading.strip())
    text = re.sub(r"[`*$]|\\\(|\\\)", "", text)
    return re.sub(r"\s+", " ", text).strip()


def notebook_title(nb) -> str:
    """The first markdown heading of ``nb`` (a NotebookNode or a path), as plain text."""
    if isinstance(nb, (str, os.PathLike)):
        path, nb = Path(nb), read_notebook(Path(nb))
    else:
        path = None
    for cell in nb.cells:
        if cell.cell_type == "markdown":
            for line in cell.source.splitlines():
                if line.lstrip().startswith("#"):
                    return plain_title(line)
    return path.stem if path is not None else "notebook"


def _cell_label(nb, index: int) -> str:
    """``cell 7 of 21 ("first line…")`` for messages."""
    src = nb.cells[index].source.strip().splitlines() if 0 <= index < len(nb.cells) else []
    first = (src[0][:60] + ("…" if len(src[0]) > 60 or len(src) > 1 else "")) if src else ""
    return f"cell {index + 1} of {len(nb.cells)}" + (f' ("{first}")' if first else "")


def execute(path: Path, cell_timeout: int = 300, attempts: int = 3):
    """Run ``path`` top to bottom in ``notebooks/``; returns (executed notebook, seconds, attempt).

    A cell past ``cell_timeout`` is taken for the known
    lost-reply race of jupyter_client / nbclient and the notebook runs again, ``attempts`` times
    at most. Any failure raises :class:`BookError` with one line naming the notebook and the cell.
    """
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError, CellTimeoutError

    for attempt in range(1, attempts + 1):
        nb = read_notebook(path)
        current = {"index": -1}

        def on_start(cell, cell_index, _current=current):
            _current["index"] = cell_index

        client = NotebookClient(nb, timeout=cell_timeout, kernel_name="python3",
                                store_widget_state=False, on_cell_start=on_start,
                                # the kernel's TCP warning, once per notebook, is noise here
                                extra_arguments=["--IPKernelApp.log_level=ERROR"],
                                resources={"metadata": {"path": str(path.parent)}})
        t0 = time.perf_counter()
        try:
            client.execute()
            return nb, time.perf_counter() - t0, attempt
        except CellTimeoutError:
            print(f"{path.stem}: {_cell_label(nb, current['index'])} ran past {cell_timeout} s "
                  f"(attempt {attempt})", file=sys.stderr, flush=True)
            continue
        except CellExecutionError as err:
            value = (str(err.evalue).strip().splitlines() or [""])[0][:200]
            raise BookError(f"{path.name}: {_cell_label(nb, current['index'])} failed: "
                            f"{err.ename}: {value}") from None
        except Exception as err:   # the kernel died, would not start, …
            first = (str(err).strip().splitlines() or [""])[0][:200]
            raise BookError(f"{path.name}: {_cell_label(nb, current['index'])}: "
                            f"{type(err).__name__}: {first}") from None
    raise BookError(f"{path.name}: {_cell_label(nb, current['index'])} ran past {cell_timeout} s "
                    f"in all {attempts} attempts")


# ------------------------------------------------------------------------------ HTML

def tex_to_mathml(tex: str, display: bool = False) -> str:
    """MathML for ``tex``; the escaped TeX in a <code> if latex2mathml cannot read it."""
    from latex2mathml.converter import convert

    try:
        mathml = convert(tex.strip(), display="block" if display else "inline")
        # HTML needs no namespace on <math>; without it the heading anchors (ElementTree) keep
        # the element's name as it is instead of writing ``ns0:math``
        return re.sub(r'^<math xmlns="[^"]*"', "<math", mathml)
    except Exception:   # a construct latex2mathml lacks: show the source rather than fail
        code = f"<code>{html.escape(tex.strip(), quote=False)}</code>"
        return f"<div>{code}</div>" if display else code


def _exporter():
    """nbconvert's HTMLExporter (``lab`` template) with :data:`PAGE_TEMPLATE` and MathML math."""
    from jinja2 import DictLoader, pass_context
    from nbconvert import HTMLExporter
    from nbconvert.filters.markdown_mistune import IPythonRenderer, MarkdownWithMath

    class MathMLRenderer(IPythonRenderer):
        """nbconvert's markdown renderer, math as MathML instead of text for MathJax."""

        def block_math(self, body: str) -> str:
            """``$$…$$`` → block MathML."""
            return tex_to_mathml(body, display=True)

        def inline_math(self, body: str) -> str:
            """``$…$`` → inline MathML."""
            return tex_to_mathml(body)

        def latex_environment(self, name: str, body: str) -> str:
            """``\\begin{name}…\\end{name}`` → block MathML."""
            return tex_to_mathml(f"\\begin{{{name}}}{body}\\end{{{name}}}", display=True)

    class BookExporter(HTMLExporter):
        """HTMLExporter whose markdown filter renders math as MathML."""

        @pass_context
        def markdown2html(self, context, source):
            """As nbconvert's, with :class:`MathMLRenderer`."""
            cell = context.get("cell", {})
            renderer = MathMLRenderer(escape=False, attachments=cell.get("attachments", {}),
                                      embed_images=self.embed_images,
                                      path=context.get("resources", {}).get("metadata", {}).get("path", ""),
                                      anchor_link_text=self.anchor_link_text,
                                      exclude_anchor_links=self.exclude_anchor_links, **self.lexer_options)
            return MarkdownWithMath(renderer=renderer).render(source)

    return BookExporter(template_name="lab", template_file="book.html.j2", embed_images=True,
                        extra_loaders=[DictLoader({"book.html.j2": PAGE_TEMPLATE})])


def _replace_widgets(nb) -> None:
    """Widget views need a kernel: replace each by :data:`WIDGET_NOTE` (only in this copy)."""
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            if WIDGET_VIEW in out.get("data", {}):
                out["data"] = {"text/html": WIDGET_NOTE}
                out.get("metadata", {}).pop(WIDGET_VIEW, None)


def external_references(page: str) -> list[str]:
    """Snippets of ``page`` that would make a browser fetch from http(s) (see :data:`EXTERNAL`)."""
    return [page[max(0, m.start() - 20):m.end() + 60] for m in EXTERNAL.finditer(page)]


def _nav(pages: list[Page], i: int, mode: str) -> str:
    links = ['<a href="index.html">↑ all notebooks</a>']
    if i > 0:
        links.append(f'<a href="{pages[i - 1].page}">← {html.escape(pages[i - 1].notebook)}</a>')
    if i + 1 < len(pages):
        links.append(f'<a href="{pages[i + 1].page}">{html.escape(pages[i + 1].notebook)} →</a>')
    p = pages[i]
    return (f'<nav class="book-nav">{" ".join(links)}<span>{html.escape(p.notebook)} ran top to '
            f'bottom in {p.seconds:.1f} s ({mode} mode)</span></nav>')


def render_page(nb, title: str, nav: str, folder: Path = NOTEBOOKS) -> str:
    """The HTML page of an executed notebook ``nb`` (outputs inlined, nothing fetched); images
    that its markdown names are read relative to ``folder`` and inlined too."""
    nb = copy.deepcopy(nb)
    nb.metadata["title"] = title
    nb.metadata.pop("widgets", None)
    _replace_widgets(nb)
    body, _ = _exporter().from_notebook_node(
        nb, resources={"metadata": {"name": title, "path": str(folder)}, "book_nav": nav})
    return body


def render_index(pages: list[Page], mode: str, commit: str, date: str) -> str:
    """``index.html``: every page with its title and run time."""
    rows = "\n".join(
        f'<tr><td><a href="{p.page}">{html.escape(p.title)}</a><br><small>{html.escape(p.notebook)}'
        f'</small></td><td class="t">{p.seconds:.1f} s</td></tr>' for p in pages)
    total = sum(p.seconds for p in pages)
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1.0">
<title>dg3dlab notebooks, executed ({mode} mode)</title>
<style>
body {{ font: 16px/1.5 system-ui, sans-serif; max-width: 52em; margin: 2em auto; padding: 0 1em; }}
table {{ border-collapse: collapse; width: 100%; }}
td, th {{ border-bottom: 1px solid #ddd; padding: 0.5em; text-align: left; vertical-align: top; }}
td.t, th.t {{ text-align: right; white-space: nowrap; }}
small {{ color: #666; }}
</style>
</head>
<body>
<h1>dg3dlab notebooks, executed</h1>
<p>Every notebook run top to bottom in <strong>{mode}</strong> mode{' (<code>DG3DLAB_SMOKE=1</code>)' if mode == 'smoke' else ''},
with its figures and 3-D views as pictures; sliders and the live 3-D view need JupyterLab
(<code>make lab</code>). Commit {html.escape(commit)}, {html.escape(date)}; {total:.0f} s in all.
Nothing on these pages is fetched from the network.</p>
<table>
<tr><th>notebook</th><th class="t">run time</th></tr>
{rows}
</table>
</body>
</html>
"""


# ------------------------------------------------------------------------------ build

def _swap_in(tmp: Path, out: Path) -> None:
    """Rename the finished ``tmp`` folder onto ``out`` (the old book out of the way first)."""
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, old / out.name)
    try:
        os.replace(tmp, out)
    except BaseException:
        if old is not None:
            os.replace(old / out.name, out)   # the previous book back where it was
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def build(out: Path = DEFAULT_OUT, smoke: bool = False, notebooks: list[Path] | None = None,
          cell_timeout: int = 300, attempts: int = 3, log=print) -> list[Page]:
    """Execute ``notebooks`` (default :func:`notebook_paths`) and write the book to ``out``.

    Sets ``DG3DLAB_SMOKE`` (``1`` with ``smoke``, else ``0``) and ``DG3DLAB_STATIC=1`` in this
    process's environment, which the kernels inherit. Raises :class:`BookError`; then
    ``out`` is as it was.
    """
    from dg3dlab.core.atomic import atomic_write_text
    from dg3dlab.core.provenance import git_commit

    mode = "smoke" if smoke else "classroom"
    os.environ["DG3DLAB_SMOKE"] = "1" if smoke else "0"
    os.environ["DG3DLAB_STATIC"] = "1"        # pictures: a k3d view would be blank offline
    os.environ.pop("JPY_SESSION_NAME", None)
    paths = notebook_paths() if notebooks is None else [Path(p) for p in notebooks]
    if not paths:
        raise BookError("no notebooks to build")
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        pages, executed = [], []
        for path in paths:
            nb, seconds, attempt = execute(path, cell_timeout, attempts)
            pages.append(Page(path.name, path.stem + ".html", notebook_title(nb), round(seconds, 1), attempt))
            executed.append(nb)
            log(f"{path.stem:<40s} {seconds:7.1f} s ({mode})")
        for i, (page, nb, path) in enumerate(zip(pages, executed, paths)):
            doc = render_page(nb, page.title, _nav(pages, i, mode), path.parent)
            bad = external_references(doc)
            if bad:
                raise BookError(f"{page.notebook}: the page would fetch from the network: {bad[0]!r}")
            atomic_write_text(tmp / page.page, doc)
        date = time.strftime("%Y-%m-%d %H:%M")
        atomic_write_text(tmp / "index.html", render_index(pages, mode, git_commit(), date))
        atomic_write_text(tmp / "book.json", json.dumps(
            {"mode": mode, "commit": git_commit(), "date": date,
             "pages": [asdict(p) for p in pages]}, indent=1))
        os.chmod(tmp, 0o755)
        _swap_in(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return pages


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module doc."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="DG3DLAB_SMOKE=1 (what CI builds)")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="the book's folder (default out/book)")
    ap.add_argument("--notebooks", default=str(NOTEBOOKS), help="folder of the *.ipynb to run")
    ap.add_argument("--cell-timeout", type=int, default=300, help="seconds one cell may take")
    ap.add_argument("--attempts", type=int, default=3, help="runs of a notebook whose cell timed out")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(REPO))
    t0 = time.perf_counter()
    try:
        pages = build(Path(args.out), args.smoke, notebook_paths(Path(args.notebooks)),
                      args.cell_timeout, args.attempts)
    except BookError as err:
        print(f"build_book: {err}", file=sys.stderr, flush=True)
        return 1
    print(f"{len(pages)} pages in {args.out} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
