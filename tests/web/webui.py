"""Helpers of the browser tests (the fixtures are in tests/web/conftest.py): ``br2lab serve`` in
a child process on a free loopback port, a page wrapper that saves screenshots, small parsers."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

from tests.service.svc import (
    CEILING_S,
    fast_rig,  # noqa: F401 - the browser tests take it from here
)

# A missing Playwright is a skip (or, with BR2LAB_REQUIRE_BROWSER=1, a failure; see the
# playwright_browser fixture), not an import error at collection.
try:
    from playwright.sync_api import expect
except ImportError:
    expect = None

ROOT = Path(__file__).resolve().parents[2]
"""This checkout: the server child imports br2lab (and serves web/) from here, whatever is
installed in the interpreter's environment."""
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--no-first-run"]
TOKEN = "web-test-token-0123456789"
UI_CEILING_MS = 120_000
"""How long the page may take to show what a test expects (Playwright's expect and actions): a
ceiling for a loaded machine, never a speed check."""
VIEWPORT = {"width": 1400, "height": 1000}
VIEWPORTS = {"1024": {"width": 1024, "height": 768}, "1440": {"width": 1440, "height": 900}}
"""The widths a lab's screens have: every view is looked at (and screenshotted) at both."""

def unavailable(reason: str):
    if os.environ.get("BR2LAB_REQUIRE_BROWSER") == "1":
        pytest.fail(f"browser tests required (BR2LAB_REQUIRE_BROWSER=1) but {reason}")
    pytest.skip(reason)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``br2lab serve`` in a child process, waited for on /health (``env``: more variables
    for it, say ``BR2LAB_POLICY_DIR``)."""

    def __init__(self, workdir: Path, rig: Path | None = None, env: dict | None = None):
        workdir.mkdir(parents=True, exist_ok=True)
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.token = TOKEN
        extra_env = env or {}
        env = dict(os.environ, BR2LAB_TOKEN=TOKEN, BR2LAB_DATA_DIR=str(workdir / "data"),
                   PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        env.pop("BR2LAB_RIG", None)
        env.update(extra_env)
        cmd = [sys.executable, "-m", "br2lab.cli", "serve", "--port", str(self.port),
               "--log-level", "warning"]
        if rig is not None:
            cmd += ["--rig", str(rig)]
        self.log_path = workdir / f"serve-{self.port}.log"
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - open while the server runs
        self.proc = subprocess.Popen(cmd, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     cwd=ROOT)
        deadline = time.monotonic() + CEILING_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"br2lab serve exited: {self.log()}")
            try:
                with urllib.request.urlopen(self.url + "/health", timeout=1) as r:
                    if r.status == 200:
                        return
            except (urllib.error.URLError, OSError):
                time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"br2lab serve did not answer /health within {CEILING_S} s: "
                           f"{self.log()}")

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")[-4000:]

    def api(self, method: str, path: str, body=None, auth: bool = False):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method)
        req.add_header("Content-Type", "application/json")
        if auth:
            req.add_header("Authorization", f"Bearer {self.token}")
        with urllib.request.urlopen(req, timeout=CEILING_S) as r:
            return json.loads(r.read() or b"null")

    def wait_run(self, run_id: int, states=("done", "aborted", "estopped", "failed"),
                 timeout_s: float = CEILING_S) -> dict:
        """Wait for a run to reach one of ``states``; its GET /runs/{id}."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            run = self.api("GET", f"/runs/{run_id}")
            if run["state"] in states:
                return run
            time.sleep(0.05)
        raise AssertionError(f"run {run_id} did not reach {states}: {run['state']}")

    def run(self, waypoints, *, settle_s: float = 0.0, label: str = "", wait: bool = True,
            **body) -> int:
        """Start an exact open-loop run of ``waypoints`` (metres) over REST; its id."""
        run_id = self.api("POST", "/runs", {"waypoints": waypoints, "load_g": 0.0,
                                            "method": "exact", "settle_s": settle_s,
                                            "label": label, **body}, auth=True)["id"]
        if wait:
            self.wait_run(run_id)
        return run_id

    def make_idle(self) -> None:
        """Leave the rig as a fresh test wants it: no live run, no latched fault."""
        deadline = time.monotonic() + CEILING_S
        while time.monotonic() < deadline:
            rig = self.api("GET", "/rig")
            ex = rig.get("executor") or {}
            if ex.get("state") in ("running", "paused"):
                try:
                    self.api("POST", f"/runs/{ex['run_id']}/abort", auth=True)
                except urllib.error.HTTPError:
                    pass
            elif ex.get("state") == "aborting":
                pass
            elif rig.get("state") == "FAULT" or ex.get("state") == "faulted":
                self.api("POST", "/rig/clear", {"latch": rig.get("latch")}, auth=True)
            else:
                return
            time.sleep(0.1)
        raise RuntimeError(f"the rig did not become idle: {self.api('GET', '/rig')}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()


class Browser:
    """A page on the server, with what the tests keep asking for."""

    def __init__(self, page, server: Server, artifacts: Path):
        self.page = page
        self.server = server
        self.artifacts = artifacts
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.posts: list[tuple[str, object]] = []
        """(path, JSON body) of every POST the page sent."""
        page.on("pageerror", lambda e: self.errors.append(f"page error: {e}"))
        page.on("request", self._sent)

    def _sent(self, r) -> None:
        self.requests.append(r.url)
        if r.method == "POST":
            body = r.post_data
            self.posts.append((urllib.parse.urlsplit(r.url).path,
                               json.loads(body) if body else None))

    def posted(self, path: str) -> list:
        """The bodies POSTed to ``path`` so far."""
        return [body for p, body in self.posts if p == path]

    def offsite_requests(self) -> list[str]:
        """Requests to anything but the loopback service (the lab has no internet)."""
        return [u for u in self.requests if urllib.parse.urlsplit(u).scheme not in ("data", "blob")
                and urllib.parse.urlsplit(u).hostname != "127.0.0.1"]

    def open(self, path: str = "/", token: bool = True, ready: bool = True):
        """Open ``path``, with the token in the fragment as ``br2lab serve`` prints it, and
        (``ready``) wait until the app has the service's limits and defaults: a click before
        then sends a form without them (at load 16-20 a plan was refused for its empty
        tolerance, in three tests)."""
        url = self.server.url + path
        if token:
            url += ("&" if "#" in path else "#") + f"token={TOKEN}"
        self.page.goto(url)
        if ready:
            self.page.wait_for_function("() => document.body.dataset.ready === '1'",
                                        timeout=UI_CEILING_MS)
        return self.page

    def screenshot(self, name: str) -> Path:
        path = self.artifacts / f"{name}.png"
        self.page.screenshot(path=str(path), full_page=True)
        return path

    def at_widths(self, name: str, check=None) -> None:
        """Look at the page at 1024 and 1440 px: ``check(page, width)`` at each, then a
        screenshot ``name-<width>.png``; back to the default viewport after."""
        for width, size in VIEWPORTS.items():
            self.page.set_viewport_size(size)
            self.page.wait_for_timeout(250)          # a resize redraws the canvases and charts
            if check is not None:
                check(self.page, int(width))
            self.screenshot(f"{name}-{width}")
        self.page.set_viewport_size(VIEWPORT)


_COLOUR_PIXELS = """([sel, rgb, tol]) => {    // opaque pixels of a canvas about this colour
        const c = document.querySelector(sel);
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4) {
            const near = (k) => Math.abs(d[i + k] - rgb[k]) <= tol;
            if (d[i + 3] > 200 && near(0) && near(1) && near(2)) n++;
        }
        return n;
    }"""


def wait_for_colour(page, selector: str, rgb: tuple[int, int, int], at_least: int,
                    tol: int = 12) -> None:
    """Until more than ``at_least`` pixels of a canvas are this colour (it is drawn in the
    next frames, later on a loaded machine; the ceiling is the page's default)."""
    page.wait_for_function(f"(args) => ({_COLOUR_PIXELS})(args) > {int(at_least)}",
                           arg=[selector, list(rgb), tol])


def fits_inside(page, table: str, panel: str) -> dict:
    """Whether a table fits its panel: its scroll width against the panel's client width, and
    each header cell's edges against the panel's (a cut column has one beyond)."""
    return page.evaluate("""([t, p]) => {
        const table = document.querySelector(t), panel = document.querySelector(p);
        const box = panel.getBoundingClientRect();
        const cut = [...table.querySelectorAll('th')].filter((th) => {
            const r = th.getBoundingClientRect();
            return r.right > box.right + 0.5 || r.left < box.left - 0.5 || r.width < 8;
        }).map((th) => th.textContent.trim());
        return {scrollWidth: table.scrollWidth, clientWidth: panel.clientWidth,
                scrolls: panel.scrollWidth > panel.clientWidth, cut};
    }""", [table, panel])


def cm_rows(page) -> list[list[str]]:
    """The waypoint table's values, as typed."""
    return page.eval_on_selector_all(
        "#wp-body tr[data-row]",
        "rows => rows.map(r => [...r.querySelectorAll('input')].map(i => i.value))")


def number_in(text: str) -> float:
    m = re.search(r"-?\d+(\.\d+)?", text)
    assert m, f"no number in {text!r}"
    return float(m.group())
