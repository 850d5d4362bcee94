"""``br2lab doctor`` on real broken set-ups (issue 19, item 4): a read-only data folder, one
that cannot be made, a port taken, a bridge that is down, a latched bridge fault, a wrong
calibration id, a missing serial port, a store from a newer release, a clock behind the store,
a disk too full; each named in the output with what to do, and exit 0 only when all pass. The
bridges are real processes over ZeroMQ; the doctor must leave them as it found them."""

from __future__ import annotations

import json
import os
import shutil
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from br2lab.cli import main
from br2lab.rig.harness import BridgeProcess, NullModem
from br2lab.rig.regulator import ZmqRegulator
from br2lab.service.process import ServiceProcess, free_port

STORE_0_1_0 = Path(__file__).resolve().parents[1] / "runs" / "data" / "store-release-0.1.0.sqlite3"


def doctor(capsys, tmp_path, *args, data=None) -> tuple[int, dict]:
    """Run ``br2lab doctor --json`` here; returns its exit status and checks by name."""
    data = data or tmp_path / "data"
    base = ["doctor", "--json", "--data-dir", str(data)]
    if "--port" not in args:
        base += ["--port", str(free_port())]
    code = main(base + [str(a) for a in args])
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] == (code == 0)
    return code, {c["name"]: c for c in report["checks"]}


def failed(checks: dict) -> list[str]:
    return [name for name, c in checks.items() if not c["ok"]]


def rig_file(tmp_path: Path, transport: str = 'kind = "sim"', digitizer: str = 'kind = "sim"',
             name: str = "doctor") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'name = "{name}"\n[transport]\n{transport}\n[digitizer]\n{digitizer}\n')
    return path


def zmq_rig(tmp_path: Path, endpoint: str, extra: str = "") -> Path:
    return rig_file(tmp_path, f'kind = "zmq"\nendpoint = "{endpoint}"\n'
                              f'request_timeout_s = 0.2\nretries = 2\n{extra}')


@pytest.fixture
def bridge():
    """A sim bridge process with the longest watchdog, so only a fault of the test latches."""
    with BridgeProcess(zmq="tcp://127.0.0.1:*", heartbeat_timeout_s=60.0) as proc:
        yield proc


def test_a_ready_computer_passes_every_check(capsys, tmp_path):
    code, checks = doctor(capsys, tmp_path)
    assert code == 0, failed(checks)
    assert list(checks) == ["python", "torch", "model, policy", "web UI", "data folder",
                            "free space", "run store", "lock", "port", "rig file", "bridge",
                            "digitizer port", "monotonic clock", "wall clock"]
    assert "CPU build" in checks["torch"]["found"]


def test_each_problem_is_a_line_with_what_to_do(capsys, tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        code = main(["doctor", "--data-dir", str(tmp_path / "data"), "--port", str(port)])
    out = capsys.readouterr().out
    assert code == 1
    lines = out.splitlines()
    assert lines[0].startswith("br2lab doctor ")
    fail = next(i for i, line in enumerate(lines) if line.split()[:2] == ["FAIL", "port"])
    assert f"127.0.0.1:{port}" in lines[fail] and "not by br2lab" in lines[fail]
    assert "fix: stop the program on port" in lines[fail + 1]
    assert lines[-1] == "1 problem(s): port"


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("unshare"),
                    reason="a read-only mount needs root (mount namespaces)")
def test_a_read_only_data_folder(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    script = 'mount -t tmpfs -o ro,size=1m tmpfs "$1" && shift && exec "$@"'
    done = subprocess.run(["unshare", "--mount", "sh", "-c", script, "sh", str(folder),
                           sys.executable, "-m", "br2lab.cli", "doctor", "--json", "--data-dir",
                           str(folder), "--port", str(free_port())],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr
    checks = {c["name"]: c for c in json.loads(done.stdout)["checks"]}
    assert failed(checks) == ["data folder"]
    assert "not writable: Read-only file system" in checks["data folder"]["found"]
    assert "--data-dir" in checks["data folder"]["fix"]


def test_a_data_folder_that_cannot_be_made(capsys, tmp_path):
    (tmp_path / "a-file").write_text("")
    code, checks = doctor(capsys, tmp_path, data=tmp_path / "a-file" / "data")
    assert code == 1 and failed(checks) == ["data folder"]
    assert "a-file is not a folder" in checks["data folder"]["found"]


def test_a_disk_too_full(capsys, tmp_path):
    code, checks = doctor(capsys, tmp_path, "--min-free-mb", 1e12)
    assert code == 1 and failed(checks) == ["free space"]
    assert "free space on that disk" in checks["free space"]["fix"]


def test_a_store_from_a_newer_release_and_one_from_an_older(capsys, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    with sqlite3.connect(data / "runs.sqlite3") as db:
        db.execute("CREATE TABLE runs (id INTEGER PRIMARY KEY)")
        db.execute("PRAGMA user_version = 99")
    db.close()
    code, checks = doctor(capsys, tmp_path, data=data)
    assert code == 1 and failed(checks) == ["run store"]
    assert "schema 99, written by a newer br2lab" in checks["run store"]["found"]
    shutil.copy(STORE_0_1_0, data / "runs.sqlite3")
    code, checks = doctor(capsys, tmp_path, data=data)
    assert code == 0, failed(checks)
    assert "schema 0: upgraded to" in checks["run store"]["found"]


def test_a_wall_clock_behind_the_store(capsys, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    shutil.copy(STORE_0_1_0, data / "runs.sqlite3")
    tomorrow = time.time() + 86_400
    os.utime(data / "runs.sqlite3", (tomorrow, tomorrow))     # written by a clock that was right
    code, checks = doctor(capsys, tmp_path, data=data)
    assert code == 1 and failed(checks) == ["wall clock"]
    assert "before the run store's last write" in checks["wall clock"]["found"]
    assert "set the clock" in checks["wall clock"]["fix"]


def test_a_bad_rig_file(capsys, tmp_path):
    rig = rig_file(tmp_path, 'kind = "zmq"')                     # no endpoint
    code, checks = doctor(capsys, tmp_path, "--rig", rig)
    assert code == 1 and failed(checks) == ["rig file", "bridge"]
    assert "transport" in checks["rig file"]["found"] and "endpoint" in checks["rig file"]["found"]
    assert checks["bridge"]["found"] == "not checked: the rig file does not load"


def test_a_bridge_that_is_down(capsys, tmp_path):
    rig = zmq_rig(tmp_path, f"tcp://127.0.0.1:{free_port()}")
    code, checks = doctor(capsys, tmp_path, "--rig", rig)
    assert code == 1 and failed(checks) == ["bridge"]
    assert "no answer from tcp://127.0.0.1:" in checks["bridge"]["found"]
    assert "start the bridge" in checks["bridge"]["fix"]


def test_a_bridge_with_a_latched_fault(capsys, tmp_path, bridge):
    regulator = ZmqRegulator(bridge.endpoint)
    regulator.connect()
    regulator.estop("hose off")
    regulator.close(vent=False)
    code, checks = doctor(capsys, tmp_path, "--rig", zmq_rig(tmp_path, bridge.endpoint))
    assert code == 1 and failed(checks) == ["faults"]
    assert "latched: ESTOP" in checks["faults"]["found"]
    assert "Clear on the web UI's Rig view" in checks["faults"]["fix"]
    assert "state FAULT" in checks["bridge"]["found"]
    assert "not pinned" in checks["calibration"]["found"]


def test_a_rig_file_that_expects_another_calibration(capsys, tmp_path, bridge):
    rig = zmq_rig(tmp_path, bridge.endpoint, 'expected_cal_id = "bend=bend-0000;rot1=x;rot2=y"')
    code, checks = doctor(capsys, tmp_path, "--rig", rig)
    assert code == 1 and failed(checks) == ["calibration"]
    found = checks["calibration"]["found"]
    assert "the bridge runs 'bend=nominal-180;rot1=nominal-180;rot2=nominal-180'" in found
    assert "the rig file expects 'bend=bend-0000;rot1=x;rot2=y'" in found


def test_the_doctor_arms_vents_and_feeds_nothing(capsys, tmp_path, bridge):
    regulator = ZmqRegulator(bridge.endpoint)
    regulator.connect()
    regulator.arm()
    regulator.set({"bend": 30.0})
    regulator.close(vent=False)               # a host that stopped talking mid-run
    _, before = ZmqRegulator(bridge.endpoint).probe()
    t0 = time.monotonic()
    code, checks = doctor(capsys, tmp_path, "--rig", zmq_rig(tmp_path, bridge.endpoint))
    assert code == 0, failed(checks)
    assert "state ARMED" in checks["bridge"]["found"]
    t1 = time.monotonic()
    _, after = ZmqRegulator(bridge.endpoint).probe()
    assert after["state"] == "ARMED" and after["last_seq"] == before["last_seq"]
    assert after["applied_kpa"]["bend"] == pytest.approx(30.0)       # not vented
    # the watchdog's count went on all along: nothing the doctor sent fed it (the ages were read
    # before t0 and after t1, on the clock this process shares with the bridge; 4 decimals)
    assert after["heartbeat_age_s"] - before["heartbeat_age_s"] >= (t1 - t0) - 0.001


def test_the_digitizer_port_missing_and_there(capsys, tmp_path):
    missing = rig_file(tmp_path, digitizer='kind = "microscribe"\nport = "/dev/ttyNO-SUCH-br2"',
                       name="missing")
    code, checks = doctor(capsys, tmp_path, "--rig", missing)
    assert code == 1 and failed(checks) == ["digitizer port"]
    assert checks["digitizer port"]["found"] == "no serial port /dev/ttyNO-SUCH-br2"
    assert "plug the MicroScribe's serial adapter in" in checks["digitizer port"]["fix"]
    with NullModem() as cable:
        there = rig_file(tmp_path, digitizer=f'kind = "microscribe"\nport = "{cable.port_a}"',
                         name="there")
        code, checks = doctor(capsys, tmp_path, "--rig", there)
        assert code == 0, failed(checks)
        assert checks["digitizer port"]["found"].startswith(f"{cable.port_a} opens")
        assert cable.bytes_relayed == 0                  # opened, nothing sent to the unit


@pytest.mark.slow
def test_beside_a_running_service(capsys, tmp_path):
    with ServiceProcess(tmp_path / "data", token="t") as server:
        code, checks = doctor(capsys, tmp_path, "--port", server.port, data=tmp_path / "data")
        assert code == 0, failed(checks)
        assert checks["lock"]["found"].startswith(
            f"held by a running br2lab service (pid {server.proc.pid})")
        assert f"127.0.0.1:{server.port} is br2lab" in checks["port"]["found"]
        assert "the service is running" in checks["port"]["found"]


def test_serial_lines_a_running_service_holds_are_left_alone(capsys, tmp_path):
    from br2lab.runs.store import hold_data_folder, release_data_folder

    data = hold_data_folder(tmp_path / "data")          # as a service holds it
    try:
        with NullModem() as cable:
            rig = rig_file(tmp_path, f'kind = "serial"\nport = "{cable.port_a}"',
                           f'kind = "microscribe"\nport = "{cable.port_b}"')
            code, checks = doctor(capsys, tmp_path, "--rig", rig, data=data)
            assert code == 0, failed(checks)
            assert checks["lock"]["found"].startswith(f"held by a running br2lab service (pid "
                                                      f"{os.getpid()})")
            assert "not probed, the running service" in checks["bridge"]["found"]
            assert "not opened, the running service" in checks["digitizer port"]["found"]
            assert cable.bytes_relayed == 0              # not a byte on either line
    finally:
        release_data_folder(data)
