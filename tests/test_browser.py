"""Open the ``dpafsa reproduce`` report in headless Chromium: the page and its 3-D replays
render without console errors; a screenshot is saved.

Needs Debian's ``chromium`` (``apt-get install chromium``).  Without it the
tests are skipped, or fail when the ``CI`` environment variable is set.  The
screenshot goes to the test's temporary folder and, if the environment
variable ``DPAFSA_REPORT_SCREENSHOT`` names a path, is copied there.

Chromium is driven through the DevTools protocol over ``--remote-debugging-pipe``
(file descriptors 3 and 4, NUL-separated JSON; standard library only), which
reports every console message and uncaught exception as an event.  The
report's own scripts also count page errors into ``<html data-js-errors>``
and set ``data-rendered="ok"`` once every plotly replay is drawn.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import subprocess
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

_TIMEOUT_S = 180.0
_VIEWPORT = (1280, 1600)


def _find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    for path in ("/usr/bin/chromium", "/usr/bin/chromium-browser"):
        if os.access(path, os.X_OK):
            return path
    return None


@pytest.fixture(scope="module")
def chromium() -> str:
    exe = _find_chromium()
    if exe is None:
        msg = "headless Chromium not found; install it with `apt-get install chromium`"
        if os.environ.get("CI"):
            pytest.fail(msg + " (CI is set, so this test must run)")
        pytest.skip(msg)
    return exe


def _args_text(params: dict) -> str:
    return " ".join(str(a.get("value", a.get("description", ""))) for a in params["args"])


class DevTools:
    """A minimal Chrome DevTools protocol client over ``--remote-debugging-pipe``."""

    def __init__(self, chromium: str, profile: Path) -> None:
        # Chromium reads commands from fd 3 and writes replies and events to fd 4.
        cmd_r, cmd_w = os.pipe()
        res_r, res_w = os.pipe()
        hi_cmd_r = fcntl.fcntl(cmd_r, fcntl.F_DUPFD, 10)
        hi_res_w = fcntl.fcntl(res_w, fcntl.F_DUPFD, 10)
        os.close(cmd_r)
        os.close(res_w)

        def child_fds() -> None:
            os.dup2(hi_cmd_r, 3)
            os.dup2(hi_res_w, 4)

        args = [
            chromium,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            # WebGL (plotly's 3-D scenes) on the CPU: SwiftShader through ANGLE.
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-extensions",
            "--hide-scrollbars",
            f"--user-data-dir={profile}",
            f"--window-size={_VIEWPORT[0]},{_VIEWPORT[1]}",
            "--remote-debugging-pipe",
            "about:blank",
        ]
        self.proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            pass_fds=(3, 4, hi_cmd_r, hi_res_w),
            preexec_fn=child_fds,  # noqa: PLW1509 - only dup2, before exec
        )
        os.close(hi_cmd_r)
        os.close(hi_res_w)
        self.w, self.r = cmd_w, res_r
        self.buf = b""
        self.next_id = 0
        self.events: list[dict] = []
        self.session: str | None = None

    def _read_message(self, deadline: float) -> dict:
        while b"\0" not in self.buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no reply from chromium")
            ready, _, _ = select.select([self.r], [], [], left)
            if ready:
                chunk = os.read(self.r, 1 << 20)
                if not chunk:
                    raise RuntimeError(f"chromium closed the pipe: {self._stderr()}")
                self.buf += chunk
        raw, self.buf = self.buf.split(b"\0", 1)
        return json.loads(raw)

    def _stderr(self) -> str:
        if self.proc.poll() is None:
            return "(still running)"
        return self.proc.stderr.read().decode(errors="replace")[-2000:]

    def send(self, method: str, params: dict | None = None, *, browser: bool = False,
             timeout_s: float = _TIMEOUT_S) -> dict:  # fmt: skip
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params or {}}
        if self.session and not browser:
            msg["sessionId"] = self.session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while True:
            reply = self._read_message(deadline)
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            if "method" in reply:
                self.events.append(reply)

    def open_page(self, url: str) -> None:
        target = self.send("Target.createTarget", {"url": "about:blank"}, browser=True)
        att = self.send(
            "Target.attachToTarget", {"targetId": target["targetId"], "flatten": True},
            browser=True,
        )  # fmt: skip
        self.session = att["sessionId"]
        for domain in ("Runtime", "Log", "Page"):
            self.send(f"{domain}.enable")
        self.send(
            "Emulation.setDeviceMetricsOverride",
            {"width": _VIEWPORT[0], "height": _VIEWPORT[1], "deviceScaleFactor": 1,
             "mobile": False},
        )  # fmt: skip
        self.send("Page.navigate", {"url": url})

    def evaluate(self, expression: str, *, await_promise: bool = False):
        res = self.send(
            "Runtime.evaluate",
            {"expression": expression, "returnByValue": True, "awaitPromise": await_promise},
        )
        if "exceptionDetails" in res:
            raise RuntimeError(f"{expression[:60]}...: {res['exceptionDetails']}")
        return res["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float = _TIMEOUT_S):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                value = self.evaluate(expression)
            except RuntimeError:  # the page is still navigating
                value = None
            if value:
                return value
            time.sleep(0.2)
        raise TimeoutError(f"timed out waiting for {expression}")

    def problems(self) -> list[str]:
        """Console errors and warnings, uncaught exceptions and error log entries so far."""
        out = []
        for ev in self.events:
            method, p = ev["method"], ev.get("params", {})
            if method == "Runtime.consoleAPICalled" and p.get("type") in ("error", "warning",
                                                                          "assert"):  # fmt: skip
                out.append(f"console.{p['type']}: {_args_text(p)}")
            elif method == "Runtime.consoleAPICalled" and _args_text(p).startswith("WARN"):
                out.append(f"plotly warning: {_args_text(p)}")  # plotly.js warns via console.log
            elif method == "Runtime.exceptionThrown":
                d = p["exceptionDetails"]
                out.append(f"exception: {d.get('exception', {}).get('description', d['text'])}")
            elif method == "Log.entryAdded" and p["entry"]["level"] == "error":
                out.append(f"log: {p['entry']['text']}")
        return out

    def screenshot(self, path: Path) -> Path:
        res = self.send("Page.captureScreenshot", {"format": "png"})
        path.write_bytes(base64.b64decode(res["data"]))
        return path

    def close(self) -> None:
        try:
            self.send("Browser.close", browser=True, timeout_s=10)
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc.stderr.close()
        os.close(self.w)
        os.close(self.r)


@pytest.fixture()
def devtools(chromium, tmp_path):
    client = DevTools(chromium, tmp_path / "profile")
    yield client
    client.close()


@pytest.fixture()
def report_html(quick_reproduce) -> Path:
    """The report of reproduce(quick=True, trials=2, workers=1), shared with test_report.py."""
    return quick_reproduce[1].html_path


#: The page's render state once its scripts are done ("ok" or "error"); falsy before.
_RENDERED = (
    "document.documentElement.dataset.rendered !== 'pending' && "
    "document.documentElement.dataset.rendered"
)

# Steps the last replay (obstacle-rich DPAF-SA) to its middle frame and moves it
# under the title, so the screenshot shows a rendered 3-D scene beside the summary.
_ANIMATE_JS = """
(async function(){
  var divs = document.querySelectorAll("div.replay");
  var el = divs[divs.length - 1];
  var n = JSON.parse(document.getElementById(el.dataset.figure).textContent).frames.length;
  var mid = String(Math.floor(n / 2));
  var main = document.querySelector("main");
  main.insertBefore(el, main.firstChild);
  window.scrollTo(0, 0);
  await Plotly.Plots.resize(el);
  await Plotly.animate(el, [mid], {mode: "immediate", frame: {duration: 0, redraw: true},
                                   transition: {duration: 0}});
  await new Promise(function(r){ requestAnimationFrame(function(){ setTimeout(r, 300); }); });
  return {frame: mid, slider: el.layout.sliders[0].active};
})()
"""


def test_report_renders_in_chromium_without_errors(devtools, report_html, tmp_path):
    n_replays = report_html.read_text(encoding="utf-8").count('class="replay"')
    assert n_replays >= 2
    devtools.open_page(report_html.as_uri())
    state = devtools.wait_for(_RENDERED)
    info = devtools.evaluate(
        """({rendered: document.documentElement.dataset.rendered,
             errors: document.documentElement.dataset.jsErrors,
             plots: document.querySelectorAll('.js-plotly-plot').length,
             canvases: document.querySelectorAll('.js-plotly-plot canvas').length,
             sliders: document.querySelectorAll('.js-plotly-plot .slider-container').length,
             noWebGL: document.body.innerText.indexOf('WebGL is not supported') >= 0,
             images: Array.from(document.images).filter(i => !i.complete || !i.naturalWidth)
                     .length,
             text: document.getElementById('js-errors').textContent})"""
    )
    context = f"{info}; problems: {devtools.problems()}"
    assert state == "ok", context
    assert info["errors"] == "0" and info["text"] == "", context
    assert info["plots"] == n_replays, context
    assert info["sliders"] == n_replays, context
    assert info["canvases"] >= n_replays and not info["noWebGL"], context  # WebGL scenes
    assert info["images"] == 0, context  # every embedded PNG decoded
    moved = devtools.evaluate(_ANIMATE_JS, await_promise=True)
    assert moved["slider"] == int(moved["frame"]), moved
    shot = devtools.screenshot(tmp_path / "reproduce-screenshot.png")
    assert devtools.problems() == [], devtools.problems()
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 50_000, "blank screenshot?"
    target = os.environ.get("DPAFSA_REPORT_SCREENSHOT")
    if target:
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shot, target)


def test_errors_on_the_page_are_detected(devtools, tmp_path):
    """Negative control: a report page whose script throws is seen as failing."""
    from dpafsa.viz.report import ReportData, Section, render_html

    page = render_html(ReportData(title="broken", sections=(Section("s", ("text",)),)))
    page = page.replace("</body>", "<script>console.error('boom'); notAFunction();</script></body>")
    path = tmp_path / "broken.html"
    path.write_text(page, encoding="utf-8")
    devtools.open_page(path.as_uri())
    assert devtools.wait_for(_RENDERED) == "ok"
    assert devtools.evaluate("document.documentElement.dataset.jsErrors") == "2"
    problems = devtools.problems()
    assert any("boom" in p for p in problems), problems
    assert any("notAFunction" in p for p in problems), problems
