"""The bridge's ZeroMQ link under CURVE: keys by ``br2bridge keys``, a bridge process letting in
only the hosts its configuration allows, the host pinning the bridge's key (rig file
``[transport.curve]``), refusals told apart on the host and logged on the bridge, the e-stop
line authenticated as the driver is. Real sockets, a real bridge process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from br2lab.rig import BridgeLostError
from br2lab.rig.harness import HARDWARE_DIR, BridgeProcess
from br2lab.rig.rigfile import RigFileError, parse_rig
from br2lab.service.estop import EStopLine

zmq = pytest.importorskip("zmq")
pytestmark = pytest.mark.skipif(not zmq.has("curve"), reason="libzmq without CURVE")


def br2bridge(*args, cwd=None):
    """``python -m br2bridge ARGS`` as deployed (PYTHONPATH=hardware, nothing of br2lab)."""
    env = dict(os.environ, PYTHONPATH=str(HARDWARE_DIR))
    return subprocess.run([sys.executable, "-m", "br2bridge", *args], cwd=cwd or HARDWARE_DIR,
                          env=env, capture_output=True, text=True, timeout=60)


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    """Key pairs for the bridge, an allowed host and a stranger, made by ``br2bridge keys``."""
    folder = tmp_path_factory.mktemp("keys")
    public = {}
    for name in ("bridge", "host", "stranger"):
        done = br2bridge("keys", str(folder), "--name", name)
        assert done.returncode == 0, done.stderr
        public[name] = done.stdout.strip()
    return folder, public


@pytest.fixture(scope="module")
def curve_bridge(keys):
    folder, public = keys
    bridge = BridgeProcess(zmq="tcp://127.0.0.1:*", pub="tcp://127.0.0.1:*",
                           heartbeat_timeout_s=1.0,
                           extra=["--curve-key", str(folder / "bridge.key_secret"),
                                  "--curve-allow", public["host"]])
    yield bridge
    bridge.close()


def rig(endpoint, bridge_key=None, host_key_file=None, *, timeout_s=0.2, retries=1):
    transport = {"kind": "zmq", "endpoint": endpoint, "request_timeout_s": timeout_s,
                 "retries": retries}
    if bridge_key is not None:
        transport["curve"] = {"bridge_key": bridge_key, "host_key_file": str(host_key_file)}
    return parse_rig({"name": "curve-test", "transport": transport, "digitizer": {"kind": "none"}})


def wait_until(check, timeout_s=20.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = check()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError("condition not met in time")


def test_keys_are_a_pair_the_secret_private_and_never_replaced(keys):
    folder, public = keys
    assert len(public["bridge"]) == 40 and len(set(public.values())) == 3
    assert (folder / "bridge.key_secret").stat().st_mode & 0o777 == 0o600
    assert public["bridge"] in (folder / "bridge.key").read_text()
    again = br2bridge("keys", str(folder), "--name", "bridge")
    assert again.returncode == 2 and "already exists" in again.stderr
    assert public["bridge"] in (folder / "bridge.key").read_text()


def test_an_allowed_host_drives_the_bridge_and_its_estop_line_vents_it(keys, curve_bridge):
    folder, public = keys
    spec = rig(curve_bridge.endpoint, public["bridge"], folder / "host.key_secret",
               timeout_s=1.0, retries=3)
    reg = spec.make_regulator()
    reg.connect()
    line = EStopLine.for_rig(spec)
    try:
        channel = reg.info.channels[0]
        reg.clear_fault()
        reg.arm()
        reg.set({channel: 40.0})
        wait_until(lambda: reg.read().kpa[channel] > 20.0)
        wait_until(lambda: line.fire("curve test"), timeout_s=10)   # a live, authenticated link
        status = wait_until(lambda: (s := reg.status()).faults and s)
        assert status.state == "FAULT" and not status.armed
        assert all(v == 0.0 for v in status.applied_kpa.values())
        assert any("curve test" in f.message for f in status.faults), status.faults
    finally:
        line.close()
        reg.clear_fault()
        reg.close()


@pytest.mark.parametrize("host, ok", [("host", True), ("stranger", False)])
def test_rig_check_connects_over_curve_or_says_it_was_refused(keys, curve_bridge, tmp_path,
                                                              host, ok):
    folder, public = keys
    rigfile = tmp_path / "curve.toml"
    rigfile.write_text(f'name = "curve"\n[transport]\nkind = "zmq"\nendpoint = '
                       f'"{curve_bridge.endpoint}"\n[transport.curve]\nbridge_key = '
                       f'"{public["bridge"]}"\nhost_key_file = "{folder}/{host}.key_secret"\n'
                       '[digitizer]\nkind = "none"\n')
    cli = Path(sys.executable).with_name("br2lab")       # the installed command
    done = subprocess.run([str(cli), "rig", "check", str(rigfile), "--json"],
                          capture_output=True, text=True, timeout=120)
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["curve"] is True and report["ok"] is ok
    if ok:
        assert done.returncode == 0 and report["vented"] is True
    else:
        assert done.returncode == 1 and "refused this host's key" in done.stderr


def test_the_telemetry_is_only_for_allowed_hosts(keys, curve_bridge):
    folder, public = keys
    spec = rig(curve_bridge.endpoint, public["bridge"], folder / "host.key_secret")
    ctx = zmq.Context.instance()
    allowed, plain = ctx.socket(zmq.SUB), ctx.socket(zmq.SUB)
    try:
        spec.transport.curve_keys().secure(allowed)
        for sock in (allowed, plain):
            sock.setsockopt(zmq.SUBSCRIBE, b"")
            sock.connect(curve_bridge.pub_endpoint)
        assert allowed.poll(10_000), "no telemetry over CURVE"
        assert not plain.poll(1_000), "telemetry reached a host without CURVE"
    finally:
        allowed.close(0)
        plain.close(0)


@pytest.mark.parametrize("who", ["no CURVE", "a stranger's key", "another bridge key"])
def test_a_host_the_bridge_does_not_allow_is_refused_and_told_why(keys, curve_bridge, who):
    folder, public = keys
    spec = {"no CURVE": rig(curve_bridge.endpoint),
            "a stranger's key": rig(curve_bridge.endpoint, public["bridge"],
                                    folder / "stranger.key_secret"),
            "another bridge key": rig(curve_bridge.endpoint, public["stranger"],
                                      folder / "host.key_secret")}[who]
    reg = spec.make_regulator()
    with pytest.raises(BridgeLostError) as caught:
        reg.connect()
    reg.close()
    why = {"no CURVE": "handshake failed", "a stranger's key": "refused this host's key",
           "another bridge key": "handshake failed"}[who]
    assert why in str(caught.value)
    line = EStopLine.for_rig(spec)
    try:
        time.sleep(0.5)
        assert not line.fire("from outside"), "an unauthenticated e-stop line reached the bridge"
    finally:
        line.close()


def test_the_bridge_logs_the_refusals(keys):
    folder, public = keys
    bridge = BridgeProcess(zmq="tcp://127.0.0.1:*",
                           extra=["--curve-key", str(folder / "bridge.key_secret"),
                                  "--curve-allow", public["host"]])
    try:
        for spec in (rig(bridge.endpoint),
                     rig(bridge.endpoint, public["bridge"], folder / "stranger.key_secret")):
            reg = spec.make_regulator()
            with pytest.raises(BridgeLostError):
                reg.connect()
            reg.close()
            time.sleep(1.1)                # the log keeps one line a second per cause
    finally:
        bridge.terminate()
    log = bridge.stderr_text()
    bridge.close()
    assert "refused a connection" in log and "handshake failed" in log
    assert f"refused a host whose CURVE key {public['stranger']} is not in" in log


@pytest.mark.parametrize("args, field", [
    (["--curve-allow", "x" * 40], "curve.secret_key_file is required"),
    (["--curve-key", "{bridge}"], "allowed_hosts must list at least one"),
    (["--curve-key", "{bridge}", "--curve-allow", "short"], "allowed_hosts[0]"),
    (["--curve-key", "{public}", "--curve-allow", "{host}"], "holds only a public key"),
    (["--curve-key", "{bridge}", "--curve-allow", "{host}", "--serial", "/dev/null"],
     "secures the ZeroMQ link only"),
])
def test_the_bridge_refuses_a_curve_configuration_naming_the_field(keys, args, field):
    folder, public = keys
    names = {"bridge": str(folder / "bridge.key_secret"), "public": str(folder / "bridge.key"),
             "host": public["host"]}
    args = [a.format(**names) for a in args]
    transport = [] if "--serial" in args else ["--zmq", "tcp://127.0.0.1:*"]
    done = br2bridge("--backend", "sim", *transport, *args)
    assert done.returncode == 2 and field in done.stderr, done.stderr


def test_a_readable_secret_key_is_refused(keys, tmp_path):
    folder, public = keys
    leaked = tmp_path / "host.key_secret"
    leaked.write_bytes((folder / "host.key_secret").read_bytes())
    leaked.chmod(0o644)
    with pytest.raises(RigFileError, match=r"transport\.curve\.host_key_file.*chmod 600"):
        rig("tcp://127.0.0.1:1", public["bridge"], leaked)
    done = br2bridge("--backend", "sim", "--zmq", "tcp://127.0.0.1:*", "--curve-key",
                     str(leaked), "--curve-allow", public["host"])
    assert done.returncode == 2 and "readable by others" in done.stderr


@pytest.mark.parametrize("curve, field", [
    ({"bridge_key": "too short", "host_key_file": "host.key_secret"}, "bridge_key"),
    ({"bridge_key": "{bridge}", "host_key_file": "missing.key_secret"}, "host_key_file"),
    ({"bridge_key": "{bridge}", "host_key_file": "host.key"}, "holds only a public key"),
    ({"bridge_key": "{bridge}"}, "host_key_file"),
])
def test_the_rig_file_refuses_a_curve_table_naming_the_field(keys, curve, field):
    folder, public = keys
    curve = {k: v.format(bridge=public["bridge"]) for k, v in curve.items()}
    transport = {"kind": "zmq", "endpoint": "tcp://127.0.0.1:1", "curve": curve}
    with pytest.raises(RigFileError, match=field) as caught:
        parse_rig({"name": "x", "transport": transport}, base_dir=folder)
    assert "transport.curve" in str(caught.value)


def test_curve_on_a_serial_rig_is_refused(keys):
    folder, public = keys
    transport = {"kind": "serial", "port": "/dev/null",
                 "curve": {"bridge_key": public["bridge"], "host_key_file": "host.key_secret"}}
    with pytest.raises(RigFileError, match=r"transport\.curve.*zmq"):
        parse_rig({"name": "x", "transport": transport}, base_dir=folder)
