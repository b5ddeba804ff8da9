"""A live JupyterLab, driven in headless Chromium: notebooks run, the k3d view draws and turns,
a slider redraws its plot, and nothing the page asks for leaves the machine.

The DevTools-over-a-pipe driver and the ``browser`` fixture are tests/test_viewer_browser.py's.
``jupyter lab`` (this venv's) serves a temporary copy of notebooks/ with a known token; its kernels
are started by the server (``JPY_SESSION_NAME`` set, ``PYTEST_CURRENT_TEST`` removed), so
:func:`dg3dlab.viz.viewer.pick_backend` gives the live ``k3d`` widget.

Small models without ``DG3DLAB_SMOKE``: ``DG3DLAB_SMOKE=1`` makes ``pick_backend`` return
``static`` before it looks at ``DG3DLAB_VIEWER`` (no override wins over it), so the kernel gets
``DG3DLAB_SAMPLES`` = a copy of data_samples/ *without* checkpoints/ instead: ``load_models``
then trains the tiny smoke models on the spot (its documented fallback), and the viewer stays
live (``DG3DLAB_VIEWER=k3d`` is set as well, for clarity).

Skipped without Chromium (unless ``DG3DLAB_REQUIRE_BROWSER=1``) or without EGL (unless
``DG3DLAB_REQUIRE_EGL=1``).
"""

from __future__ import annotations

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


@pytest.fixture
def lab(tmp_path):
    if not JUPYTER.exists():
        pytest.skip("jupyter is not installed in this environment")
    nb = tmp_path / "notebooks"
    nb.mkdir()
    for name in ("00_quickstart.ipynb", "04_flow_vs_diffusion.ipynb"):
        shutil.copy(ROOT / "notebooks" / name, nb / name)
    samples = tmp_path / "samples"                  # the samples, without the shipped checkpoints
    shutil.copytree(ROOT / "data_samples", samples, ignore=shutil.ignore_patterns("checkpoints"))
    settings = tmp_path / "lab-settings"
    for rel, value in SETTINGS.items():
        f = settings / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(json.dumps(value))

    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTEST_CURRENT_TEST", "DG3DLAB_SMOKE", "DG3DLAB_STATIC", "DG3DLAB_VIEWER",
                        "JPY_SESSION_NAME", "MPLBACKEND")}
    env.update(DG3DLAB_SAMPLES=str(samples), DG3DLAB_VIEWER="k3d",
               JUPYTER_CONFIG_DIR=str(tmp_path / "jupyter-config"),
               JUPYTER_RUNTIME_DIR=str(tmp_path / "jupyter-runtime"),
               JUPYTERLAB_SETTINGS_DIR=str(settings),
               JUPYTERLAB_WORKSPACES_DIR=str(tmp_path / "lab-workspaces"),
               IPYTHONDIR=str(tmp_path / "ipython"),
               OMP_NUM_THREADS=env.get("OMP_NUM_THREADS", "2"))
    port = _free_port()
    log = tmp_path / "jupyter-lab.log"
    cmd = [str(JUPYTER), "lab", "--no-browser", f"--port={port}", "--ServerApp.ip=127.0.0.1",
           "--ServerApp.port_retries=0", f"--IdentityProvider.token={TOKEN}",
           f"--ServerApp.root_dir={nb}", "--LabApp.expose_app_in_browser=True",
           "--LabApp.news_url=None", "--LabApp.extension_manager=readonly",
           "--LabApp.check_for_updates_class=jupyterlab.handlers.announcements.NeverCheckForUpdate"]
    if os.geteuid() == 0:
        cmd.append("--allow-root")                   # containers and CI runners
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=nb, env=env, stdout=out, stderr=subprocess.STDOUT,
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


def _run_all(tools, s: str, path: str, timeout: float = 150) -> dict:
    tools.wait_until(s, f"(() => {{ const p = {_panel(path)}; const k = p && p.sessionContext.session"
                          f" && p.sessionContext.session.kernel; return !!(k && k.status === 'idle'); }})()",
                       timeout=90)
    tools.evaluate(s, f"(() => {{ const p = {_panel(path)}; window.jupyterapp.shell.activateById(p.id);"
                        f" return window.jupyterapp.commands.execute('notebook:run-all-cells').then(() => true); }})()")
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


@pytest.mark.slow
@needs_egl
def test_live_lab_runs_notebooks_draws_turns_and_stays_offline(browser, lab):  # noqa: F811
    t0 = time.monotonic()
    # ---------------------------------------------------------------- 00: run all, k3d view
    nb00 = "00_quickstart.ipynb"
    s = _open(browser, lab, nb00)
    st = _run_all(browser, s, nb00)
    assert not st["errors"], f"{nb00}: error output(s): {st['errors']}\n{lab.log_tail()}"
    assert not st["stderr"], f"{nb00}: stderr output(s): {st['stderr']}"
    assert st["counted"] == st["cells"] > 0

    browser.wait_until(s, f"!!({K3D_CANVAS})", timeout=60)
    rect = None
    end = time.monotonic() + 60                                    # k3d draws once its JS loaded
    while time.monotonic() < end:
        rect = _rect(browser, s, K3D_CANVAS)
        if rect and _ink(browser.screenshot(s, clip=rect)).mean() >= 0.01:
            break
        browser.pump(0.5)
    assert rect, "no k3d canvas with a size in notebook 00's outputs"
    browser.pump(1.0)
    before = browser.screenshot(s, clip=rect)
    ink = _ink(before).mean()
    assert ink >= 0.01, f"the k3d canvas is blank: {ink:.2%} ink"
    browser.pump(1.0)
    assert _changed(before, browser.screenshot(s, clip=rect)) < 0.005, "the k3d view changes on its own"
    cx, cy = rect["x"] + rect["width"] / 2, rect["y"] + rect["height"] / 2
    browser.drag(s, (cx - 80, cy), (cx + 80, cy + 20))
    moved = 0.0
    end = time.monotonic() + 10
    while time.monotonic() < end and moved < 0.005:
        browser.pump(0.5)
        moved = _changed(before, browser.screenshot(s, clip=rect))
    assert moved >= 0.005, f"a drag did not turn the k3d view ({moved:.2%} of pixels changed)"
    browser.evaluate(s, f"{_panel(nb00)}.sessionContext.shutdown().then(() => true)")

    # ---------------------------------------------------------------- 04: run all, move a slider
    nb04 = "04_flow_vs_diffusion.ipynb"
    browser.evaluate(s, f"window.jupyterapp.commands.execute('docmanager:open', {{path: {json.dumps(nb04)}}})"
                        ".then(() => true)")
    browser.wait_until(s, f"!!({_panel(nb04)})", timeout=60)
    st = _run_all(browser, s, nb04)
    assert not st["errors"], f"{nb04}: error output(s): {st['errors']}\n{lab.log_tail()}"
    assert not st["stderr"], f"{nb04}: stderr output(s): {st['stderr']}"
    assert st["counted"] == st["cells"] > 0

    slider = (f"Array.from({_panel(nb04)}.node.querySelectorAll('.widget-slider'))"
              ".find(e => (e.querySelector('.widget-label') || {}).textContent === 'channel')")
    plot = f"(({slider}) || {{closest: () => null}}).closest('.widget-vbox')?.querySelector('.widget-output img')"
    browser.wait_until(s, f"!!({plot}) && ({plot}).complete", timeout=60)
    img_rect = _rect(browser, s, plot)
    assert img_rect, "no plot under the channel slider"
    src0 = browser.evaluate(s, f"({plot}).src")
    shot0 = browser.screenshot(s, clip=img_rect)
    readout = f"({slider}).querySelector('.widget-readout').textContent.trim()"
    value0 = browser.evaluate(s, readout)
    browser.evaluate(s, f"({slider}).querySelector('.noUi-handle').focus(), true")
    _key(browser, s, "ArrowRight", 39, times=2)
    browser.wait_until(s, f"{readout} !== {json.dumps(value0)}", timeout=10)
    browser.wait_until(s, f"!!({plot}) && ({plot}).complete && ({plot}).src !== {json.dumps(src0)}", timeout=60)
    browser.pump(0.5)
    img_rect = _rect(browser, s, plot)
    assert _changed(shot0, browser.screenshot(s, clip=img_rect)) > 0.001, "the slider's plot did not change on screen"
    st = browser.evaluate(s, _state(nb04))
    assert not st["errors"] and not st["stderr"], f"moving the slider: {st}"

    # ---------------------------------------------------------------- every request stayed local
    local = ("data:", "blob:", "about:", f"http://127.0.0.1:{lab.port}/", f"http://localhost:{lab.port}/",
             f"ws://127.0.0.1:{lab.port}/", f"ws://localhost:{lab.port}/")
    urls = [e["params"]["request"]["url"] for e in browser.events if e.get("method") == "Network.requestWillBeSent"]
    urls += [e["params"]["url"] for e in browser.events if e.get("method") == "Network.webSocketCreated"]
    assert len(urls) > 20, f"only {len(urls)} requests logged: is Network logging on?"
    outside = sorted({u[:120] for u in urls if not u.startswith(local)})
    assert not outside, f"requests that left the machine: {outside}"
    print(f"live lab: {len(urls)} requests, all local; k3d ink {ink:.1%}, drag changed {moved:.1%}; "
          f"{time.monotonic() - t0:.0f} s")
