"""The exported k3d page really draws, offline, in a browser: headless Chromium, software WebGL,
driven over the DevTools protocol (``--remote-debugging-pipe``, no extra package).

Every request the page and its workers make is logged: none may leave ``file:`` / ``data:`` /
``blob:`` (and name resolution is switched off, so a request that tried would fail, not reach
out). No console error, no exception, ink on the canvas, and a mouse drag turns the view.

Skipped where no Chromium is installed (Debian ``chromium``, installed by scripts/system_deps.sh),
unless ``DG3DLAB_REQUIRE_BROWSER=1`` (set by .ci/run), where a missing browser fails the test.
"""

from __future__ import annotations

import base64
import fcntl
import io
import json
import os
import select
import shutil
import subprocess
import tempfile
import time

import numpy as np
import pytest
import trimesh
from PIL import Image

from dg3dlab.viz.glyphs import links_mesh, points_mesh
from dg3dlab.viz.viewer import export_html

BROWSER = next((shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)
SIZE = (640, 480)
LOCAL = ("file:", "data:", "blob:", "about:", "http://localhost", "http://127.0.0.1")


class DevTools:
    """A Chromium child speaking the DevTools protocol over fds 3/4 (NUL-terminated JSON)."""

    def __init__(self, binary: str):
        self.profile = tempfile.mkdtemp(prefix="dg3d-chromium-")
        to_child, self.w = os.pipe()
        self.r, from_child = os.pipe()
        # above 4, so that the child's dup2 onto 3 and 4 cannot overwrite one with the other
        high = [fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10) for fd in (to_child, from_child)]
        os.close(to_child)
        os.close(from_child)

        def onto_3_and_4():
            os.dup2(high[0], 3)
            os.dup2(high[1], 4)

        cmd = [binary, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
               "--enable-unsafe-swiftshader", "--remote-debugging-pipe", f"--user-data-dir={self.profile}",
               f"--window-size={SIZE[0]},{SIZE[1]}", "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE localhost",
               "--no-first-run", "--disable-background-networking", "--disable-component-update",
               "--disable-sync", "--disable-default-apps", "about:blank"]
        self.proc = subprocess.Popen(cmd, preexec_fn=onto_3_and_4, close_fds=False,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for fd in high:
            os.close(fd)
        self.buf, self.last_id, self.events = b"", 0, []

    def _read(self, timeout: float):
        end = time.monotonic() + timeout
        while b"\0" not in self.buf:
            left = end - time.monotonic()
            if left <= 0 or not select.select([self.r], [], [], left)[0]:
                return None
            chunk = os.read(self.r, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the DevTools pipe")
            self.buf += chunk
        msg, self.buf = self.buf.split(b"\0", 1)
        return json.loads(msg)

    def _post(self, method: str, session: str | None = None, **params) -> int:
        self.last_id += 1
        msg = {"id": self.last_id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        return self.last_id

    def _event(self, msg: dict) -> None:
        if "id" in msg:
            return                       # the answer to a command posted without waiting
        self.events.append(msg)
        if msg.get("method") == "Target.attachedToTarget":   # a worker: log its requests too
            sub = msg["params"]["sessionId"]
            for method in ("Network.enable", "Runtime.enable", "Runtime.runIfWaitingForDebugger"):
                self._post(method, sub)

    def call(self, method: str, session: str | None = None, timeout: float = 60, **params) -> dict:
        want = self._post(method, session, **params)
        end = time.monotonic() + timeout
        while True:
            msg = self._read(end - time.monotonic())
            if msg is None:
                raise TimeoutError(method)
            if msg.get("id") == want:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self._event(msg)

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            msg = self._read(left)
            if msg is not None:
                self._event(msg)

    def evaluate(self, s: str, expression: str, timeout: float = 60):
        """The value of ``expression`` in the page (awaited when it is a promise)."""
        out = self.call("Runtime.evaluate", s, timeout=timeout, expression=expression,
                        awaitPromise=True, returnByValue=True)
        return out["result"].get("value")

    def wait_until(self, s: str, expression: str, timeout: float = 90) -> None:
        end = time.monotonic() + timeout
        while not self.evaluate(s, expression):
            if time.monotonic() > end:
                raise TimeoutError(expression)
            self.pump(0.25)

    def open(self, url: str, size: tuple[int, int] = SIZE) -> str:
        """A new tab of ``size`` CSS px (width, height) navigating to ``url``; its session id."""
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        s = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Page", "Runtime", "Network", "Log"):
            self.call(f"{domain}.enable", s)
        self.call("Target.setAutoAttach", s, autoAttach=True, waitForDebuggerOnStart=True, flatten=True)
        self.call("Emulation.setDeviceMetricsOverride", s, width=size[0], height=size[1],
                  deviceScaleFactor=1, mobile=False)
        self.call("Page.navigate", s, url=url)
        return s

    def screenshot(self, s: str, clip: dict | None = None) -> np.ndarray:
        """RGB of the tab (int), or of ``clip`` — a box {x, y, width, height} in CSS px."""
        region = {} if clip is None else {"clip": {k: clip[k] for k in ("x", "y", "width", "height")} | {"scale": 1}}
        png = base64.b64decode(self.call("Page.captureScreenshot", s, format="png", **region)["data"])
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)

    def drag(self, s: str, start, end, steps: int = 12) -> None:
        (x0, y0), (x1, y1) = start, end
        self.call("Input.dispatchMouseEvent", s, type="mousePressed", x=x0, y=y0, button="left", clickCount=1)
        for k in range(1, steps + 1):
            self.call("Input.dispatchMouseEvent", s, type="mouseMoved", button="left", buttons=1,
                      x=x0 + (x1 - x0) * k / steps, y=y0 + (y1 - y0) * k / steps)
        self.call("Input.dispatchMouseEvent", s, type="mouseReleased", x=x1, y=y1, button="left", clickCount=1)

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait()
        os.close(self.w)
        os.close(self.r)
        shutil.rmtree(self.profile, ignore_errors=True)


@pytest.fixture
def browser():
    if BROWSER is None:
        if os.environ.get("DG3DLAB_REQUIRE_BROWSER") == "1":
            pytest.fail("no chromium found, and DG3DLAB_REQUIRE_BROWSER=1")
        pytest.skip("no chromium installed (Debian package `chromium`)")
    tools = DevTools(BROWSER)
    yield tools
    tools.close()


def _ink(img: np.ndarray) -> np.ndarray:
    return np.abs(img - 255).max(axis=2) > 40


def _red(img: np.ndarray) -> np.ndarray:
    return (img[..., 0] > img[..., 1] + 40) & (img[..., 0] > 120)


def _blue(img: np.ndarray) -> np.ndarray:
    return (img[..., 2] > img[..., 0] + 40) & (img[..., 2] > 100)


def _scene(tmp_path, layout):
    """overlay: a box, 500 points and their links (as notebook 03); row: a box beside a ball."""
    rng = np.random.default_rng(0)
    box = trimesh.creation.box((0.8, 0.35, 0.45))          # not round: turning it shows
    if layout == "row":
        meshes, colors, labels = [box, trimesh.creation.icosphere(3, 0.4)], ["tomato", "steelblue"], ["box", "ball"]
    else:
        pts = rng.uniform(-0.5, 0.5, (500, 3))
        near = pts + rng.normal(scale=0.03, size=pts.shape)
        meshes = [box, points_mesh(pts, 0.006), links_mesh(pts, near, 0.002)]
        colors, labels = ["tomato", "steelblue", "black"], ["box", "points", "links"]
    return export_html(meshes, tmp_path / f"{layout}.html", colors=colors, labels=labels,
                       layout=layout, title=f"dg3dlab {layout}")


@pytest.mark.parametrize("layout", ["overlay", "row"])
def test_exported_scene_draws_offline_and_turns(browser, tmp_path, layout):
    page = _scene(tmp_path, layout)
    s = browser.open(page.as_uri())
    browser.wait_until(s, f"location.href === {json.dumps(page.as_uri())} && document.readyState === 'complete'"
                          " && typeof window.K3DInstance !== 'undefined'")
    title = browser.evaluate(s, "window.K3DInstance.then(() => document.title)", timeout=90)
    assert title == f"dg3dlab {layout}"                 # k3d's snapshot loader resolved
    shot = None
    for _ in range(40):                                  # k3d draws once its objects are loaded
        browser.pump(0.5)
        shot = browser.screenshot(s)
        if _red(shot).mean() > 0.01:
            break
    browser.pump(1.0)
    shot = browser.screenshot(s)
    assert _ink(shot).mean() > 0.05, "the canvas is (nearly) blank"
    assert _red(shot).mean() > 0.01, "the tomato box is not drawn"
    rows, cols = np.nonzero(_red(shot))
    assert abs(rows.mean() - SIZE[1] / 2) < SIZE[1] / 4
    if layout == "row":                                 # the box first, left of the ball
        assert cols.mean() < SIZE[0] / 2 and _blue(shot)[:, SIZE[0] // 2:].mean() > 0.02
    else:
        assert abs(cols.mean() - SIZE[0] / 2) < SIZE[0] / 4

    browser.drag(s, (SIZE[0] // 2, SIZE[1] // 2), (SIZE[0] // 2 + 140, SIZE[1] // 2 + 40))
    browser.pump(1.5)
    turned = browser.screenshot(s)
    assert (np.abs(turned - shot).max(axis=2) > 40).mean() > 0.02, "a drag did not change the view"
    assert _red(turned).mean() > 0.01

    requests = [e["params"]["request"]["url"] for e in browser.events
                if e.get("method") == "Network.requestWillBeSent"]
    assert requests and requests[0] == page.as_uri()
    assert all(u.startswith(LOCAL) for u in requests), [u[:100] for u in requests if not u.startswith(LOCAL)]
    errors = [e["params"] for e in browser.events if e.get("method") == "Runtime.exceptionThrown"
              or (e.get("method") == "Runtime.consoleAPICalled" and e["params"]["type"] in ("error", "assert"))
              or (e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error")]
    assert not errors, json.dumps(errors)[:2000]
