"""Helpers of the deployment tests: copies of the checkout, wheels, fresh venvs, commands
started as a user types them (``Process``), a plan and a run over HTTP."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[2]
TORCH = "torch==2.13.0"
INSTALL_TIMEOUT_S = 1800
"""A ceiling for pip, never a speed check: a loaded machine and a cold cache take minutes."""


def source_files(root: Path = REPO) -> list[str]:
    """The checkout's files as a fresh clone (with uncommitted work) has them: tracked and
    untracked files, nothing git ignores (the venv, caches, build output)."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
                         cwd=root, capture_output=True, check=True).stdout.decode()
    return sorted(name for name in out.split("\0") if name and (root / name).is_file())


def copy_files(names, src: Path, dst: Path) -> None:
    for name in names:
        (dst / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src / name, dst / name)


def run(args, *, timeout_s: float = INSTALL_TIMEOUT_S, **kwargs) -> subprocess.CompletedProcess:
    """A command that must succeed; its output is the failure's message."""
    proc = subprocess.run([str(a) for a in args], capture_output=True, text=True,
                          timeout=timeout_s, **kwargs)
    assert proc.returncode == 0, f"{args} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    return proc


def build_wheel(source: Path, out: Path, python: str = sys.executable) -> Path:
    """``pip wheel --no-deps`` of the project in ``source`` (the Dockerfile's build stage)."""
    out.mkdir(parents=True, exist_ok=True)
    run([python, "-m", "pip", "wheel", "--no-deps", "--wheel-dir", out, "."], cwd=source)
    wheels = sorted(out.glob("*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def make_venv(path: Path) -> Path:
    """A fresh virtual environment (no system site-packages); returns its bin folder."""
    run([sys.executable, "-m", "venv", path])
    return path / "bin"


def clean_env(home: Path, **extra: str) -> dict[str, str]:
    """The environment of a fresh login: no PYTHONPATH, no BR2LAB_* of the test session, a home
    folder of its own (so the default data folder is under it)."""
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(home), "LANG": "C.UTF-8"}
    env.update(extra)
    return env


@dataclass
class Installed:
    """br2lab installed from its wheel into a venv of its own."""

    wheel: Path
    bin: Path
    root: Path

    def exe(self, name: str) -> str:
        return str(self.bin / name)


class Process:
    """A command started as a user would type it, its output kept in a log file."""

    def __init__(self, args, *, env: dict[str, str], cwd: Path, log: Path):
        self.args = [str(a) for a in args]
        self.log_path = log
        self._log = open(log, "wb")
        self.proc = subprocess.Popen(self.args, env=env, cwd=cwd, stdin=subprocess.DEVNULL,
                                     stdout=self._log, stderr=subprocess.STDOUT)

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait_for(self, ready, what: str, timeout_s: float = 180.0) -> None:
        """Poll ``ready()`` until it is true (a generous ceiling, not a speed check)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise AssertionError(f"{self.args} exited {self.proc.returncode} before {what}:"
                                     f"\n{self.log()}")
            if ready():
                return
            time.sleep(0.2)
        raise AssertionError(f"{self.args}: no {what} within {timeout_s} s:\n{self.log()}")

    def wait_http(self, url: str, timeout_s: float = 180.0) -> None:
        def answers() -> bool:
            try:
                return httpx.get(url, timeout=5.0).status_code == 200
            except httpx.TransportError:
                return False
        self.wait_for(answers, f"answer at {url}", timeout_s)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._log.close()


def wait_run(client: httpx.Client, run_id: int, timeout_s: float = 300.0) -> dict:
    """Poll a run until it has ended (a generous ceiling, not a speed check)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        run_ = client.get(f"/runs/{run_id}").json()
        if run_["state"] in ("done", "aborted", "estopped", "failed", "interrupted"):
            return run_
        time.sleep(0.1)
    raise AssertionError(f"run {run_id} still {run_['state']!r} after {timeout_s} s")


WAYPOINT = [0.069, -0.012, -0.298]
"""A reachable tip, metres (the README's example)."""


def plan_and_run(url: str, token: str) -> dict:
    """Plan a waypoint, run it to its end over HTTP; returns the ended run."""
    auth = {"Authorization": f"Bearer {token}"}
    with httpx.Client(base_url=url, timeout=60.0) as client:
        plan = client.post("/plan", json={"waypoints": [WAYPOINT], "load_g": 0})
        assert plan.status_code == 200, plan.text
        assert plan.json()["waypoints"][0]["on_target"], plan.json()
        started = client.post("/runs", json={"waypoints": [WAYPOINT], "load_g": 0,
                                             "settle_s": 0.05, "label": "deploy"}, headers=auth)
        assert started.status_code == 202, started.text
        return wait_run(client, started.json()["id"])
