"""Helpers of the service tests: an app on the simulated rig with its own run store."""

from __future__ import annotations

import json
import time
from pathlib import Path

from fastapi.testclient import TestClient

from br2lab.service.app import create_app
from br2lab.service.settings import Settings

TOKEN = "test-token-br2lab"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
FAST = 0.02
"""settle_s of test runs: long enough to sample, short enough for a quick suite."""
CEILING_S = 300.0
"""How long a test waits for a state (a run's end, a server's start, a reply) before it calls it
failed: a ceiling for a machine loaded by others, never a speed check (speed is the
benchmarks')."""


def make_client(tmp_path: Path, **settings) -> TestClient:
    """A test client on a fresh app; it names the service 127.0.0.1, a Host the service takes
    (TestClient's own ``testserver`` is refused like any other name)."""
    return TestClient(create_app(Settings(data_dir=tmp_path, token=TOKEN, **settings)),
                      base_url="http://127.0.0.1")


def clear(client: TestClient, **headers) -> dict:
    """Release whatever GET /rig shows latched (as an operator who looked would)."""
    latch = client.get("/rig").json()["latch"]
    reply = client.post("/rig/clear", json={"latch": latch}, headers=AUTH | headers)
    assert reply.status_code == 200, reply.text
    return reply.json()


def wait_state(client: TestClient, run_id: int, states,
               timeout_s: float = CEILING_S) -> dict:
    """Poll a run until its state is one of ``states`` (generous timeout, not a speed check);
    fails at once when the run has ended otherwise (that state can never come)."""
    from br2lab.runs.store import END_STATES

    states = (states,) if isinstance(states, str) else tuple(states)
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        run = client.get(f"/runs/{run_id}").json()
        if run["state"] in states:
            return run
        if run["state"] in END_STATES:
            raise AssertionError(f"run {run_id} ended {run['state']!r} ({run['reason']}), "
                                 f"wanted {states}")
        time.sleep(0.02)
    raise AssertionError(f"run {run_id} still {run['state']!r}, wanted {states}")


def read_events(client: TestClient, run_id: int, **params) -> list[tuple[int | None, str, dict]]:
    """Every (id, kind, data) of a run's SSE stream until it ends."""
    out, event_id, kind, data = [], None, None, ""
    with client.stream("GET", f"/runs/{run_id}/events", params=params) as reply:
        assert reply.status_code == 200
        assert reply.headers["content-type"].startswith("text/event-stream")
        for line in reply.iter_lines():
            if not line:
                if kind:
                    out.append((event_id, kind, json.loads(data or "{}")))
                event_id, kind, data = None, None, ""
            elif line.startswith("id: "):
                event_id = int(line[4:])
            elif line.startswith("event: "):
                kind = line[7:]
            elif line.startswith("data: "):
                data += line[6:]
    return out


FAST_RIG = """name = "{name}"
[sim]
tau_s = 0.005
noise_kpa = 0.0
hysteresis_kpa = 0.0
accuracy_fs = 0.0
[digitizer]
kind = "{digitizer}"
{digitizer_lines}
[run]
settle_s = {settle_s}
samples_per_step = 2
sample_rate_hz = 100.0
{arm}
"""
"""A simulated rig whose regulators settle at once (tau 5 ms, no hysteresis, noise or error):
what a test needs to run sessions and fits in seconds."""


def fast_rig(folder, name: str, *, digitizer: str = "sim", digitizer_lines: str = "",
             arm: str = "", settle_s: float = 0.02):
    """The ``FAST_RIG`` file ``folder/<name>.toml`` (its path)."""
    from pathlib import Path

    path = Path(folder) / f"{name}.toml"
    path.write_text(FAST_RIG.format(name=name, digitizer=digitizer, settle_s=settle_s,
                                    digitizer_lines=digitizer_lines, arm=arm))
    return path
