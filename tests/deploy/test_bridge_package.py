"""br2bridge as its own package for the myRIO (issue 19, item 3): Python 3.7 code (checked by
vermin, no 3.7 being installable here), a wheel that installs alone into a clean venv with
nothing of br2lab, a one-file zipapp that runs with nothing installed, and an init script that
``br2bridge install-service`` writes and that starts, reports and stops the bridge (vented).
The host's drivers in this venv drive each over ZeroMQ and over a pseudo-terminal pair."""

from __future__ import annotations

import configparser
import email
import os
import re
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

import br2bridge
import br2lab
from br2lab.rig.harness import NullModem
from br2lab.rig.regulator import SerialRegulator, ZmqRegulator
from br2lab.service.process import free_port
from tests.deploy.envs import INSTALL_TIMEOUT_S, REPO, clean_env, make_venv, run

HARDWARE = REPO / "hardware"
ceiling = pytest.mark.timeout(INSTALL_TIMEOUT_S + 600)    # pip, not a speed check


def vermin(*paths) -> subprocess.CompletedProcess:
    return subprocess.run([Path(sys.executable).with_name("vermin"), "--target=3.7-", "--no-tips",
                           "--violations", "--eval-annotations", *map(str, paths)],
                          capture_output=True, text=True)


def test_the_bridge_is_python_37_code():
    checked = vermin(HARDWARE / "br2bridge")
    assert checked.returncode == 0, checked.stdout + checked.stderr


def test_code_of_python_38_fails_the_check(tmp_path):
    (tmp_path / "newer.py").write_text("import shlex\nif (n := 1):\n    print(shlex.join(['a']))\n")
    checked = vermin(tmp_path / "newer.py")
    assert checked.returncode != 0 and "3.8" in checked.stdout


def test_the_bridge_is_released_with_br2lab():
    assert br2bridge.__version__ == br2lab.__version__


def drive(regulator) -> None:
    """What a host does with a bridge: hello, arm, a setpoint applied, vent."""
    info = regulator.connect()
    try:
        assert info.bridge == f"br2bridge/{br2bridge.__version__}" and info.protocol == 1
        regulator.arm()
        applied = regulator.set({"bend": 20.0, "rot1": 5.0})
        assert applied.applied_kpa["bend"] == pytest.approx(20.0)
        vented = regulator.vent()
        assert vented.state == "SAFE" and all(v == 0.0 for v in vented.applied_kpa.values())
    finally:
        regulator.close()


def ready_fields(proc) -> dict[str, str]:
    """The bridge's ``br2bridge ready ...`` line, as fields."""
    lines = []

    def ready() -> bool:
        lines[:] = [ln for ln in proc.log().splitlines() if ln.startswith("br2bridge ready")]
        return bool(lines)
    proc.wait_for(ready, "its ready line")
    return dict(tok.split("=", 1) for tok in lines[0].split()[2:] if "=" in tok)


def config_file(tmp_path: Path, **fields) -> Path:
    import json

    path = tmp_path / "bridge" / "br2bridge.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"backend": "sim", **fields}))
    return path


# -- install-service ---------------------------------------------------------------------------

def install_service(*args, python=sys.executable, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([str(python), "-m", "br2bridge", "install-service", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd,
                          env=dict(os.environ, PYTHONPATH=str(HARDWARE)))


def test_install_service_dry_run_writes_nothing(tmp_path):
    config = config_file(tmp_path, zmq="tcp://127.0.0.1:5555")
    done = install_service("--config", config, "--init", "sysv", "--root", tmp_path / "root",
                           "--dry-run")
    assert done.returncode == 0, done.stderr
    assert "/etc/init.d/br2bridge" in done.stdout and str(config) in done.stdout
    assert not (tmp_path / "root").exists()


def test_install_service_refuses_a_configuration_the_bridge_would_refuse(tmp_path):
    config = config_file(tmp_path, zmq="tcp://127.0.0.1:5555",
                         channels=[{"name": "bend", "limit_kpa": 172.36,
                                    "calibration": "calibration/bend.csv"}])
    done = install_service("--config", config, "--init", "sysv", "--root", tmp_path / "root")
    assert done.returncode == 2
    assert "calibration/bend.csv does not exist" in done.stderr
    assert not (tmp_path / "root").exists()


def test_install_service_writes_a_systemd_unit(tmp_path):
    config = config_file(tmp_path, zmq="tcp://127.0.0.1:5555")
    done = install_service("--config", config, "--init", "systemd", "--root", tmp_path / "root")
    assert done.returncode == 0, done.stderr
    unit_path = tmp_path / "root" / "etc" / "systemd" / "system" / "br2bridge.service"
    assert oct(unit_path.stat().st_mode & 0o777) == "0o644"
    unit = configparser.ConfigParser(interpolation=None, strict=True)
    unit.read_string(unit_path.read_text())
    service = unit["Service"]
    assert service["ExecStart"].split() == [sys.executable, "-m", "br2bridge", "--config",
                                            str(config)]
    assert service["WorkingDirectory"] == str(config.parent)
    assert service["KillSignal"] == "SIGTERM" and service["SendSIGKILL"] == "no"
    assert service["RestartPreventExitStatus"] == "2"
    assert unit["Install"]["WantedBy"] == "multi-user.target"
    assert "systemctl daemon-reload && systemctl enable --now br2bridge" in done.stdout


def test_the_init_script_starts_reports_and_stops_the_bridge_vented(tmp_path):
    port = free_port()
    config = config_file(tmp_path, zmq=f"tcp://127.0.0.1:{port}")
    pidfile, logfile = tmp_path / "br2bridge.pid", tmp_path / "br2bridge.log"
    done = install_service("--config", config, "--init", "sysv", "--root", tmp_path / "root",
                           "--pidfile", pidfile, "--logfile", logfile)
    assert done.returncode == 0, done.stderr
    script = tmp_path / "root" / "etc" / "init.d" / "br2bridge"
    assert oct(script.stat().st_mode & 0o777) == "0o755"
    assert "### BEGIN INIT INFO" in script.read_text()
    subprocess.run(["sh", "-n", str(script)], check=True)
    env = dict(os.environ, PYTHONPATH=str(HARDWARE))

    def init(action: str) -> subprocess.CompletedProcess:
        return subprocess.run([str(script), action], capture_output=True, text=True, env=env,
                              timeout=120)
    try:
        assert init("status").returncode == 3
        assert init("start").returncode == 0
        pid = int(pidfile.read_text())
        wait_for_line(logfile, "br2bridge ready")
        assert init("status").returncode == 0
        assert init("start").stdout.startswith("br2bridge is running")    # not a second one
        drive(ZmqRegulator(f"tcp://127.0.0.1:{port}"))
        stopped = init("stop")
        assert stopped.returncode == 0, stopped.stderr
        assert "br2bridge vented and stopped" in logfile.read_text()
        assert init("status").returncode == 3 and not pidfile.exists()
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    finally:
        if pidfile.exists():            # a failed test leaves no bridge behind
            try:
                os.kill(int(pidfile.read_text()), signal.SIGTERM)
            except (ProcessLookupError, ValueError):
                pass


def wait_for_line(path: Path, text: str, timeout_s: float = 120.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if path.is_file() and text in path.read_text():
            return
        time.sleep(0.1)
    raise AssertionError(f"{path} has no {text!r}: {path.read_text() if path.exists() else ''}")


# -- the wheel and the zipapp, alone ----------------------------------------------------------

@pytest.mark.slow
@ceiling
def test_the_bridge_wheel_holds_the_bridge_and_says_what_it_needs(bridge_wheel):
    archive = zipfile.ZipFile(bridge_wheel)
    names = archive.namelist()
    assert {n.split("/")[0] for n in names} == {"br2bridge",
                                                f"br2bridge-{br2bridge.__version__}.dist-info"}
    assert "br2bridge/init/br2bridge.sysv" in names and "br2bridge/init/br2bridge.service" in names
    assert "br2bridge/default-channels.json" in names        # the BR²'s, read at start
    meta = email.message_from_string(archive.read(
        f"br2bridge-{br2bridge.__version__}.dist-info/METADATA").decode())
    assert meta["Requires-Python"] == ">=3.7"
    requires = meta.get_all("Requires-Dist")
    assert any(re.match(r"pyserial>=3\.4$", r) for r in requires)
    assert any(r.startswith("pyzmq") and "extra == \"zmq\"" in r for r in requires)
    assert any(r.startswith("nifpga") and "extra == \"nifpga\"" in r for r in requires)


@pytest.mark.slow
@ceiling
def test_the_bridge_wheel_alone_in_a_clean_venv_drives_over_zeromq_and_a_pty(
        bridge_wheel, processes, tmp_path):
    bin_dir = make_venv(tmp_path / "venv")
    run([bin_dir / "python", "-m", "pip", "install", "-q", f"{bridge_wheel}[zmq]"])
    env = clean_env(tmp_path)
    nothing = subprocess.run([bin_dir / "python", "-c", "import br2lab"], env=env, cwd=tmp_path,
                             capture_output=True, text=True)
    assert nothing.returncode != 0 and "No module named 'br2lab'" in nothing.stderr
    bridge = processes([bin_dir / "br2bridge", "--backend", "sim", "--zmq", "tcp://127.0.0.1:*"],
                       env=env, cwd=tmp_path, log=tmp_path / "zmq.log")
    drive(ZmqRegulator(ready_fields(bridge)["zmq"]))
    with NullModem() as cable:
        bridge = processes([bin_dir / "br2bridge", "--backend", "sim", "--serial", cable.port_b],
                           env=env, cwd=tmp_path, log=tmp_path / "serial.log")
        assert ready_fields(bridge)["serial"] == cable.port_b
        drive(SerialRegulator(cable.port_a))
        bridge.stop()


@pytest.mark.slow
@ceiling
def test_the_zipapp_runs_with_nothing_installed(processes, tmp_path):
    pyz = tmp_path / "br2bridge.pyz"
    run([sys.executable, HARDWARE / "make_zipapp.py", "--out", pyz], cwd=REPO)
    bin_dir = tmp_path / "bare" / "bin"
    run([sys.executable, "-m", "venv", "--without-pip", bin_dir.parent])   # nothing at all
    env = clean_env(tmp_path)
    bare = subprocess.run([bin_dir / "python", "-I", "-c", "import serial"], env=env,
                          capture_output=True, text=True)
    assert bare.returncode != 0                                   # pyserial is in the zipapp
    version = run([bin_dir / "python", "-I", pyz, "--version"], env=env, cwd=tmp_path).stdout
    assert version.strip() == f"br2bridge {br2bridge.__version__}"
    with NullModem() as cable:
        bridge = processes([bin_dir / "python", "-I", pyz, "--backend", "sim", "--serial",
                            cable.port_b], env=env, cwd=tmp_path, log=tmp_path / "pyz.log")
        ready_fields(bridge)
        drive(SerialRegulator(cable.port_a))
        bridge.stop()
    assert "br2bridge vented and stopped" in bridge.log()
    config = config_file(tmp_path, serial="/dev/ttyS1")
    done = subprocess.run([bin_dir / "python", "-I", pyz, "install-service", "--config", config,
                           "--init", "systemd", "--root", tmp_path / "root"], env=env,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    unit = (tmp_path / "root" / "etc" / "systemd" / "system" / "br2bridge.service").read_text()
    assert f"ExecStart={bin_dir / 'python'} {pyz} --config {config}" in unit
