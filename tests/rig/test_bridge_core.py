"""The bridge's core and its own safety, driven directly with a controlled clock.

No socket here (those are in test_bridge_zmq.py / test_bridge_serial.py); this is the state
machine every transport feeds, so each rule is checked once, exactly, and fuzzed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from br2bridge import protocol as wire
from br2bridge.__main__ import DEFAULT_CHANNELS, ConfigError, build_core, build_parser, load_config
from br2bridge.backends import BackendError, SimBackend, ao_code
from br2bridge.calibration import (
    CalibrationError,
    NominalCalibration,
    TableCalibration,
    load_calibration,
)
from br2bridge.core import BridgeConfig, BridgeCore, ChannelConfig
from br2lab.physics.arm import LEGACY_ARM, load_arm

HARDWARE = Path(__file__).resolve().parents[2] / "hardware"

MAX_KPA = {c: float(k) for c, k in zip(load_arm(LEGACY_ARM).channel_names,
                                         load_arm(LEGACY_ARM).limits_kpa)}
"""The BR²'s channels and limits, from its arm file (what the bridge's default carries)."""


class Clock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def make_core(clock=None, *, timeout=1.0, slew=None, calibration=None):
    clock = clock or Clock()
    channels = [ChannelConfig(name, MAX_KPA[name], calibration or NominalCalibration(),
                              slew_kpa_s=(slew or {}).get(name)) for name in MAX_KPA]
    backend = SimBackend(list(MAX_KPA), {c.name: c.volts_max for c in channels}, clock=clock,
                         noise_kpa=0.0)
    core = BridgeCore(BridgeConfig(channels, timeout), backend, clock=clock)
    core.start()
    return core, clock, backend


def req(core, op, **fields):
    return json.loads(core.handle_json(wire.encode_json(wire.request(op, id=1, **fields))))


def test_bridge_defaults_are_the_br2_arm_s_channels_limits_and_wiring():
    # the bridge is deployed without br2lab, so it carries its own copy of the BR²'s channels
    from br2lab.physics.arm import load_arm
    arm = load_arm("br2")
    assert DEFAULT_CHANNELS == [{"name": c.name, "limit_kpa": c.limit_kpa, "ao": c.ao,
                                 "monitor": c.monitor} for c in arm.channels]


def test_boots_vented_and_disarmed():
    core, clock, backend = make_core()
    assert core.state == "SAFE"
    assert backend.volts() == {"bend": 0.0, "rot1": 0.0, "rot2": 0.0}
    assert core.log.records[0]["cause"] == "boot"
    reply = req(core, "set", seq=1, kpa={"bend": 10.0})
    assert reply["ok"] is False and reply["error"] == "NOT_ARMED"
    assert backend.volts()["bend"] == 0.0


def test_hello_reports_identity_limits_and_calibration():
    core, _, _ = make_core()
    hello = req(core, "hello")
    assert hello["ok"] and hello["protocol"] == wire.PROTOCOL_VERSION
    assert hello["channels"] == ["bend", "rot1", "rot2"]
    assert hello["limits_kpa"] == MAX_KPA
    assert hello["volts_max"]["bend"] == pytest.approx(172.36 / 180.0, abs=1e-6)
    assert hello["cal_id"] == "bend=nominal-180;rot1=nominal-180;rot2=nominal-180"
    assert hello["heartbeat_timeout_s"] == 1.0 and hello["state"] == "SAFE"


def test_set_applies_converts_and_logs():
    core, clock, backend = make_core()
    assert req(core, "arm")["state"] == "ARMED"
    clock.t += 0.01
    reply = req(core, "set", seq=1, kpa={"bend": 90.0, "rot1": 18.0})
    assert reply["ok"] and reply["applied_kpa"] == {"bend": 90.0, "rot1": 18.0, "rot2": 0.0}
    assert reply["volts"]["bend"] == pytest.approx(0.5)
    assert backend.volts()["rot1"] == pytest.approx(0.1)
    last = core.log.records[-1]
    assert last["cause"] == "set" and last["seq"] == 1 and last["t_mono"] == pytest.approx(100.01)
    status = req(core, "status")
    assert status["last_seq"] == 1 and status["heartbeat_age_s"] == 0.0


@pytest.mark.parametrize("value", [172.37, 1000.0, -0.1])
def test_bridge_refuses_setpoints_outside_its_limit(value):
    core, _, backend = make_core()
    req(core, "arm")
    reply = req(core, "set", seq=1, kpa={"bend": value})
    assert reply["error"] == "LIMIT" and "bend" in reply["message"]
    assert backend.volts()["bend"] == 0.0 and core.state == "ARMED" and core.last_seq == 0


def test_volts_check_after_calibration_catches_a_bad_table():
    class Liar(NominalCalibration):  # passes the kPa check, maps to too many volts
        def kpa_to_volts(self, kpa):
            return kpa / 180.0 if kpa >= 172.36 else kpa / 100.0

    core, _, backend = make_core(calibration=Liar())
    req(core, "arm")
    reply = req(core, "set", seq=1, kpa={"bend": 150.0})
    assert reply["error"] == "LIMIT" and "V" in reply["message"]
    assert core.state == "FAULT" and core.faults[-1]["code"] == "VOLTS_LIMIT"
    assert backend.volts()["bend"] == 0.0


def test_backend_refuses_volts_above_its_cap_even_if_the_core_did_not():
    backend = SimBackend(["bend"], {"bend": 0.9576})
    with pytest.raises(BackendError, match="not written"):
        backend.write_volts({"bend": 0.96})
    with pytest.raises(BackendError):
        backend.write_volts({"bend": math.nan})
    assert backend.volts()["bend"] == 0.0
    assert ao_code(0.9576, floor=True) * 5 / 4096 <= 0.9576


def test_sequence_rules_duplicate_and_out_of_order():
    core, clock, backend = make_core()
    req(core, "arm")
    assert req(core, "set", seq=5, kpa={"bend": 20.0})["ok"]
    dup = req(core, "set", seq=5, kpa={"bend": 20.0})
    assert dup["ok"] and dup["duplicate"] is True
    writes = backend.writes
    assert req(core, "set", seq=5, kpa={"bend": 30.0})["error"] == "OUT_OF_ORDER"
    assert req(core, "set", seq=4, kpa={"bend": 30.0})["error"] == "OUT_OF_ORDER"
    assert backend.writes == writes
    assert req(core, "set", seq=6, kpa={"bend": 30.0})["applied_kpa"]["bend"] == 30.0


def test_stale_set_is_refused():
    core, clock, backend = make_core()
    req(core, "arm")
    now_ms = clock.t * 1000.0
    reply = req(core, "set", seq=1, kpa={"bend": 20.0}, ttl_ms=100.0, deadline_ms=now_ms - 1.0)
    assert reply["error"] == "STALE"
    far = req(core, "set", seq=1, kpa={"bend": 20.0}, ttl_ms=100.0, deadline_ms=now_ms + 5000)
    assert far["error"] == "BAD_FIELD"
    assert req(core, "set", seq=1, kpa={"bend": 20.0}, ttl_ms=100.0,
               deadline_ms=now_ms + 50)["ok"]


def test_watchdog_vents_and_latches_after_the_timeout():
    core, clock, backend = make_core(timeout=1.0)
    req(core, "arm")
    req(core, "set", seq=1, kpa={"bend": 100.0})
    for _ in range(9):  # heartbeats every 0.2 s keep it up
        clock.t += 0.2
        req(core, "heartbeat")
        core.tick()
    assert core.state == "ARMED"
    for _ in range(4):  # status does not feed the watchdog
        clock.t += 0.25
        req(core, "status")
        core.tick()
    assert core.state == "ARMED"  # exactly 1.0 s of silence: not yet
    clock.t += 0.01
    assert core.tick() is True
    assert core.state == "FAULT" and core.faults[0]["code"] == "LINK_LOST"
    assert backend.volts() == {"bend": 0.0, "rot1": 0.0, "rot2": 0.0}
    assert core.log.records[-1]["cause"] == "fault:LINK_LOST"
    # latched: heartbeats and arm do not release it, clear does
    req(core, "heartbeat")
    assert req(core, "arm")["error"] == "FAULTED"
    assert req(core, "clear")["state"] == "SAFE"
    assert req(core, "arm")["ok"]


def test_estop_vents_latches_and_needs_clear():
    core, clock, backend = make_core()
    req(core, "arm")
    req(core, "set", seq=1, kpa={"rot2": 150.0})
    reply = req(core, "estop", reason="operator pressed the button")
    assert reply["state"] == "FAULT" and backend.volts()["rot2"] == 0.0
    assert req(core, "set", seq=2, kpa={"rot2": 10.0})["error"] == "FAULTED"
    assert req(core, "status")["faults"][0]["message"] == "operator pressed the button"
    req(core, "clear")
    assert core.state == "SAFE" and core.faults == []


def test_vent_disarms():
    core, clock, backend = make_core()
    req(core, "arm")
    req(core, "set", seq=1, kpa={"bend": 50.0})
    assert req(core, "vent")["state"] == "SAFE"
    assert backend.volts()["bend"] == 0.0
    assert req(core, "set", seq=2, kpa={"bend": 50.0})["error"] == "NOT_ARMED"


def test_slew_limit_ramps_the_dac():
    core, clock, backend = make_core(slew={"bend": 100.0})
    req(core, "arm")
    reply = req(core, "set", seq=1, kpa={"bend": 100.0})
    assert reply["target_kpa"]["bend"] == 100.0 and reply["applied_kpa"]["bend"] == 0.0
    for _ in range(5):
        clock.t += 0.1
        req(core, "heartbeat")
        core.tick()
    assert core._applied["bend"] == pytest.approx(50.0)
    for _ in range(10):
        clock.t += 0.1
        req(core, "heartbeat")
        core.tick()
    assert core._applied["bend"] == 100.0
    assert backend.volts()["bend"] == pytest.approx(100.0 / 180.0)
    assert any(r["cause"] == "ramp" for r in core.log.records)


def test_shutdown_vents():
    core, clock, backend = make_core()
    req(core, "arm")
    req(core, "set", seq=1, kpa={"bend": 50.0})
    core.shutdown("signal")
    assert backend.volts()["bend"] == 0.0 and core.log.records[-1]["cause"] == "signal"


@pytest.mark.parametrize("payload, code", [
    (b"", "MALFORMED"),
    (b"not json", "MALFORMED"),
    (b"[1, 2]", "MALFORMED"),
    (b'{"op": "hello"}', "VERSION"),
    (b'{"v": 2, "op": "hello"}', "VERSION"),
    (b'{"v": true, "op": "hello"}', "VERSION"),
    (b'{"v": 1.0, "op": "hello"}', "VERSION"),
    (b'{"v": 1, "op": "explode"}', "UNKNOWN_OP"),
    (b'{"v": 1, "op": "set", "kpa": {"bend": 1}}', "BAD_FIELD"),
    (b'{"v": 1, "op": "set", "seq": 1, "kpa": {"bend": NaN}}', "MALFORMED"),
    (b'{"v": 1, "op": "set", "seq": 1, "kpa": {"bend": 1e400}}', "BAD_FIELD"),
    (b'{"v": 1, "op": "set", "seq": -1, "kpa": {"bend": 1}}', "BAD_FIELD"),
    (b'{"v": 1, "op": "set", "seq": 1, "kpa": {"bend": "10"}}', "BAD_FIELD"),
    (b'{"v": 1, "op": "set", "seq": 1, "kpa": {}}', "BAD_FIELD"),
    (b'{"v": 1, "op": "hello", "extra": 1}', "BAD_FIELD"),
    (b'{"v": 1, "op": "hello", "id": {"a": 1}}', "BAD_FIELD"),
    (b"[" * 5000, "OVERSIZE"),
    (b"[" * 4000, "MALFORMED"),
    (b'{"v": 1, "op": "hello", "id": "\xff"}', "MALFORMED"),
])
def test_malformed_json_gets_an_error_reply(payload, code):
    core, _, _ = make_core()
    reply = json.loads(core.handle_json(payload))
    assert reply["ok"] is False and reply["error"] == code, reply
    assert reply["state"] == "SAFE" and "message" in reply


def test_unknown_channel_is_refused_and_nothing_applied():
    core, _, backend = make_core()
    req(core, "arm")
    reply = req(core, "set", seq=1, kpa={"bend": 10.0, "elbow": 5.0})
    assert reply["error"] == "BAD_FIELD" and "elbow" in reply["message"]
    assert backend.volts()["bend"] == 0.0


# -- fuzz ----------------------------------------------------------------------------------

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                max_size=4),
    max_leaves=12)

request_like = st.fixed_dictionaries(
    {"v": st.sampled_from([1, 1, 1, 0, 2, "1", None]),
     "op": st.sampled_from(list(wire.OPS) + ["hb", "SET", "bogus", ""])},
    optional={"id": json_values, "seq": json_values, "kpa": st.dictionaries(
        st.sampled_from(["bend", "rot1", "rot2", "x", ""]),
        st.floats(allow_nan=False) | st.integers() | st.text(max_size=3), max_size=4),
        "ttl_ms": json_values, "deadline_ms": json_values, "reason": json_values,
        "junk": json_values})


def _check_invariants(core, backend, reply):
    assert isinstance(reply, dict) and reply["state"] in wire.STATES
    assert set(wire.COMMON_REPLY_FIELDS) <= set(reply)
    if not reply["ok"]:
        assert reply["error"] in wire.ErrorCode.ALL
    for c in core.config.channels:
        assert 0.0 <= backend.volts()[c.name] <= c.volts_max
    if core.state != "ARMED":
        assert all(v == 0.0 for v in backend.volts().values())


@pytest.mark.slow
@settings(max_examples=150, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(request_like, min_size=1, max_size=8))
def test_fuzz_structured_requests_never_crash_or_exceed_limits(requests):
    core, clock, backend = make_core()
    req(core, "arm")
    for obj in requests:
        clock.t += 0.01
        data = json.dumps(obj).encode()
        reply = json.loads(core.handle_json(data))
        _check_invariants(core, backend, reply)
        core.tick()
    assert all(f["code"] != "INTERNAL" for f in core.faults), core.faults


@settings(max_examples=300, deadline=None, database=None)
@given(st.binary(max_size=600))
def test_fuzz_raw_bytes_get_error_replies(data):
    core, _, backend = make_core()
    reply = json.loads(core.handle_json(data))
    _check_invariants(core, backend, reply)
    line = data.replace(b"\n", b" ")
    line_reply = wire.decode_reply_line(core.handle_line(line))
    assert line_reply["state"] in wire.STATES
    names_estop = [w.lower() for w in line.split(None, 1)[:1]] == [b"estop"]   # always vents
    assert core.faults == [] or names_estop and core.faults[0]["code"] == "ESTOP"


@settings(max_examples=300, deadline=None, database=None)
@given(st.text(alphabet=st.characters(blacklist_characters="\r\n"), max_size=120))
def test_fuzz_text_lines_get_one_reply_line(line):
    core, _, backend = make_core()
    req(core, "arm")
    out = core.handle_line(line.encode("utf-8", "replace"))
    assert out.endswith(b"\n") and out.count(b"\n") == 1
    assert out.split(b" ", 1)[0] in (b"OK", b"ERR")
    _check_invariants(core, backend, wire.decode_reply_line(out))


# -- the line encoding -------------------------------------------------------------------------

def test_line_form_is_human_typeable_and_round_trips():
    core, _, backend = make_core()
    assert core.handle_line(b"hello").startswith(b"OK hello ")
    assert core.handle_line(b"ARM").startswith(b"OK arm ")
    out = wire.decode_reply_line(core.handle_line(b"set seq=1 bend=20 rot1=5.5"))
    assert out["ok"] and out["applied_kpa"] == {"bend": 20.0, "rot1": 5.5, "rot2": 0.0}
    assert backend.volts()["bend"] == pytest.approx(20 / 180)
    assert wire.decode_reply_line(core.handle_line(b"hb id=7"))["id"] == 7
    err = wire.decode_reply_line(core.handle_line(b"set seq=2 bend=500"))
    assert err["error"] == "LIMIT" and "500" in err["message"]
    st_ = wire.decode_reply_line(core.handle_line(b"status"))
    assert st_["last_seq"] == 1 and st_["applied_kpa"]["rot1"] == 5.5
    estop = wire.decode_reply_line(core.handle_line(b'estop reason="big red button"'))
    assert estop["state"] == "FAULT"
    faults = wire.decode_reply_line(core.handle_line(b"status"))["faults"]
    assert faults[0]["code"] == "ESTOP"
    assert core.handle_line(b"clear_fault").startswith(b"OK clear ")


def test_request_line_encoding_round_trips():
    obj = wire.request("set", id=42, seq=3, kpa={"bend": 12.5, "rot2": 0.0}, ttl_ms=500.0,
                       deadline_ms=123456.789)
    line = wire.encode_request_line(obj)
    assert line == b"set id=42 seq=3 bend=12.5 rot2=0.0 ttl_ms=500.0 deadline_ms=123456.789\n"
    assert wire.validate_request(wire.decode_request_line(line.rstrip(b"\n"))) == \
        wire.validate_request(obj)
    est = wire.request("estop", id="e-1", reason='say "stop"')
    assert wire.decode_request_line(wire.encode_request_line(est).rstrip())["reason"] == \
        'say "stop"'


# -- calibration and configuration ---------------------------------------------------------------

def test_table_calibration_interpolates_and_refuses_beyond_its_end(tmp_path):
    path = tmp_path / "bend.csv"
    path.write_text("# gauge readings\nvolts,kpa\n0.5,95\n1.0,185\n1.2,220\n")
    cal = TableCalibration.from_csv(str(path))
    assert cal.id.startswith("bend-")
    assert cal.kpa_to_volts(0.0) == 0.0
    assert cal.kpa_to_volts(95.0) == pytest.approx(0.5)
    assert cal.kpa_to_volts(140.0) == pytest.approx(0.75)
    assert cal.volts_to_kpa(cal.kpa_to_volts(172.36)) == pytest.approx(172.36)
    with pytest.raises(CalibrationError, match="above"):
        cal.kpa_to_volts(221.0)
    with pytest.raises(CalibrationError, match="increasing"):
        TableCalibration([(0.5, 95), (1.0, 90)])
    with pytest.raises(ValueError, match="below the limit"):
        ChannelConfig("bend", 172.36, TableCalibration([(0.5, 95), (0.9, 160)]))


def test_example_calibration_tables_cover_the_limits():
    for name in MAX_KPA:
        cal = load_calibration(str(HARDWARE / "calibration" / f"example-{name}.csv"))
        ch = ChannelConfig(name, MAX_KPA[name], cal)
        assert 0.8 < ch.volts_max < 1.2


def test_bridge_config_errors_name_the_field(tmp_path):
    bad = tmp_path / "bridge.json"
    bad.write_text(json.dumps({"channels": [{"name": "bend", "limit_kpa": 172.36,
                                             "calibration": "missing.csv"}]}))
    with pytest.raises(ConfigError, match="missing.csv"):
        build_core(load_config(build_parser().parse_args(["--config", str(bad), "--zmq",
                                                          "tcp://127.0.0.1:*"])))
    with pytest.raises(ConfigError, match="unknown channel elbow"):
        load_config(build_parser().parse_args(["--zmq", "x", "--limit", "elbow=3"]))
    with pytest.raises(ConfigError, match="transport"):
        load_config(build_parser().parse_args([]))
    bad.write_text(json.dumps({"channelz": []}))
    with pytest.raises(ConfigError, match="channelz"):
        load_config(build_parser().parse_args(["--config", str(bad), "--zmq", "x"]))


def test_example_bridge_config_wants_measured_tables(tmp_path, capsys):
    """The example points at calibration/<channel>.csv, which a lab measures: until they exist
    the bridge exits 2 naming the file; it never runs on the format examples."""
    import shutil

    from br2bridge.__main__ import main
    example = HARDWARE / "br2bridge.example.json"
    cfg = json.loads(example.read_text())
    assert [c["calibration"] for c in cfg["channels"]] == [
        "calibration/bend.csv", "calibration/rot1.csv", "calibration/rot2.csv"]
    for name in ("bend", "rot1", "rot2"):
        assert not (HARDWARE / "calibration" / f"{name}.csv").exists()  # not shipped
    config = tmp_path / "br2bridge.json"
    shutil.copy(example, config)
    assert main(["--config", str(config), "--backend", "sim"]) == 2
    err = capsys.readouterr().err
    assert "calibration/bend.csv does not exist" in err and "Calibrating a channel" in err
    (tmp_path / "calibration").mkdir()
    for name in ("bend", "rot1", "rot2"):  # stand-ins for the lab's measurements
        shutil.copy(HARDWARE / "calibration" / f"example-{name}.csv",
                    tmp_path / "calibration" / f"{name}.csv")
    args = build_parser().parse_args(["--config", str(config), "--backend", "sim",
                                      "--log", str(tmp_path / "log.jsonl")])
    core = build_core(load_config(args))
    assert [c.name for c in core.config.channels] == ["bend", "rot1", "rot2"]
    assert [c.ao for c in core.config.channels] == ["A_0", "A_1", "B_0"]
    assert core.config.cal_id.startswith("bend=bend-")
    assert core.config.by_name["rot2"].slew_kpa_s == 400
    # on the real DAC too (nothing opened here: building does not touch the FPGA)
    assert build_core(load_config(build_parser().parse_args(
        ["--config", str(config), "--log", str(tmp_path / "log2.jsonl")]))).backend.name == "nifpga"


@pytest.mark.parametrize("line, start", [
    (b"hello v=1", b"OK hello"),
    (b"set v=1 seq=1 bend=1", b"ERR NOT_ARMED"),
    (b"hello v=2", b"ERR VERSION"),
    (b"hello v=1 v=1", b"ERR BAD_FIELD"),
    (b"hello id=3 id=4", b"ERR BAD_FIELD"),
    (b"set seq=1 bend=1 bend=2", b"ERR BAD_FIELD"),
    (b"set seq=1_0 bend=1", b"ERR BAD_FIELD"),    # Python's int() would take it; C would not
    (b"set seq=1 bend=1_0", b"ERR BAD_FIELD"),
    (b"set seq=1 bend=infinity", b"ERR BAD_FIELD"),
])
def test_line_form_v_is_optional_and_keys_are_given_once(line, start):
    core, _, _ = make_core()
    assert core.handle_line(line).startswith(start), core.handle_line(line)


@pytest.mark.parametrize("flags, match", [
    (["--tick-ms", "25"], r"tick_ms .*\(0, 20\]"),
    (["--tick-ms", "0"], r"tick_ms"),
    (["--tick-ms", "nan"], r"tick_ms"),
    (["--tick-ms", "10", "--heartbeat-timeout", "0.05"], r"heartbeat_timeout_s / 10"),
    (["--telemetry-hz", "-1"], r"telemetry_hz"),
])
def test_tick_is_bounded_by_20_ms_and_a_tenth_of_the_watchdog(flags, match):
    with pytest.raises(ConfigError, match=match):
        load_config(build_parser().parse_args(["--zmq", "x"] + flags))
    assert load_config(build_parser().parse_args(["--zmq", "x", "--tick-ms", "20"]))


def test_serial_write_timeout_cannot_stall_the_watchdog():
    from br2bridge.transports import SERIAL_WRITE_TIMEOUT_S
    assert SERIAL_WRITE_TIMEOUT_S <= 0.05


def test_deadline_without_ttl_is_bounded():
    core, clock, backend = make_core()
    req(core, "arm")
    now_ms = clock.t * 1000.0
    for ahead in (1e308, wire.MAX_DEADLINE_AHEAD_MS + 1.0):
        reply = req(core, "set", seq=1, kpa={"bend": 20.0}, deadline_ms=now_ms + ahead)
        assert reply["error"] == "BAD_FIELD" and "deadline_ms" in reply["message"], reply
    assert backend.volts()["bend"] == 0.0
    assert req(core, "set", seq=1, kpa={"bend": 20.0}, deadline_ms=now_ms + 59_000)["ok"]


def test_seq_cannot_jump_to_the_end_of_its_range():
    core, clock, backend = make_core()
    req(core, "arm")
    reply = req(core, "set", seq=2 ** 53 - 1, kpa={"bend": 20.0})
    assert reply["error"] == "BAD_FIELD" and "seq" in reply["message"], reply
    assert core.last_seq == 0 and backend.volts()["bend"] == 0.0
    assert req(core, "set", seq=wire.MAX_SEQ_STEP, kpa={"bend": 20.0})["ok"]
    assert req(core, "set", seq=wire.MAX_SEQ_STEP + 1, kpa={"bend": 21.0})["ok"]  # not locked out
    assert req(core, "set", seq=3 * wire.MAX_SEQ_STEP, kpa={"bend": 22.0})["error"] == "BAD_FIELD"
