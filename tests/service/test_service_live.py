"""The service as it is deployed: ``br2lab serve`` on a loopback port, the bridge as a separate
process over ZeroMQ, driven with the Python client. Includes the crash-durability test."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import httpx
import pytest

from br2lab.cli import main
from br2lab.client import ApiError, Client
from br2lab.rig.harness import BridgeProcess
from br2lab.service.process import ServiceProcess
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import TOKEN

pytestmark = pytest.mark.slow


def Server(rig: Path, data_dir: Path) -> ServiceProcess:
    return ServiceProcess(data_dir, rig=rig, token=TOKEN)


def start_and_wait_for_setpoints(lab: Client, n: int) -> int:
    """Start the paper's waypoints (settle 0.1 s) and return once n setpoints are stored."""
    run_id = lab.run(PAPER_WAYPOINTS, 0.0, method="exact", settle_s=0.1)
    end = time.monotonic() + 60
    while lab.get_run(run_id)["n_setpoints"] < n:
        assert time.monotonic() < end, "the run never got going"
        time.sleep(0.02)
    return run_id


@pytest.fixture
def bridge():
    with BridgeProcess(zmq="tcp://127.0.0.1:*", heartbeat_timeout_s=1.0) as b:
        yield b


@pytest.fixture
def rig_file(tmp_path, bridge):
    path = tmp_path / "zmq-sim.toml"
    path.write_text(f'name = "zmq-sim"\n[transport]\nkind = "zmq"\nendpoint = "{bridge.endpoint}"\n'
                    '[digitizer]\nkind = "sim"\n[run]\nsettle_s = 0.02\n')
    return path


def test_run_over_zeromq_to_a_bridge_process(tmp_path, rig_file, bridge):
    server = Server(rig_file, tmp_path)
    try:
        with Client(server.url, token=TOKEN) as lab:
            rig = lab.rig()
            assert rig["connected"] and rig["bridge"]["boot_id"] == bridge.boot_id
            plan = lab.plan(PAPER_WAYPOINTS, method="exact")
            seen: list[str] = []
            run_id = lab.run(plan=plan, settle_s=0.02)
            with pytest.raises(ApiError) as busy:
                lab.run(PAPER_WAYPOINTS, 0.0, method="exact")
            assert busy.value.status == 409
            run = lab.wait(run_id, progress=lambda kind, data: seen.append(kind))
            assert run["state"] == "done", run["reason"]
            assert seen.count("setpoint") == len(plan["steps"]) == run["n_setpoints"]
            assert seen.count("sample") == len(plan["steps"])
            report = lab.report(run_id)
            assert report["summary"]["n_measured"] == 4
            with pytest.raises(ApiError) as unauth:
                Client(server.url, token="wrong").clear_fault(None)
            assert unauth.value.status == 401
    finally:
        server.stop()


def test_crash_mid_run_loses_no_acknowledged_setpoint(tmp_path, rig_file, bridge):
    server = Server(rig_file, tmp_path)
    acknowledged: list[dict] = []
    try:
        lab = Client(server.url, token=TOKEN)
        run_id = lab.run(PAPER_WAYPOINTS, 0.0, method="exact", settle_s=0.15)

        def follow():
            try:
                for _, kind, data in lab.events(run_id):
                    if kind == "setpoint":
                        acknowledged.append(data)
            except httpx.HTTPError:
                pass                           # the server died under us: expected

        follower = threading.Thread(target=follow, daemon=True)
        follower.start()
        end = time.monotonic() + 60
        while len(acknowledged) < 5:
            assert time.monotonic() < end, "the run never got going"
            time.sleep(0.01)
        server.kill()
        follower.join(10)
        lab.close()
    finally:
        server.stop()
    assert len(acknowledged) >= 5

    restarted = Server(rig_file, tmp_path)
    try:
        with Client(restarted.url, token=TOKEN) as lab:
            run = lab.get_run(run_id)
            assert run["state"] == "interrupted" and "not resumed" in run["reason"]
            stored = httpx.get(f"{restarted.url}/runs/{run_id}/export").json()["setpoints"]
            assert [s["step"] for s in stored][:len(acknowledged)] == \
                [a["step"] for a in acknowledged]
            assert len(stored) < len(lab.plan(PAPER_WAYPOINTS, method="exact")["steps"])
            # the bridge vented by itself once the dead host fell silent, and nothing resumed
            end = time.monotonic() + 10
            while not (rig := lab.rig())["vented"]:
                assert time.monotonic() < end, rig
                time.sleep(0.1)
            assert not rig["armed"]
            assert lab.get_run(run_id)["state"] == "interrupted"
    finally:
        restarted.stop()


def test_bridge_killed_mid_run_fails_the_run_with_the_reason(tmp_path, rig_file, bridge):
    server = Server(rig_file, tmp_path)
    try:
        with Client(server.url, token=TOKEN) as lab:
            run_id = start_and_wait_for_setpoints(lab, 3)
            bridge.kill()
            run = lab.wait(run_id)
            assert run["state"] == "failed"
            assert "lost" in run["reason"].lower() or "bridge" in run["reason"].lower(), run
            rig = lab.rig()
            assert not rig["connected"] and rig["error"]
            with pytest.raises(ApiError) as gone:
                lab.run(PAPER_WAYPOINTS, 0.0, method="exact")
            assert gone.value.status == 503 and "not connected" in str(gone.value)
    finally:
        server.stop()


def test_estop_mid_run_over_zeromq_vents_the_bridge_process(tmp_path, rig_file, bridge):
    from br2lab.rig.regulator import ZmqRegulator

    server = Server(rig_file, tmp_path)
    try:
        with Client(server.url, token=TOKEN) as lab:
            run_id = start_and_wait_for_setpoints(lab, 3)
            assert lab.estop("over ZeroMQ")["vented"]
            run = lab.wait(run_id)
            assert run["state"] == "estopped" and "over ZeroMQ" in run["reason"]
        # ask the bridge itself, on a connection of our own
        observer = ZmqRegulator(bridge.endpoint)
        try:
            observer.connect()                   # hello only: it moves nothing
            status = observer.status()
            assert status.state == "FAULT" and not status.armed
            assert all(v == 0.0 for v in status.applied_kpa.values())
            assert any(f.code == "ESTOP" for f in status.faults)
        finally:
            observer.close(vent=False)
    finally:
        server.stop()


def test_a_run_interrupted_by_a_restart_resumes_from_its_last_completed_waypoint(
        tmp_path, rig_file, bridge):
    server = Server(rig_file, tmp_path)
    try:
        with Client(server.url, token=TOKEN) as lab:
            plan = lab.plan(PAPER_WAYPOINTS, method="exact")
            first = plan["waypoints"][0]["n_steps"]
            run_id = lab.run(plan=plan, settle_s=0.15)
            end = time.monotonic() + 60
            while lab.get_run(run_id)["n_samples"] <= first:   # waypoint 1 measured, 2 begun
                assert time.monotonic() < end, "the run never got going"
                time.sleep(0.02)
            server.kill()
    finally:
        server.stop()
    restarted = Server(rig_file, tmp_path)
    try:
        with Client(restarted.url, token=TOKEN) as lab:
            before = httpx.get(f"{restarted.url}/runs/{run_id}/export").json()
            assert before["run"]["state"] == "interrupted"
            end = time.monotonic() + 30     # the bridge vented when the dead host fell silent
            while not (rig := lab.rig())["faults"]:
                assert time.monotonic() < end, rig
                time.sleep(0.1)
            with pytest.raises(ApiError) as faulted:
                lab.resume(run_id)                               # not over a latched fault
            assert faulted.value.status == 409 and "clear them first" in faulted.value.detail
            lab.clear_fault(rig["latch"])
            assert main(["resume", str(run_id), "--url", restarted.url, "--token", TOKEN]) == 0
            run = lab.get_run(run_id)
            assert run["state"] == "done", run["reason"]
            after = httpx.get(f"{restarted.url}/runs/{run_id}/export").json()
            steps = [s["step"] for s in after["setpoints"]]
            assert steps == sorted(set(steps))                   # none duplicated
            kept = len(before["setpoints"])
            assert after["setpoints"][:kept] == before["setpoints"]   # none lost
            assert after["samples"][:len(before["samples"])] == before["samples"]
            resumed = lab.report(run_id)["resumed"]
            assert len(resumed) == 1 and resumed[0]["step"] == steps[kept]
            done = {s["waypoint"] for s in before["samples"]
                    if s["step"] == plan["waypoints"][s["waypoint"]]["first_step"]
                    + plan["waypoints"][s["waypoint"]]["n_steps"] - 1}
            assert resumed[0]["waypoint"] == max(done) + 1
            assert after["setpoints"][kept]["plan_step"] == \
                plan["waypoints"][resumed[0]["waypoint"]]["first_step"]
            assert lab.report(run_id)["summary"]["n_measured"] == 4
            with pytest.raises(ApiError) as again:
                lab.resume(run_id)                               # done: nothing to resume
            assert again.value.status == 409
    finally:
        restarted.stop()
