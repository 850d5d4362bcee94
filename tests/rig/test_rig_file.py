"""The rig file: the shipped ones load, sim.toml is the default, errors name the field;
``br2lab rig check`` against the sim rig and against a bridge process."""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest

from br2lab.cli import main
from br2lab.rig import (
    ManualDigitizer,
    MicroScribeDigitizer,
    RigFileError,
    SerialRegulator,
    SimDigitizer,
    SimRegulator,
    ZmqRegulator,
    default_rig,
    load_rig,
)
from br2lab.rig.harness import BridgeProcess
from tests.br2 import br2_arm, br2_model

RIGS = Path(__file__).resolve().parents[2] / "rigs"


def test_sim_toml_is_the_default_rig():
    rig = load_rig(RIGS / "sim.toml")
    assert rig.model_copy(update={"source": default_rig().source}) == default_rig()
    assert rig.limits().limits_kpa == dict(zip(rig.driven_arm.channel_names,
                                               rig.driven_arm.limits_kpa))
    assert (rig.run.settle_s, rig.run.samples_per_step, rig.run.sample_rate_hz) == (0.3, 5, 50.0)


def test_shipped_rig_files_load_and_build_their_drivers():
    zmq_rig = load_rig(RIGS / "myrio-zmq.toml")
    assert zmq_rig.transport.endpoint == "tcp://172.22.11.2:5555"
    assert isinstance(zmq_rig.make_regulator(), ZmqRegulator)  # not connected: no I/O yet
    assert isinstance(zmq_rig.make_digitizer(), MicroScribeDigitizer)
    serial_rig = load_rig(RIGS / "myrio-serial.toml")
    assert isinstance(serial_rig.make_regulator(), SerialRegulator)
    assert isinstance(serial_rig.make_digitizer(), ManualDigitizer)
    assert serial_rig.run.samples_per_step == 1


def test_default_rig_builds_sim_drivers():
    rig = load_rig(None)
    reg = rig.make_regulator()
    try:
        assert isinstance(reg, SimRegulator)
        assert isinstance(rig.make_digitizer(reg, br2_model()), SimDigitizer)
        with pytest.raises(ValueError, match="needs the regulator"):
            rig.make_digitizer()
    finally:
        reg.shutdown()


def write(tmp_path, text: str) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, message", [
    ("[channels.bend]\nlimit_kpa = 200\n",
     "channels.bend.limit_kpa = 200 exceeds the arm's limit 172.36 kPa"),
    ("[channels.bend]\nlimit_kpa = -5\n", "channels.bend.limit_kpa = -5 must be >= 0"),
    ("[channels.bend]\nlimit_kpa = \"high\"\n", "channels.bend.limit_kpa = 'high' must be a"),
    ("[channels.elbow]\nlimit_kpa = 10\n",
     "channels.elbow is not a channel of arm br2 (channels: bend, rot1, rot2)"),
    ("[channels.bend]\nlimt_kpa = 10\n", "channels.bend.limt_kpa is not a known field"),
    ("[channels.bend]\ncalibration = \"nope.csv\"\n", "channels.bend.calibration = 'nope.csv'"),
    ("[transport]\nkind = \"zmq\"\n", "transport.endpoint is required"),
    ("[transport]\nkind = \"usb\"\n", "transport.kind = 'usb' must be one of sim, zmq, serial"),
    ("[transport]\nkind = \"serial\"\n", "transport.port is required"),
    ("[transport]\nheartbeat_interval_s = 0.5\n", "transport.heartbeat_interval_s = 0.5 must be"
                                                   " <= 0.25"),
    ("[digitizer]\nkind = \"microscribe\"\n", "digitizer.port is required"),
    ("[digitizer]\noffset_m = [0, 0]\n", "digitizer.offset_m = [0, 0] must be a list of 3"),
    ("[digitizer]\nkind = \"microscribe\"\nport = \"/dev/ttyUSB0\"\nbaud = 12345\n",
     "digitizer.baud = 12345 must be one of 9600"),
    ("[digitizer]\ntip = \"round\"\n",
     "digitizer.tip = 'round' must be one of point, ball, custom"),
    ("[digitizer]\ntip = \"custom\"\n", "digitizer.tip_deltas_in is required when"),
    ("[digitizer]\ntip = \"ball\"\ntip_deltas_in = { D5Delta = 0.1 }\n",
     "digitizer.tip_deltas_in is only for digitizer.tip = \"custom\""),
    ("[digitizer]\ntip = \"custom\"\ntip_deltas_in = { D5Delta = 6.15 }\n",
     "digitizer.tip_deltas_in.D5Delta = 6.15 must be <= 2"),
    ("[digitizer]\ntip = \"custom\"\ntip_deltas_in = { D5delta = 0.1 }\n",
     "digitizer.tip_deltas_in.D5delta is not a known field"),
    ("[digitizer]\ntip = \"custom\"\ntip_deltas_in = [0.1, 0, 0]\n",
     "digitizer.tip_deltas_in must be a table"),
    ("[digitizer]\nkind = \"manual\"\nfar_reading_m = 0\n",
     "digitizer.far_reading_m = 0 must be >= 0.005"),
    ("[digitizer]\nkind = \"manual\"\nfar_reading_m = true\n",
     "digitizer.far_reading_m = True must be a finite number"),
    ("[run]\nsettle_s = -0.1\n", "run.settle_s = -0.1 must be >= 0"),
    ("[run]\nsamples_per_step = 0\n", "run.samples_per_step = 0 must be >= 1"),
    ("[run]\nsamples_per_step = 2.5\n", "run.samples_per_step = 2.5 must be an integer"),
    ("[run]\nsample_rate_hz = 0\n", "run.sample_rate_hz = 0 must be >= 0.1"),
    ("[run]\nsettle = 1\n", "run.settle is not a known field"),
    ("nmae = \"x\"\n", "nmae is not a known field"),
    ("[calibration.registration]\nrotation = [[1, 0, 0]]\ntranslation_m = [0, 0, 0]\n",
     "calibration.registration"),
    ("name = \n", "not valid TOML"),
])
def test_errors_name_the_file_and_the_field(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(RigFileError) as err:
        load_rig(path)
    assert str(err.value).startswith(str(path)) and message in str(err.value), str(err.value)


def test_the_stylus_tip_reaches_the_microscribe_driver(tmp_path):
    from br2lab.rig import hci
    base = "[digitizer]\nkind = \"microscribe\"\nport = \"/dev/ttyUSB0\"\n"
    assert load_rig(write(tmp_path, base)).make_digitizer().tip == hci.POINT_TIP
    assert load_rig(write(tmp_path, base + "tip = \"ball\"\n")).make_digitizer().tip \
        == hci.BALL_TIP
    rig = load_rig(write(tmp_path, base + "tip = \"custom\"\n"
                         "tip_deltas_in = { D5Delta = 0.1, A5Delta = -0.05 }\n"))
    assert rig.digitizer.tip_deltas_in == (0.1, 0.0, -0.05)   # inches, as in MSTIP.DAT
    tip = rig.make_digitizer().tip
    assert (tip.name, tip.d5_delta_m, tip.d4_delta_m, tip.a5_delta_m) == \
        ("custom", pytest.approx(0.00254), 0.0, pytest.approx(-0.00127))


def test_calibration_csv_is_relative_to_the_rig_file(tmp_path):
    (tmp_path / "bend.csv").write_text("volts,kpa\n0.5,90\n1.1,200\n")
    rig = load_rig(write(tmp_path, "[channels.bend]\ncalibration = \"bend.csv\"\n"))
    assert rig.channels[0].calibration == str(tmp_path / "bend.csv")
    reg = rig.make_regulator()
    try:
        info = reg.connect()
        assert info.cal_id.startswith("bend=bend-")
        assert info.volts_max["bend"] == pytest.approx(0.5 + (172.36 - 90) / 110 * 0.6, abs=1e-6)
    finally:
        reg.shutdown()


def test_rig_check_on_the_sim_rig(capsys):
    assert main(["rig", "check", str(RIGS / "sim.toml")]) == 0
    out = capsys.readouterr().out
    assert "bridge   br2bridge/" in out and "status   SAFE" in out and "vent     SAFE" in out
    assert "digitizer sim" in out and out.rstrip().endswith("ok")


@pytest.mark.parametrize("args, env", [(["--arm", "br2-two-segment"], {}),
                                       ([], {"BR2LAB_ARM": "br2-two-segment"})])
def test_rig_check_refuses_an_arm_whose_channels_the_rig_does_not_drive(
        capsys, monkeypatch, args, env):
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    with pytest.raises(SystemExit) as exit_:
        main(["rig", "check", str(RIGS / "sim.toml"), *args])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "sim.toml: for_arm = 'br2': this rig is wired for arm br2, but the arm in use is " \
           "br2-two-segment (channels prox_bend, prox_rot1" in err
    monkeypatch.setenv("BR2LAB_ARM", "br2")                  # the rig's own arm: checked, ok
    assert main(["rig", "check", str(RIGS / "sim.toml"), "--no-digitizer"]) == 0


def test_rig_check_json_against_a_bridge_process(tmp_path, capsys, raw_client):
    with BridgeProcess(zmq="tcp://127.0.0.1:*", heartbeat_timeout_s=10.0) as bridge:
        raw = raw_client(bridge.endpoint)
        raw.request("arm")
        raw.request("set", seq=1, kpa={"bend": 50.0})
        path = write(tmp_path, f'[transport]\nkind = "zmq"\nendpoint = "{bridge.endpoint}"\n'
                               '[digitizer]\nkind = "none"\n')
        assert main(["rig", "check", str(path), "--json"]) == 0
        report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert report["ok"] and report["bridge"]["boot"] == bridge.boot_id
        assert report["status"]["state"] == "ARMED" and report["vented"] is True
        after = raw.request("status")  # rig check left the arm vented
        assert after["state"] == "SAFE" and after["applied_kpa"]["bend"] == 0.0


def test_rig_check_reports_an_unreachable_bridge(tmp_path, capsys):
    path = write(tmp_path, '[transport]\nkind = "zmq"\nendpoint = "tcp://127.0.0.1:9"\n'
                           'request_timeout_s = 0.1\nretries = 1\n')
    assert main(["rig", "check", str(path)]) == 1
    assert "did not answer within 0.20 s" in capsys.readouterr().err


def test_rig_check_bad_file_exits_2(tmp_path, capsys):
    path = write(tmp_path, "[channels.bend]\nlimit_kpa = 999\n")
    with pytest.raises(SystemExit) as exc:
        main(["rig", "check", str(path)])
    assert exc.value.code == 2
    assert "channels.bend.limit_kpa = 999" in capsys.readouterr().err


def test_rig_register_prints_the_table(tmp_path, capsys):
    points = tmp_path / "points.csv"
    points.write_text("dx,dy,dz,bx,by,bz\n0,0,0,1,0,0\n0.1,0,0,1.1,0,0\n0,0.1,0,1,0.1,0\n"
                      "0,0,0.1,1,0,0.1\n")
    assert main(["rig", "register", str(points)]) == 0
    captured = capsys.readouterr()
    table = tomllib.loads(captured.out)["calibration"]["registration"]
    assert table["translation_m"] == pytest.approx([1, 0, 0]) and table["n_points"] == 4
    assert "rms residual" in captured.err
    points.write_text("0,0,0,0,0,0\n1,0,0,1,0,0\n")
    with pytest.raises(SystemExit) as exc:
        main(["rig", "register", str(points)])
    assert exc.value.code == 2


@pytest.mark.parametrize("path", sorted(RIGS.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_rig_file_loads(path):
    rig = load_rig(path)
    assert rig.limits().limits_kpa.keys() <= set(rig.driven_arm.channel_names)
    reg = rig.make_regulator()
    assert reg.channels == tuple(c.name for c in rig.channels)
    if isinstance(reg, SimRegulator):
        reg.shutdown()


def test_rig_file_knows_the_microscribe_baud_rates():
    from br2lab.rig import hci
    from br2lab.rig.rigfile import _HCI_BAUD_RATES
    assert _HCI_BAUD_RATES == hci.BAUD_RATES


def test_rig_check_over_a_serial_line(tmp_path, capsys, serial_bridge):
    path = write(tmp_path, f'[transport]\nkind = "serial"\nport = "{serial_bridge.host_port}"\n'
                           '[digitizer]\nkind = "none"\n')
    assert main(["rig", "check", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"boot {serial_bridge.boot_id}" in out and "vent     SAFE" in out


@pytest.mark.parametrize("table", ['[[0.0, "a"], [1.0, 180.0]]', "[[0.0, nan], [1.0, 180.0]]"])
def test_a_calibration_table_of_non_numbers_names_the_field(tmp_path, table):
    path = tmp_path / "bad.toml"
    path.write_text(f'name = "bad"\n[channels.bend]\nlimit_kpa = 100.0\ncalibration = {table}\n')
    with pytest.raises(RigFileError, match=r"channels\.bend\.calibration"):
        load_rig(path)


def test_an_arm_table_gives_the_simulated_arm_its_own_truth(tmp_path):
    rig = load_rig(write(tmp_path, "[arm]\nrandom = 3\nbend_play_kpa = 2.0\n"))
    reg = rig.make_regulator()
    try:
        dig = rig.make_digitizer(reg, br2_model())
        expected = br2_arm(3, bend_play_kpa=2.0)
        assert dig.model.arm == expected and dig.model.arm != br2_arm()
        # around the arm's own description, whatever model is in use
        fitted = br2_model(bend_stiffness_nm2=0.02)
        assert rig.make_digitizer(reg, fitted).model.arm == expected
        plain = load_rig(None).make_digitizer(reg, fitted)   # no [arm]: the model in use
        assert plain.model.arm == fitted.arm
    finally:
        reg.shutdown()


@pytest.mark.parametrize("text, message", [
    ("[arm]\nrandom = -1\n", "arm.random = -1 must be >= 0"),
    ("[arm]\nbend_stifness = 0.02\n", "arm.bend_stifness is not a rod parameter"),
    ("[arm]\nrot2_gain = 3.0\n", "arm.rot2_gain = 3 is outside the plausible range [0.5, 2]: "
                                 "FREEs within a factor of two"),
    ("[arm]\ntip_mass_g = \"heavy\"\n", "arm.tip_mass_g = 'heavy' must be a finite number"),
    # each of these loaded, then failed every simulated reading (or curled into the base)
    ("[arm]\nbend_stiffness_nm2 = 1e-9\n", "arm.bend_stiffness_nm2 = 1e-09 is outside the "
                                            "plausible range [0.006, 0.06] N m^2: "),
    ("[arm]\nlength_m = 10\n", "arm.length_m = 10 is outside the plausible range [0.2, 0.45] m"),
    ("[arm]\nrandom = 2\ngravity_m_s2 = 0.0\n", "arm.gravity_m_s2 = 0 is outside the plausible"),
    ("[arm]\nbend_stiffness_nm2 = 0.006\nlength_m = 0.45\n",
     "arm.length_m, mass_per_length_kg_m and bend_stiffness_nm2: the weight the arm holds"),
    ("[arm]\nkappa_max_per_m = 15\nbend_ref_kpa = 90\n",
     "arm.kappa_max_per_m, bend_ref_kpa, bend_exponent and length_m: the arm bends 510°"),
    # an [arm] nothing wears was silently ignored
    ("[digitizer]\nkind = \"manual\"\n[arm]\nrandom = 1\n",
     "arm: the simulated arm is what the sim digitizer measures; with digitizer.kind = "
     "\"manual\" nothing would wear it"),
    ("[digitizer]\nkind = \"none\"\n[arm]\nrandom = 1\n", "with digitizer.kind = \"none\""),
    ("[digitizer]\nkind = \"microscribe\"\nport = \"/dev/ttyUSB0\"\n[arm]\nlength_m = 0.3\n",
     "with digitizer.kind = \"microscribe\""),
])
def test_arm_errors_name_the_field(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(RigFileError) as err:
        load_rig(path)
    assert str(err.value).startswith(str(path)) and message in str(err.value), str(err.value)


def test_a_rig_file_is_read_within_its_cap_and_nesting(tmp_path):
    """The file's bytes are capped before it is parsed (read no further than one past the
    cap, so /dev/zero and a FIFO are refused, not read until memory runs out), and nesting too
    deep for the parser is an error naming the file, not a RecursionError traceback."""
    from br2lab.rig.rigfile import MAX_RIG_FILE_BYTES

    big = write(tmp_path, "name = \"big\"\n" + "# padding\n" * (MAX_RIG_FILE_BYTES // 10))
    with pytest.raises(RigFileError, match=f"^{big}: larger than {MAX_RIG_FILE_BYTES} bytes"):
        load_rig(big)
    deep = tmp_path / "deep.toml"
    deep.write_text("[channels.bend]\ncalibration = " + "[" * 1000 + "]" * 1000 + "\n")
    with pytest.raises(RigFileError, match=f"^{deep}: nested too deeply"):
        load_rig(deep)
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    for special in (fifo, Path("/dev/zero"), tmp_path):
        with pytest.raises(RigFileError, match="not a regular file"):
            load_rig(special)
    with pytest.raises(RigFileError, match="no such rig file"):
        load_rig(tmp_path / "absent.toml")


def test_every_random_arm_is_plausible_and_the_hardest_plausible_arm_solves():
    """The ranges take every arm the rehearsal draws, and an arm at the edge of them (the
    longest, at the sag limit) still solves the lattice's corners at the heaviest load: what
    the ranges let through, the simulated digitizer can measure."""
    from br2lab.physics.arm import LOAD_MAX_G, MAX_SAG, ArmError
    from tests.br2 import BR2, kpa

    for seed in range(100):
        br2_arm(seed).check_plausible()
    length = BR2.parameter_info["length_m"].plausible[1]
    mu = BR2.parameters["mass_per_length_kg_m"]
    stiffness = (mu * length + LOAD_MAX_G * 1e-3) * 9.81 * length ** 2 / MAX_SAG
    edge = br2_arm(length_m=length, bend_stiffness_nm2=stiffness * 1.001)
    edge.check_plausible()
    with pytest.raises(ArmError, match="the weight the arm holds"):
        br2_arm(length_m=length, bend_stiffness_nm2=stiffness * 0.999).check_plausible()
    limits = BR2.limits_kpa
    tips = br2_model(length_m=length, bend_stiffness_nm2=stiffness * 1.001).tip_positions(
        kpa(limits[0], [0.0, limits[1]]), LOAD_MAX_G)          # the most bent poses
    assert np.all(np.isfinite(tips)) and np.linalg.norm(tips, axis=1).max() <= length + 1e-9
