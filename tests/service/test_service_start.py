"""``br2lab serve`` as it starts and restarts: the token (in the printed address's fragment, kept
in the data folder at 0600, rotated on demand, never in the access log), one service per data
folder, the port checked and bound before the store is opened, an unknown policy refused, and a
restart with a fault latched on the bridge."""

from __future__ import annotations

import os
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from br2bridge import protocol as wire
from br2lab.rig.harness import BridgeProcess
from br2lab.service.process import ServiceProcess, free_port
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import AUTH, CEILING_S, TOKEN

pytestmark = pytest.mark.slow


def bridge_status(endpoint: str) -> dict:
    """The bridge's status on a socket of our own, no session: nothing fed to its watchdog."""
    import json

    import zmq

    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    try:
        sock.send(wire.encode_json(wire.request("status", id=1)))
        assert sock.poll(5000), "the bridge did not answer"
        return json.loads(sock.recv())
    finally:
        sock.close(0)


def serve(data_dir, *args, token: str | None = None, env_extra=None) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "BR2LAB_TOKEN"}
    env["BR2LAB_DATA_DIR"] = str(data_dir)
    if token:
        env["BR2LAB_TOKEN"] = token
    env.update(env_extra or {})
    return subprocess.Popen([sys.executable, "-m", "br2lab.cli", "serve", *args], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def printed_token(proc: subprocess.Popen, port: int) -> str:
    printed, end = "", time.monotonic() + CEILING_S
    while "#token=" not in printed:
        assert time.monotonic() < end and proc.poll() is None, printed
        printed += proc.stderr.readline()
    assert f"http://127.0.0.1:{port}/#token=" in printed and "?token=" not in printed
    return printed.split("#token=", 1)[1].split()[0]


def wait_up(url: str) -> None:
    end = time.monotonic() + CEILING_S
    while True:
        try:
            if httpx.get(url + "/health", timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            pass
        assert time.monotonic() < end, "the service did not answer"
        time.sleep(0.1)


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    proc.wait(CEILING_S)


def clear_ok(url: str, token: str) -> int:
    return httpx.post(url + "/rig/clear", json={"latch": None},
                      headers={"Authorization": f"Bearer {token}"}, timeout=CEILING_S).status_code


def test_the_token_is_kept_in_the_data_folder_and_rotated_on_demand(tmp_path):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = serve(tmp_path, "--port", str(port))
    try:
        token = printed_token(proc, port)
        assert len(token) >= 20
        path = tmp_path / "token"
        assert path.read_text().strip() == token
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        wait_up(url)
        assert clear_ok(url, "nope") == 401 and clear_ok(url, token) == 200
    finally:
        stop(proc)
    proc = serve(tmp_path, "--port", str(port))            # a restart keeps it
    try:
        assert printed_token(proc, port) == token
    finally:
        stop(proc)
    proc = serve(tmp_path, "--port", str(port), "--new-token")
    try:
        rotated = printed_token(proc, port)
        assert rotated != token and path.read_text().strip() == rotated
        wait_up(url)
        assert clear_ok(url, token) == 401 and clear_ok(url, rotated) == 200
    finally:
        stop(proc)
    path.chmod(0o644)                                      # readable by others: not secret now
    proc = serve(tmp_path, "--port", str(port))
    try:
        assert printed_token(proc, port) not in (token, rotated)
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
    finally:
        stop(proc)


def test_the_token_never_reaches_the_access_log(tmp_path):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = tmp_path / "serve.log"
    env = {k: v for k, v in os.environ.items() if k != "BR2LAB_TOKEN"}
    env["BR2LAB_DATA_DIR"] = str(tmp_path / "data")
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "br2lab.cli", "serve", "--port",
                                 str(port), "--log-level", "info"], env=env, stdout=out,
                                stderr=subprocess.STDOUT)
    try:
        wait_up(url)
        token = (tmp_path / "data" / "token").read_text().strip()
        httpx.get(f"{url}/?token={token}")                 # an old address, typed by hand
        httpx.get(f"{url}/health?token={token}&x=1")
        httpx.get(f"{url}/#token={token}")                 # the printed one: not even sent
        time.sleep(0.5)
    finally:
        stop(proc)
    text = log.read_text()
    assert 'GET /?token=<redacted> HTTP/1.1" 200' in text
    assert text.count(token) == 2                          # the two lines printed at start
    assert "GET /health?token=<redacted>&x=1" in text


def test_a_second_service_on_the_same_data_folder_exits_at_once_and_touches_nothing(tmp_path):
    with ServiceProcess(tmp_path, token=TOKEN) as first:
        # a run that is still live however long the second services take to start and exit
        run = httpx.post(first.url + "/runs", json={"waypoints": PAPER_WAYPOINTS, "load_g": 0,
                         "method": "exact", "settle_s": 60.0}, headers=AUTH,
                         timeout=CEILING_S).json()
        for port in (free_port(), first.port):              # a free port, and the same one
            second = serve(tmp_path, "--port", str(port), token=TOKEN)
            out = second.communicate(timeout=CEILING_S)[1]
            assert second.returncode == 2, out
            assert "in use by another br2lab service" in out and str(first.proc.pid) in out
        live = httpx.get(f"{first.url}/runs/{run['id']}", timeout=CEILING_S).json()
        assert live["state"] == "running", live
        events = httpx.get(f"{first.url}/runs/{run['id']}/export",
                           timeout=CEILING_S).json()["events"]
        assert not [e for e in events if e["data"].get("state") == "interrupted"]
        assert httpx.get(first.url + "/health", timeout=CEILING_S).status_code == 200


def test_the_port_is_bound_before_the_store_is_opened(tmp_path):
    """A service killed mid-run left its run 'running'; a restart on a port in use must fail
    without marking it (only a start that serves may), and say why."""
    server = ServiceProcess(tmp_path, token=TOKEN)
    run = httpx.post(server.url + "/runs", json={"waypoints": PAPER_WAYPOINTS, "load_g": 0,
                     "method": "exact", "settle_s": 2.0}, headers=AUTH, timeout=CEILING_S).json()
    server.kill()
    server.stop()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = serve(tmp_path, "--port", str(port), token=TOKEN)
        out = proc.communicate(timeout=CEILING_S)[1]
    assert proc.returncode == 2 and f"cannot listen on 127.0.0.1:{port}" in out, out
    from br2lab.runs.store import RunStore

    store = RunStore(tmp_path / "runs.sqlite3")           # opening it now marks it, once
    try:
        assert store.interrupted_on_open == [run["id"]]
    finally:
        store.close()


@pytest.mark.parametrize("args, message", [
    (("--port", "99999"), "--port: must be in 1..65535, got 99999"),
    (("--port", "0"), "--port: must be in 1..65535, got 0"),
    (("--port", "http"), "--port: expected a port number"),
    (("--policy", "nope"), "policy: unknown policy 'nope'; known:"),
    (("--policy", "../policies/paper"), "policy: unknown policy"),
    (("--max-connections", "10"), "max_connections must be >="),
    (("--new-token",), "--new-token: BR2LAB_TOKEN is set"),
    (("--arm", "br2-two-segment", "--rig", "sim"),   # (without --rig: the arm's own sim rig)
     "for_arm = 'br2': this rig is wired for arm br2, but the arm in use is br2-two-segment "
     "(channels prox_bend,"),
    (("--arm", "nope"), "arm 'nope'"),
    (("--arm", "br2-two-segment", "--model",
      str(Path(__file__).resolve().parents[2] / "models" / "nominal.json")),
     "not of arm br2-two-segment"),
    (("--rig", "sim"), "but the arm in use is bend-twist (channels"),   # BR2LAB_ARM, below
])
def test_bad_options_are_refused_at_start(tmp_path, args, message):
    env = {"BR2LAB_ARM": "bend-twist"} if args == ("--rig", "sim") else None
    proc = serve(tmp_path, *args, token=TOKEN, env_extra=env)
    out = proc.communicate(timeout=120)[1]
    assert proc.returncode == 2 and message in out, out
    assert not (tmp_path / "runs.sqlite3").exists()


def test_a_restart_with_link_lost_latched_refuses_runs_naming_it(tmp_path):
    """The service is killed mid-run; the bridge vents and latches LINK_LOST on its watchdog.
    The restarted service answers POST /runs with 409 naming LINK_LOST (not a 202 whose run
    then fails), until the operator clears the latch GET /rig shows."""
    with BridgeProcess(zmq="tcp://127.0.0.1:*", heartbeat_timeout_s=1.0) as bridge:
        rig = tmp_path / "zmq.toml"
        rig.write_text(f'name = "zmq"\n[transport]\nkind = "zmq"\nendpoint = "{bridge.endpoint}"'
                       '\n[digitizer]\nkind = "none"\n')
        first = ServiceProcess(tmp_path / "data", rig=rig, token=TOKEN)
        httpx.post(first.url + "/runs", json={"waypoints": PAPER_WAYPOINTS, "load_g": 0,
                                              "method": "exact",
                   "settle_s": 1.0}, headers=AUTH, timeout=CEILING_S).raise_for_status()
        time.sleep(0.5)
        first.kill()
        first.stop()
        end = time.monotonic() + 20                       # asked without heartbeating
        while not any(f["code"] == "LINK_LOST" for f in bridge_status(bridge.endpoint)["faults"]):
            assert time.monotonic() < end, "the bridge never latched LINK_LOST"
            time.sleep(0.1)
        with ServiceProcess(tmp_path / "data", rig=rig, token=TOKEN) as second:
            body = {"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                    "method": "exact", "settle_s": 0.0}
            refused = httpx.post(second.url + "/runs", json=body, headers=AUTH, timeout=CEILING_S)
            assert refused.status_code == 409 and "LINK_LOST" in refused.json()["detail"]
            assert [r["state"] for r in httpx.get(second.url + "/runs").json()] == [
                "interrupted"]                              # only the killed one's run
            rig_state = httpx.get(second.url + "/rig", timeout=CEILING_S).json()
            assert rig_state["state"] == "FAULT" and rig_state["latch"]
            assert httpx.post(second.url + "/rig/clear", json={"latch": rig_state["latch"]},
                              headers=AUTH, timeout=CEILING_S).status_code == 200
            started = httpx.post(second.url + "/runs", json=body, headers=AUTH, timeout=CEILING_S)
            assert started.status_code == 202, started.text


def children_of(pid: int) -> list[int]:
    return [int(p) for task in Path(f"/proc/{pid}/task").iterdir()
            for p in (task / "children").read_text().split()]


@pytest.mark.parametrize("end", ["stop", "kill"])
def test_the_planning_workers_end_with_the_service(tmp_path, end):
    """Stopped (SIGTERM) or killed (SIGKILL, no shutdown at all): no process of the service
    stays behind, holding a core and the policy in memory."""
    server = ServiceProcess(tmp_path, token=TOKEN)
    assert httpx.post(server.url + "/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0},
                      timeout=CEILING_S).status_code == 200
    children = children_of(server.proc.pid)
    assert len(children) >= 2, children
    if end == "kill":
        server.kill()
    server.stop()
    end_by = time.monotonic() + 20
    while alive := [c for c in children if Path(f"/proc/{c}").exists()
                    and b"zombie" not in Path(f"/proc/{c}/status").read_bytes().lower()]:
        assert time.monotonic() < end_by, f"still running after the service: {alive}"
        time.sleep(0.2)


def test_a_planning_worker_that_dies_is_replaced(tmp_path):
    """SIGKILL the workers (two planning, two reading): a plan or a read asked for then is a
    503 (retry), and the service plans and reads again with new workers; nothing else is
    disturbed."""
    import signal

    with ServiceProcess(tmp_path, token=TOKEN) as server:
        body = {"waypoints": PAPER_WAYPOINTS, "load_g": 0, "method": "exact"}
        assert httpx.post(server.url + "/plan", json=body, timeout=CEILING_S).status_code == 200
        children = children_of(server.proc.pid)
        workers = [pid for pid in children if b"spawn_main" in
                   Path(f"/proc/{pid}/cmdline").read_bytes()]
        assert len(workers) == 4, children
        for pid in workers:
            os.kill(pid, signal.SIGKILL)
        time.sleep(0.5)
        for ask, answer in ((lambda: httpx.post(server.url + "/plan", json=body,
                                                 timeout=CEILING_S), 200),
                            (lambda: httpx.get(server.url + "/runs/1", timeout=CEILING_S),
                             404)):                 # read by a reading worker: no such run
            statuses = []
            end = time.monotonic() + CEILING_S
            while not statuses or statuses[-1] != answer:
                assert time.monotonic() < end, statuses
                statuses.append(ask().status_code)
            assert set(statuses) <= {answer, 503}, statuses
        assert httpx.get(server.url + "/rig", timeout=CEILING_S).json()["connected"]
