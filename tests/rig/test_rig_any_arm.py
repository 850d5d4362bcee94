"""The rig of any arm: limits and exclusive groups from the arm file, rig files read for an
arm, the bridge's configuration generated from it, and the six-channel twin of the two-segment
arm in-process, over real ZeroMQ and over a pty serial cable."""

from __future__ import annotations

import json

import pytest

from br2lab.cli import main
from br2lab.physics.arm import load_arm
from br2lab.rig import (
    BridgeError,
    ChannelLimits,
    LimitError,
    RigFileError,
    SerialRegulator,
    SimRegulator,
    ZmqRegulator,
    default_rig,
    load_rig,
)
from br2lab.rig.harness import BridgeProcess

TWO = "br2-two-segment"
SIX = ("prox_bend", "prox_rot1", "prox_rot2", "dist_bend", "dist_rot1", "dist_rot2")


@pytest.fixture(scope="module")
def two():
    return load_arm(TWO)


def test_limits_are_the_arm_s_and_never_above_them(two):
    limits = ChannelLimits(arm=two)
    assert limits.channels == two.channel_names == SIX
    assert limits.limits_kpa == {c.name: c.limit_kpa for c in two.channels}
    assert limits.exclusive == (("prox_rot1", "prox_rot2"), ("dist_rot1", "dist_rot2"))
    lower = ChannelLimits({"prox_bend": 100.0, "dist_rot1": 50.0}, two)
    assert lower.limits_kpa == {"prox_bend": 100.0, "dist_rot1": 50.0}
    with pytest.raises(LimitError, match=r"dist_bend limit 180 kPa exceeds the arm's limit "
                                         r"172.36 kPa \(arm br2-two-segment\)"):
        ChannelLimits({"dist_bend": 180.0}, two)
    with pytest.raises(LimitError, match="'bend' is not a channel of arm br2-two-segment"):
        ChannelLimits({"bend": 100.0}, two)
    assert ChannelLimits().arm_name == "br2"          # no arm named: the BR²'s, as before
    tightened = lower.tightened({"prox_bend": 80.0})
    assert tightened.limits_kpa["prox_bend"] == 80.0 and tightened.exclusive == lower.exclusive


def test_the_arm_s_exclusive_groups_are_checked_per_group(two):
    limits = ChannelLimits(arm=two)
    vented = dict.fromkeys(SIX, 0.0)
    # one of each group at once is fine: the groups are per module
    assert limits.check(vented | {"prox_rot1": 50.0, "dist_rot2": 60.0})["dist_rot2"] == 60.0
    with pytest.raises(LimitError, match="dist_rot1_kpa = 40 and dist_rot2_kpa = 30: dist_rot1 "
                                         "and dist_rot2 are never pressurised at once"):
        limits.check(vented | {"prox_rot1": 50.0, "dist_rot1": 40.0, "dist_rot2": 30.0})
    # a set that names one channel is checked against what the bridge holds of the others
    with pytest.raises(LimitError, match="prox_rot1_kpa = 20 and prox_rot2_kpa = 10"):
        limits.check({"prox_rot2": 10.0}, held_kpa=vented | {"prox_rot1": 20.0})
    assert limits.check({"prox_rot2": 10.0}, held_kpa=vented | {"prox_rot1": 0.0})


def test_rig_files_are_read_for_their_arm(tmp_path, two):
    rig = load_rig("sim-two-segment")
    assert rig.driven_arm.name == TWO and tuple(c.name for c in rig.channels) == SIX
    assert rig.limits().exclusive == two.exclusive
    # without [channels] a rig drives every channel of the arm in use, with its outputs
    default = default_rig(two)
    assert [(c.name, c.limit_kpa, c.ao) for c in default.channels] == \
        [(c.name, c.limit_kpa, c.ao) for c in two.channels]
    assert rig.run.settle_s == 0.8         # the distal tip carries both modules' lag
    assert default.model_copy(update={"source": rig.source, "name": rig.name,
                                      "run": rig.run}) == rig
    path = tmp_path / "rig.toml"
    path.write_text("[channels.dist_bend]\nlimit_kpa = 180\n")
    with pytest.raises(RigFileError, match=r"channels.dist_bend.limit_kpa = 180 exceeds the "
                                           r"arm's limit 172.36 kPa \(arm br2-two-segment\)"):
        load_rig(path, arm=two)
    path.write_text("[channels.dist_bend]\nlimit_kpa = 100\n")
    lowered = load_rig(path, arm=two)
    assert lowered.limits().limits_kpa == {"dist_bend": 100.0}
    with pytest.raises(RigFileError, match="drives channels dist_bend, but arm br2-two-segment"):
        lowered.check_arm(two)
    with pytest.raises(RigFileError, match="channels.dist_bend is not a channel of arm br2 "):
        load_rig(path)                                     # the BR²'s, by default
    with pytest.raises(RigFileError, match="wired for arm br2-two-segment, but the arm in use "
                                           "is br2"):
        load_rig("sim-two-segment", arm=load_arm("br2"))


def test_rig_check_of_the_two_segment_arm(capsys):
    assert main(["rig", "check", "sim-two-segment", "--arm", TWO]) == 0
    out = capsys.readouterr().out
    assert "channels " + ", ".join(SIX) in out and out.rstrip().endswith("ok")
    with pytest.raises(SystemExit) as exit_:
        main(["rig", "check", "sim-two-segment"])          # the BR² (no --arm): refused
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "rigs/sim-two-segment.toml: for_arm = 'br2-two-segment'" in err and \
        "the arm in use is br2 (channels bend, rot1, rot2)" in err


def test_the_six_channel_twin_in_process(two):
    reg = default_rig(two).make_regulator()
    assert isinstance(reg, SimRegulator)
    try:
        info = reg.connect()
        assert info.channels == SIX and info.limits_kpa == dict(zip(SIX, two.limits_kpa))
        reg.arm()
        applied = reg.set({"prox_bend": 100.0, "prox_rot2": 50.0, "dist_bend": 80.0,
                           "dist_rot1": 40.0})
        assert applied.applied_kpa == {"prox_bend": 100.0, "prox_rot1": 0.0, "prox_rot2": 50.0,
                                       "dist_bend": 80.0, "dist_rot1": 40.0, "dist_rot2": 0.0}
        with pytest.raises(LimitError, match="dist_rot1_kpa = 40 and dist_rot2_kpa = 5"):
            reg.set({"dist_rot2": 5.0})                    # dist_rot1 is held at 40
        assert reg.status().applied_kpa["dist_rot2"] == 0.0   # nothing was sent
    finally:
        reg.shutdown()


def _bridge_config(tmp_path) -> str:
    path = tmp_path / "br2bridge.json"
    assert main(["rig", "bridge-config", "--arm", TWO, "--out", str(path)]) == 0
    return str(path)


def test_bridge_config_is_generated_from_the_arm(tmp_path, capsys, two):
    config = json.loads(open(_bridge_config(tmp_path)).read())
    assert config["format"] == "br2bridge-config/1"
    assert config["channels"] == [{"name": c.name, "limit_kpa": c.limit_kpa,
                                   **({"ao": c.ao} if c.ao else {}),
                                   **({"monitor": c.monitor} if c.monitor else {})}
                                  for c in two.channels]
    rig = tmp_path / "rig.toml"                  # a rig file's lower limits and its outputs
    (tmp_path / "cal").mkdir()
    (tmp_path / "cal" / "dist_bend.csv").write_text("volts,kpa\n0.5,90\n1.1,200\n")
    rig.write_text('[channels.prox_bend]\n[channels.prox_rot1]\n[channels.prox_rot2]\n'
                   '[channels.dist_bend]\nlimit_kpa = 120\ncalibration = "cal/dist_bend.csv"\n'
                   '[channels.dist_rot1]\nao = "B_1"\n[channels.dist_rot2]\nslew_kpa_s = 300\n')
    out = tmp_path / "deploy" / "br2bridge.json"
    out.parent.mkdir()
    assert main(["rig", "bridge-config", str(rig), "--arm", TWO, "--out", str(out)]) == 0
    channels = {c["name"]: c for c in json.loads(out.read_text())["channels"]}
    assert channels["dist_bend"]["limit_kpa"] == 120.0
    assert channels["dist_bend"]["calibration"] == "../cal/dist_bend.csv"  # from the config
    assert channels["dist_rot1"]["ao"] == "B_1" and channels["dist_rot2"]["slew_kpa_s"] == 300
    # what the bridge would refuse at start is refused here, with its words (exit 2)
    with pytest.raises(SystemExit) as exit_:
        main(["rig", "bridge-config", "--arm", TWO, "--backend", "nifpga"])
    assert exit_.value.code == 2
    assert "use the nominal calibration on the real DAC" in capsys.readouterr().err


def test_the_six_channel_bridge_process_over_zeromq(tmp_path, two):
    config = _bridge_config(tmp_path)
    with BridgeProcess(zmq="tcp://127.0.0.1:*", heartbeat_timeout_s=5.0,
                       extra=["--config", config]) as bridge:
        reg = ZmqRegulator(bridge.endpoint, limits=default_rig(two).limits())
        try:
            info = reg.connect()
            assert info.channels == SIX
            reg.arm()
            applied = reg.set({"prox_rot1": 60.0, "dist_bend": 120.0, "dist_rot2": 30.0})
            assert applied.applied_kpa["dist_rot2"] == 30.0 and applied.applied_kpa["dist_bend"] \
                == 120.0
            with pytest.raises(BridgeError) as refused:   # the host's check bypassed
                reg._call("set", seq=99, kpa={"dist_bend": 200.0})
            assert refused.value.code == "LIMIT"
            assert reg.vent().applied_kpa == dict.fromkeys(SIX, 0.0)
        finally:
            reg.close()


def test_the_six_channel_bridge_process_over_a_serial_cable(tmp_path, null_modem, two):
    config = _bridge_config(tmp_path)
    with BridgeProcess(serial=null_modem.port_a, heartbeat_timeout_s=5.0,
                       extra=["--config", config]):
        reg = SerialRegulator(null_modem.port_b, limits=default_rig(two).limits())
        try:
            assert reg.connect().channels == SIX
            reg.arm()
            applied = reg.set(dict.fromkeys(SIX, 0.0) | {"prox_bend": 90.0, "dist_rot1": 45.0})
            assert applied.applied_kpa["dist_rot1"] == 45.0
            with pytest.raises(LimitError, match="prox_rot1_kpa = 10 and prox_rot2_kpa = 10"):
                reg.set({"prox_rot1": 10.0, "prox_rot2": 10.0})
            assert reg.status().applied_kpa["prox_rot1"] == 0.0
        finally:
            reg.close()
