"""A live JupyterLab, driven in headless Chromium at 1280 × 1000 px with the file browser open:
every notebook runs and fits the screen, the k3d view draws and turns at a readable rate, a slider
redraws its plot, and nothing the page asks for leaves the machine.

The DevTools-over-a-pipe driver and the ``browser`` fixture are tests/test_viewer_browser.py's.
``jupyter lab`` (this venv's) serves a temporary copy of notebooks/ beside a link to results/, with
a known token; its kernels are started by the server (``JPY_SESSION_NAME`` set,
``PYTEST_CURRENT_TEST`` removed) in smoke mode (``DG3DLAB_SMOKE=1``: the tiny models, trained on
the spot) with ``DG3DLAB_VIEWER=k3d``, which :func:`dg3dlab.viz.viewer.pick_backend` obeys before
smoke mode's static pictures, so the views are the live k3d widgets.

Skipped without Chromium (unless ``DG3DLAB_REQUIRE_BROWSER=1``) or without EGL (unless
``DG3DLAB_REQUIRE_EGL=1``).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from test_viewer_browser import _ink, browser  # noqa: F401  (``browser``: the Chromium fixture)

from dg3dlab.viz.headless import egl_available

ROOT = Path(__file__).resolve().parents[1]
JUPYTER = Path(sys.executable).parent / "jupyter"
TOKEN = "dg3dlab-live-lab-test"
VIEW = (1280, 1000)          # the lab's viewport (the driver's 640×480 is too small for a notebook)
NOTEBOOKS = sorted(p.name for p in (ROOT / "notebooks").glob("*.ipynb"))
# Run in the lab: a row view to turn (00), overlays with legends and a 2 × 2 figure under a slider
# (03), a slider and the ablation's curves (04) — about two minutes on two cores. Every notebook's
# pictures are measured in tests/test_book.py; DG3DLAB_LIVE_LAB_ALL=1 runs every notebook here
# (several minutes).
LIVE = NOTEBOOKS if os.environ.get("DG3DLAB_LIVE_LAB_ALL") == "1" else \
    ["00_quickstart.ipynb", "03_token_matching.ipynb", "04_flow_vs_diffusion.ipynb"]

needs_egl = pytest.mark.skipif(not egl_available() and os.environ.get("DG3DLAB_REQUIRE_EGL") != "1",
                               reason="libEGL cannot be loaded: no headless OpenGL for the 3-D pictures")

# JupyterLab settings for a quiet, fully rendered notebook: no news/update toasts, every cell in
# the DOM (no windowing), no autosave racing the test.
SETTINGS = {
    "@jupyterlab/apputils-extension/notification.jupyterlab-settings":
        {"fetchNews": "false", "checkForUpdates": False, "doNotDisturbMode": True},
    "@jupyterlab/notebook-extension/tracker.jupyterlab-settings": {"windowingMode": "none"},
    "@jupyterlab/docmanager-extension/plugin.jupyterlab-settings": {"autosave": False},
}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Lab:
    def __init__(self, port: int, proc: subprocess.Popen, log: Path):
        self.port, self.proc, self.log = port, proc, log
        self.base = f"http://localhost:{port}"   # the driver maps every other name (and IP literal) to NOTFOUND

    def api(self, path: str, method: str = "GET"):
        req = urllib.request.Request(f"{self.base}{path}", method=method,
                                     headers={"Authorization": f"token {TOKEN}"})
        with urllib.request.urlopen(req, timeout=5) as r:
            body = r.read()
        return json.loads(body) if body else None

    def log_tail(self, n: int = 3000) -> str:
        return self.log.read_text(errors="replace")[-n:]


@contextlib.contextmanager
def serve(tmp_path: Path, root_dir: Path, env_extra: dict):
    """``jupyter lab`` serving ``root_dir`` with this venv's kernel, ``env_extra`` in its
    environment and a quiet configuration under ``tmp_path``; yields a :class:`Lab`, then stops
    the kernels and the server."""
    if not JUPYTER.exists():
        pytest.skip("jupyter is not installed in this environment")
    settings = tmp_path / "lab-settings"
    for rel, value in SETTINGS.items():
        f = settings / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(json.dumps(value))

    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTEST_CURRENT_TEST", "DG3DLAB_SMOKE", "DG3DLAB_STATIC", "DG3DLAB_VIEWER",
                        "JPY_SESSION_NAME", "MPLBACKEND")}
    env.update(JUPYTER_CONFIG_DIR=str(tmp_path / "jupyter-config"),
               JUPYTER_RUNTIME_DIR=str(tmp_path / "jupyter-runtime"),
               JUPYTERLAB_SETTINGS_DIR=str(settings),
               JUPYTERLAB_WORKSPACES_DIR=str(tmp_path / "lab-workspaces"),
               IPYTHONDIR=str(tmp_path / "ipython"),
               OMP_NUM_THREADS=env.get("OMP_NUM_THREADS", "2"))
    env.update(env_extra)
    port = _free_port()
    log = tmp_path / "jupyter-lab.log"
    cmd = [str(JUPYTER), "lab", "--no-browser", f"--port={port}", "--ServerApp.ip=127.0.0.1",
           "--ServerApp.port_retries=0", f"--IdentityProvider.token={TOKEN}",
           f"--ServerApp.root_dir={root_dir}", "--LabApp.expose_app_in_browser=True",
           "--LabApp.news_url=None", "--LabApp.extension_manager=readonly",
           "--LabApp.check_for_updates_class=jupyterlab.handlers.announcements.NeverCheckForUpdate"]
    if os.geteuid() == 0:
        cmd.append("--allow-root")                   # containers and CI runners
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=root_dir, env=env, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    server = Lab(port, proc, log)
    try:
        end = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                pytest.fail(f"jupyter lab exited ({proc.returncode}):\n{server.log_tail()}")
            try:
                server.api("/api/status")
                break
            except OSError:
                if time.monotonic() > end:
                    pytest.fail(f"jupyter lab did not answer in 60 s:\n{server.log_tail()}")
                time.sleep(0.3)
        yield server
    finally:
        try:                                         # kernels run in their own process groups
            for k in server.api("/api/kernels") or []:
                server.api(f"/api/kernels/{k['id']}", method="DELETE")
        except (OSError, ValueError):
            pass                                     # the server is gone already: SIGTERM/SIGKILL below
        for sig, wait in ((signal.SIGTERM, 15), (signal.SIGKILL, 5)):
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                proc.wait(wait)
                break
            except subprocess.TimeoutExpired:
                continue


@pytest.fixture
def lab(tmp_path):
    """A lab on a copy of the notebooks it runs, beside a link to results/ (what their ``Path("..") /
    "results")`` finds), in smoke mode with the live k3d viewer."""
    nb = tmp_path / "notebooks"
    nb.mkdir()
    for name in LIVE:
        shutil.copy(ROOT / "notebooks" / name, nb / name)
    (tmp_path / "results").symlink_to(ROOT / "results", target_is_directory=True)
    with serve(tmp_path, nb, {"DG3DLAB_SMOKE": "1", "DG3DLAB_VIEWER": "k3d"}) as server:
        yield server


# ------------------------------------------------------------------------------ page helpers

def _panel(path: str) -> str:
    """JS: the notebook panel open on ``path``."""
    return (f"Array.from(window.jupyterapp.shell.widgets('main'))"
            f".find(w => w.context && w.context.path === {json.dumps(path)})")


def _state(path: str) -> str:
    """JS: how far a run-all got, what it printed to stderr, and whether it failed."""
    return f"""(() => {{
      const p = {_panel(path)};
      if (!p) return null;
      const kernel = p.sessionContext.session && p.sessionContext.session.kernel;
      const cells = p.content.widgets.filter(c => c.model.type === 'code');
      const q = s => Array.from(p.node.querySelectorAll(s));
      const prompts = q('.jp-CodeCell .jp-InputPrompt').map(e => e.textContent.trim());
      return {{
        status: kernel ? kernel.status : null,
        cells: cells.length,
        counted: cells.filter(c => c.model.executionCount != null).length,
        busyPrompts: prompts.filter(t => t.includes('*')).length,
        stderr: q('.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"]')
                  .map(e => e.textContent.slice(0, 500)),
        errors: q('.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.error"]')
                  .map(e => e.textContent.slice(0, 1500)),
      }};
    }})()"""


def _run_all(tools, s: str, path: str, timeout: float = 300) -> dict:
    tools.wait_until(s, f"(() => {{ const p = {_panel(path)}; const k = p && p.sessionContext.session"
                          f" && p.sessionContext.session.kernel; return !!(k && k.status === 'idle'); }})()",
                       timeout=90)
    # not awaited: the command's promise resolves only once every cell ran (minutes, on 2 cores)
    tools.evaluate(s, f"(() => {{ const p = {_panel(path)}; window.jupyterapp.shell.activateById(p.id);"
                        f" window.jupyterapp.commands.execute('notebook:run-all-cells'); return true; }})()")
    end, done_since = time.monotonic() + timeout, None
    while True:
        st = tools.evaluate(s, _state(path))
        if st["errors"]:
            return st                                          # run-all stops at an error
        finished = (st["status"] == "idle" and st["counted"] == st["cells"] and not st["busyPrompts"])
        if finished:
            done_since = done_since or time.monotonic()
            if time.monotonic() - done_since > 2.0:            # idle for 2 s: not a gap between cells
                return st
        else:
            done_since = None
        if time.monotonic() > end:
            raise TimeoutError(f"run-all of {path} did not finish in {timeout} s: {st}")
        tools.pump(0.5)


def _rect(tools, s: str, js_element: str) -> dict | None:
    """Scroll the element into view; its bounding box in CSS px (None if absent or empty)."""
    return tools.evaluate(s, f"""(() => {{
      const e = {js_element};
      if (!e) return null;
      e.scrollIntoView({{block: 'center', inline: 'center'}});
      const r = e.getBoundingClientRect();
      return r.width > 0 && r.height > 0 ? {{x: r.x, y: r.y, width: r.width, height: r.height}} : null;
    }})()""")


def _changed(a: np.ndarray, b: np.ndarray) -> float:
    if a.shape != b.shape:
        return 1.0
    return float((np.abs(a - b).max(axis=2) > 30).mean())


def _key(tools, s: str, key: str, code: int, times: int = 1) -> None:
    for _ in range(times):
        for kind in ("rawKeyDown", "keyUp"):
            tools.call("Input.dispatchKeyEvent", s, type=kind, key=key, code=key,
                         windowsVirtualKeyCode=code, nativeVirtualKeyCode=code)
        tools.pump(0.1)


def _open(tools, lab: Lab, path: str) -> str:
    s = tools.open(f"{lab.base}/lab/tree/{path}?token={TOKEN}", size=VIEW)
    tools.wait_until(s, f"!!(window.jupyterapp && {_panel(path)})", timeout=90)
    return s


K3D_CANVAS = "Array.from(document.querySelectorAll('.jp-OutputArea-output canvas'))" \
             ".sort((a, b) => b.width * b.height - a.width * a.height)[0]"


def _layout(path: str) -> str:
    """JS: how the notebook's outputs fit: the output width, how many outputs, pictures and 3-D
    views, and every misfit — an output wider than its area (a horizontal scroll bar) or than its
    cell, a picture shown narrower than it was drawn (scaled down, its text shrunk with it), an
    element with a scroll bar (content larger than its box with overflow auto/scroll)."""
    return f"""(() => {{
      const p = {_panel(path)};
      const box = e => e.getBoundingClientRect();
      const res = {{width: 0, outputs: 0, images: 0, views: 0, problems: []}};
      p.content.widgets.forEach((cell, i) => {{
        if (cell.model.type !== 'code') return;
        for (const o of cell.node.querySelectorAll('.jp-OutputArea-output')) {{
          res.outputs++;
          const cs = getComputedStyle(o);
          const inner = o.clientWidth - parseFloat(cs.paddingLeft) - parseFloat(cs.paddingRight);
          res.width = Math.max(res.width, o.clientWidth);
          if (o.scrollWidth > o.clientWidth + 1)
            res.problems.push(`cell ${{i}}: an output ${{o.scrollWidth}} px wide in ${{o.clientWidth}} px`);
          if (box(o).right > box(cell.node).right + 1)
            res.problems.push(`cell ${{i}}: an output reaches ${{Math.round(box(o).right - box(cell.node).right)}} px past its cell`);
          for (const img of o.querySelectorAll('img')) {{
            res.images++;
            if (img.naturalWidth > inner + 1)
              res.problems.push(`cell ${{i}}: a ${{img.naturalWidth}}-px picture scaled to ${{Math.round(img.width)}} px`);
          }}
          res.views += o.querySelectorAll('.k3d-target').length;
          for (const e of [o, ...o.querySelectorAll('*')]) {{
            const st = getComputedStyle(e);
            const x = /auto|scroll/.test(st.overflowX) && e.scrollWidth > e.clientWidth + 1;
            const y = /auto|scroll/.test(st.overflowY) && e.scrollHeight > e.clientHeight + 1;
            if (x || y)
              res.problems.push(`cell ${{i}}: a scroll bar on ${{e.tagName.toLowerCase()}}.${{String(e.className).trim().split(/\\s+/).join('.')}}`
                                + ` (${{e.scrollWidth}}×${{e.scrollHeight}} in ${{e.clientWidth}}×${{e.clientHeight}})`);
          }}
        }}
      }});
      res.problems = [...new Set(res.problems)];
      return res;
    }})()"""


def _kernel_stdout(tools, s: str, path: str, code: str) -> str:
    """What ``code`` prints when run in the notebook's kernel (outside any cell)."""
    return tools.evaluate(s, f"""(() => {{
      const k = {_panel(path)}.sessionContext.session.kernel;
      let text = '';
      const f = k.requestExecute({{code: {json.dumps(code)}, silent: false, store_history: false}});
      f.onIOPub = m => {{ if (m.header.msg_type === 'stream') text += m.content.text; }};
      return f.done.then(() => text);
    }})()""")


def _azimuth(camera) -> float:
    """The camera's direction about the y axis, degrees: k3d's [eye, target, up] flattened."""
    eye, target = np.asarray(camera[:3]), np.asarray(camera[3:6])
    d = eye - target
    return float(np.degrees(np.arctan2(d[0], d[2])))


def _run_checked(tools, s: str, path: str, lab: Lab) -> None:
    st = _run_all(tools, s, path)
    assert not st["errors"], f"{path}: error output(s): {st['errors']}\n{lab.log_tail()}"
    assert not st["stderr"], f"{path}: stderr output(s): {st['stderr']}"
    assert st["counted"] == st["cells"] > 0


def _k3d_draws_and_turns(tools, s: str, path: str, view: str) -> tuple[float, float]:
    """Notebook ``path``'s largest k3d canvas has ink, holds still, and a 160-px horizontal drag
    turns it by a readable angle, read from the camera k3d syncs back to the kernel's ``view``
    (a :class:`~dg3dlab.viz.viewer.K3DView`); → (ink share, degrees turned)."""
    tools.wait_until(s, f"!!({K3D_CANVAS})", timeout=60)
    rect = None
    end = time.monotonic() + 60                                    # k3d draws once its JS loaded
    while time.monotonic() < end:
        rect = _rect(tools, s, K3D_CANVAS)
        if rect and _ink(tools.screenshot(s, clip=rect)).mean() >= 0.01:
            break
        tools.pump(0.5)
    assert rect, f"no k3d canvas with a size in {path}'s outputs"
    tools.pump(1.0)
    before = tools.screenshot(s, clip=rect)
    ink = _ink(before).mean()
    assert ink >= 0.01, f"the k3d canvas is blank: {ink:.2%} ink"
    tools.pump(1.0)
    assert _changed(before, tools.screenshot(s, clip=rect)) < 0.005, "the k3d view changes on its own"
    camera = f"import json; print(json.dumps([float(c) for c in {view}.plot.camera]))"
    az0 = _azimuth(json.loads(_kernel_stdout(tools, s, path, camera)))
    cx, cy = rect["x"] + rect["width"] / 2, rect["y"] + rect["height"] / 2
    tools.drag(s, (cx - 80, cy), (cx + 80, cy))
    moved = 0.0
    end = time.monotonic() + 10
    while time.monotonic() < end and moved < 0.005:
        tools.pump(0.5)
        moved = _changed(before, tools.screenshot(s, clip=rect))
    assert moved >= 0.005, f"a drag did not turn the k3d view ({moved:.2%} of pixels changed)"
    tools.pump(1.0)                                                # k3d sends the camera at most every 200 ms
    turned = abs((_azimuth(json.loads(_kernel_stdout(tools, s, path, camera))) - az0 + 180) % 360 - 180)
    assert 55 <= turned <= 95, f"a 160-px drag turned the view by {turned:.0f}° (readable: 60–90°)"
    return ink, turned


def _slider_redraws(tools, s: str, path: str) -> None:
    """Notebook 04's channel slider, moved by two key presses, redraws the plot under it."""
    slider = (f"Array.from({_panel(path)}.node.querySelectorAll('.widget-slider'))"
              ".find(e => (e.querySelector('.widget-label') || {}).textContent === 'channel')")
    plot = f"(({slider}) || {{closest: () => null}}).closest('.widget-vbox')?.querySelector('.widget-output img')"
    tools.wait_until(s, f"!!({plot}) && ({plot}).complete", timeout=60)
    img_rect = _rect(tools, s, plot)
    assert img_rect, "no plot under the channel slider"
    src0 = tools.evaluate(s, f"({plot}).src")
    shot0 = tools.screenshot(s, clip=img_rect)
    readout = f"({slider}).querySelector('.widget-readout').textContent.trim()"
    value0 = tools.evaluate(s, readout)
    tools.evaluate(s, f"({slider}).querySelector('.noUi-handle').focus(), true")
    _key(tools, s, "ArrowRight", 39, times=2)
    tools.wait_until(s, f"{readout} !== {json.dumps(value0)}", timeout=10)
    tools.wait_until(s, f"!!({plot}) && ({plot}).complete && ({plot}).src !== {json.dumps(src0)}", timeout=60)
    tools.pump(0.5)
    img_rect = _rect(tools, s, plot)
    assert _changed(shot0, tools.screenshot(s, clip=img_rect)) > 0.001, "the slider's plot did not change on screen"
    st = tools.evaluate(s, _state(path))
    assert not st["errors"] and not st["stderr"], f"moving the slider: {st}"


@pytest.mark.slow
@needs_egl
def test_live_lab_runs_notebooks_that_fit_the_screen_turn_and_stay_offline(browser, lab):  # noqa: F811
    """The notebooks of :data:`LIVE` run all with no error or warning box at 1280 × 1000 px with
    the file browser open; no output is wider than its area, no picture is scaled down, nothing
    in an output has a scroll bar; 00's k3d view draws and turns 60–90° under a 160-px drag; 04's
    slider redraws."""
    t0 = time.monotonic()
    s = _open(browser, lab, LIVE[0])
    browser.evaluate(s, "window.jupyterapp.commands.execute('filebrowser:activate').then(() => true)")
    sidebar = browser.evaluate(s, "(document.getElementById('filebrowser') || {getBoundingClientRect: () => "
                                  "({width: 0})}).getBoundingClientRect().width")
    assert sidebar > 150, f"the file browser is not open ({sidebar} px)"
    misfits, seen, ink, turned = [], {}, None, None
    for path in LIVE:
        if path != LIVE[0]:
            browser.evaluate(s, f"window.jupyterapp.commands.execute('docmanager:open', {{path: {json.dumps(path)}}})"
                                ".then(() => true)")
            browser.wait_until(s, f"!!({_panel(path)})", timeout=60)
        _run_checked(browser, s, path, lab)
        browser.pump(2.0)                                          # widgets and k3d views lay out
        fit = browser.evaluate(s, _layout(path))
        seen[path] = fit
        print(f"{path}: ran and measured at {time.monotonic() - t0:.0f} s: {fit['outputs']} outputs, "
              f"{fit['images']} pictures, {fit['views']} 3-D views, {len(fit['problems'])} misfits")
        misfits += [f"{path} {p}" for p in fit["problems"]]
        if path == "00_quickstart.ipynb":
            assert fit["views"] >= 1, f"{path}: no k3d view"
            ink, turned = _k3d_draws_and_turns(browser, s, path, "plotter")
        if path == "04_flow_vs_diffusion.ipynb":
            _slider_redraws(browser, s, path)
        browser.evaluate(s, f"{_panel(path)}.sessionContext.shutdown().then(() => true)")
        browser.evaluate(s, f"(p => {{ p.context.model.dirty = false; p.close(); return true; }})({_panel(path)})")
    width = {w for f in seen.values() for w in [f["width"]] if w}
    assert width and all(780 <= w <= 860 for w in width), f"output widths {width}: not the laptop layout"
    assert not misfits, "outputs that do not fit a 1280-px window:\n" + "\n".join(misfits)

    # ---------------------------------------------------------------- every request stayed local
    local = ("data:", "blob:", "about:", f"http://127.0.0.1:{lab.port}/", f"http://localhost:{lab.port}/",
             f"ws://127.0.0.1:{lab.port}/", f"ws://localhost:{lab.port}/")
    urls = [e["params"]["request"]["url"] for e in browser.events if e.get("method") == "Network.requestWillBeSent"]
    urls += [e["params"]["url"] for e in browser.events if e.get("method") == "Network.webSocketCreated"]
    assert len(urls) > 20, f"only {len(urls)} requests logged: is Network logging on?"
    outside = sorted({u[:120] for u in urls if not u.startswith(local)})
    assert not outside, f"requests that left the machine: {outside}"
    counts = {p[:2]: (f["images"], f["views"]) for p, f in seen.items()}
    print(f"live lab: {len(LIVE)} notebooks, outputs {sorted(width)} px wide, (pictures, 3-D views) {counts}; "
          f"{len(urls)} requests, all local; k3d ink {ink or 0:.1%}, a 160-px drag turned {turned or 0:.0f}°; "
          f"{time.monotonic() - t0:.0f} s")
