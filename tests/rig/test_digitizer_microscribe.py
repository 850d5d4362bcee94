"""``MicroScribeDigitizer`` against the MicroScribe emulator on a pseudo-terminal (HCI).

The emulator is the published 3DX S/N 40937 ("Standard+Beta"); its true tip is the SDK's chain
written out in ``msemulator`` (checked here against values worked by hand), not the driver's.
"""

from __future__ import annotations

import itertools
import math
import random
import threading
import time

import numpy as np
import pytest

from br2lab.rig import DigitizerDisconnected, DigitizerError, MicroScribeDigitizer, fit_rigid, hci
from br2lab.rig.msemulator import DX_40937_MAXES, DX_COUNTS_PER_REV, MicroScribeEmulator, sdk_tip_m

QUANT_M = 0.003
"""Tip error from encoder quantisation at joints between counts, plus margin."""
CHAIN_M = 1e-5
"""The issue's bar: the driver agrees with the SDK's chain to < 0.01 mm."""
DEG = math.pi / 180


def on_counts(joints, counts_per_rev=DX_COUNTS_PER_REV):
    """Joint angles that fall exactly on encoder counts (no quantisation error)."""
    return tuple(round(q / (2 * math.pi) * c) * 2 * math.pi / c
                 for q, c in zip(joints, counts_per_rev))


@pytest.fixture
def emulator():
    emu = MicroScribeEmulator()
    yield emu
    emu.close()


@pytest.fixture
def digitizer(emulator):
    dig = MicroScribeDigitizer(emulator.port, baud=38400, timeout_s=0.5)
    yield dig
    dig.close()


def test_hci_packets_round_trip():
    packet = hci.encode_packet(hci.CMD_TS_ANGLES_0_4, 3, 12345, [1, 2, 3, 16383, 0])
    assert len(packet) == hci.packet_length(hci.CMD_TS_ANGLES_0_4) == 14
    assert [b & 0x80 for b in packet] == [0x80] + [0] * 13  # only the header has the MSB
    decoded = hci.decode_packet(packet)
    assert decoded.timestamp == 12345 and decoded.angles == (1, 2, 3, 16383, 0)
    with pytest.raises(ValueError):
        hci.decode_packet(packet[:-1])
    dh = hci.DHParams((0.1, -1.5, 0, 0, 0, 0), (0, 0, 0.28, 0, 0, 0), (0.21, 0, 0, 0.32, 0, 0.13))
    back = hci.decode_dh(hci.encode_dh(dh)[1:])
    assert np.allclose(back.alpha_rad, dh.alpha_rad, atol=1e-4)
    assert np.allclose(back.d_m, dh.d_m, atol=3e-5)
    # the C6 answer the captured unit sends, byte for byte, from its counts per revolution
    assert hci.encode_maxes(DX_COUNTS_PER_REV) == bytes((hci.GET_MAXES,)) + DX_40937_MAXES
    assert hci.decode_maxes(DX_40937_MAXES) == DX_COUNTS_PER_REV


def test_connect_reads_the_real_units_identity_and_parameter_block(emulator, digitizer):
    info = digitizer.connect()
    assert info.kind == "microscribe" and info.model == "MicroScribe3D DX"
    assert info.serial == "40937" and info.firmware == "HCI 2.0"
    assert info.details["baud"] == 38400 and info.details["comment"] == "Standard+Beta"
    assert digitizer.counts_per_rev == (16384, 16384, 8192, 4096, 4096, 0)
    # the block's raw int16 (the issue's "alpha ~ (0, 89.9, -0.04, 89.9, -90, -89.9) deg,
    # a ~ (0, 24.4, 260.5, 13.5, -10.2, 10.1) mm, d ~ (210.8, -22.3, -0.1, 234.8, 8.1, -134.0)")
    raw_alpha = (0, 16373, -7, 16357, -16382, -16372)
    raw_a = (0, 960, 10256, 533, -401, 399)
    raw_d = (8300, -878, -3, 9244, 320, -5274)
    assert digitizer.dh.alpha_rad == pytest.approx([x / 32768 * math.pi for x in raw_alpha])
    assert digitizer.dh.a_m == pytest.approx([x * 25.4e-6 for x in raw_a])
    assert digitizer.dh.d_m == pytest.approx([x * 25.4e-6 for x in raw_d])
    assert digitizer.dh.beta_rad == pytest.approx(3 / 32768 * math.pi)   # 0.0165 deg
    assert emulator.sessions == 1


# -- the chain, against the SDK's -------------------------------------------------------------

def test_chain_with_beta_matches_values_worked_by_hand():
    """Golden values by hand for link 2 = RotX(alpha_2) TransX(a_2) RotY(beta) RotZ(theta_2)
    TransZ(d_2), checked on both chains (the driver's and the emulator's SDK one).

    a = (0, 0, L, 0, 0, 0), d = (0, 0, 0, 0, 0, D5), every joint 0, beta = 30 deg, L = 0.2 m,
    D5 = -0.1 m. With alpha = 0: tip = TransX(L) RotY(beta) (0, 0, D5)
      = (L + D5 sin beta, 0, D5 cos beta) = (0.15, 0, -0.0866025).
    With alpha_2 = 90 deg, RotX(90) maps (x, y, z) to (x, -z, y):
      tip = (L + D5 sin beta, -D5 cos beta, 0) = (0.15, 0.0866025, 0).
    (Beta applied after link 1, before TransX(a_2), would give (0.1232, 0, -0.1866) and
    (0.1732, 0.1, -0.1): the placement is what these values test.)
    """
    a = (0.0, 0.0, 0.2, 0.0, 0.0, 0.0)
    d = (0.0, 0.0, 0.0, 0.0, 0.0, -0.1)
    beta = 30 * DEG
    cos30 = math.sqrt(3) / 2
    for alpha, golden in (((0.0,) * 6, (0.15, 0.0, -0.1 * cos30)),
                          ((0.0, 0.0, 90 * DEG, 0.0, 0.0, 0.0), (0.15, 0.1 * cos30, 0.0))):
        params = hci.DHParams(alpha, a, d, beta)
        assert hci.tip_position(params, (0,) * 5) == pytest.approx(golden, abs=1e-12)
        assert sdk_tip_m(alpha, a, d, beta, (0,) * 5) == pytest.approx(golden, abs=1e-12)


def test_dh_tip_matches_a_hand_derived_planar_chain():
    """Golden values worked by hand, not by the code under test.

    Modified DH, each link RotX(alpha_i) TransX(a_i) RotZ(theta_i) TransZ(d_i). With every alpha
    0 the chain is planar: link i's a_i points along the sum of the joint angles *before* it,
    theta_0 + ... + theta_{i-1}, and the d_i stack up along z. Here a = (0, 0.1, 0.2, 0.05, 0, 0)
    m, d = (0.3, 0, 0, 0, 0, 0.01) m, joints (90, -90, 90, 0, 0) deg:
      a_1 = 0.1 along 90 deg -> (0, 0.1); a_2 = 0.2 along 90 - 90 = 0 deg -> (0.2, 0);
      a_3 = 0.05 along 0 + 90 = 90 deg -> (0, 0.05); z = 0.3 + 0.01.
    So the tip is (0.2, 0.15, 0.31).
    """
    a = (0.0, 0.1, 0.2, 0.05, 0.0, 0.0)
    d = (0.3, 0.0, 0.0, 0.0, 0.0, 0.01)
    joints = (90 * DEG, -90 * DEG, 90 * DEG, 0.0, 0.0)
    for tip in (lambda al, q: hci.tip_position(hci.DHParams(al, a, d), q),
                lambda al, q: sdk_tip_m(al, a, d, 0.0, q)):
        assert tip((0.0,) * 6, joints) == pytest.approx((0.2, 0.15, 0.31), abs=1e-12)
        # at zero joint angles the links line up along x: (0.35, 0, 0.31)
        assert tip((0.0,) * 6, (0,) * 5) == pytest.approx((0.35, 0.0, 0.31), abs=1e-12)
        # alpha_0 = 90 deg turns the whole planar chain about x: (x, y, z) -> (x, -z, y)
        tilted = (90 * DEG,) + (0.0,) * 5
        assert tip(tilted, joints) == pytest.approx((0.2, -0.31, 0.15), abs=1e-12)


def test_reading_agrees_with_the_sdk_chain_on_a_standard_beta_unit(emulator, digitizer):
    """Through the pty, at 40 poses across the joints' ranges: < 0.01 mm from the SDK's chain."""
    digitizer.connect()
    rng = random.Random(14)
    worst = 0.0
    for _ in range(40):
        emulator.set_joints(on_counts([rng.uniform(0, 2 * math.pi) for _ in range(5)]))
        worst = max(worst, float(np.linalg.norm(np.subtract(digitizer.read().tip_m,
                                                            emulator.true_tip_m()))))
    assert worst < CHAIN_M
    # the bar can tell a beta-sized error: ignoring this unit's 0.0165 deg is above it
    no_beta = hci.DHParams(digitizer.dh.alpha_rad, digitizer.dh.a_m, digitizer.dh.d_m, None)
    q = on_counts((0.3, 2.4, 5.3, 0.2, 4.9))
    emulator.set_joints(q)
    off = np.linalg.norm(np.subtract(hci.tip_position(no_beta, q), emulator.true_tip_m()))
    assert off > 5 * CHAIN_M


def test_read_gives_the_tip_from_joint_angles(emulator, digitizer):
    digitizer.connect()
    for joints in [(0.0, 0.3, -0.6, 0.0, 0.5), (1.2, 0.8, -1.1, 0.7, -0.4),
                   (-2.0, 0.1, -0.2, 3.0, 1.0)]:
        emulator.set_joints(joints)
        sample = digitizer.read()
        assert sample.frame == "digitizer" and sample.source == "microscribe"
        assert np.allclose(sample.tip_m, emulator.true_tip_m(), atol=QUANT_M)
        assert np.allclose(sample.joints_rad, [j % (2 * math.pi) for j in joints], atol=0.002)


def test_joint_angles_are_taken_modulo_one_turn(emulator, digitizer):
    """The encoders keep counting past a revolution: joint 2 (8192 counts) one turn on reports
    8192 + n in its 14-bit field; the joint angle is still n counts."""
    digitizer.connect()
    q = on_counts((-0.5, 1.0, 0.3, 0.2, 0.1))
    emulator.set_joints((q[0], q[1], q[2] + 2 * math.pi, q[3], q[4]))
    assert emulator.counts()[2] == round(0.3 / (2 * math.pi) * 8192) + 8192
    sample = digitizer.read()
    assert all(0 <= j < 2 * math.pi for j in sample.joints_rad)
    assert sample.joints_rad == pytest.approx([q[0] + 2 * math.pi, *q[1:]], abs=1e-12)
    assert np.linalg.norm(np.subtract(sample.tip_m, emulator.true_tip_m())) < CHAIN_M


# -- stylus tips ------------------------------------------------------------------------------

def test_ball_tip_is_0242_in_shorter_along_the_stylus():
    """MSTIP.DAT: the standard ball tip is 0.242 in (6.1468 mm) shorter than the point tip, so
    on the same pose the two tips are 6.1468 mm apart, along the stylus (the last frame's z)."""
    with MicroScribeEmulator(tip=hci.BALL_TIP) as emu:
        emu.set_joints(on_counts((0.3, 2.4, 5.3, 0.2, 4.9)))
        ball = MicroScribeDigitizer(emu.port, baud=38400, timeout_s=0.5, tip=hci.BALL_TIP)
        point = MicroScribeDigitizer(emu.port, baud=38400, timeout_s=0.5)
        try:
            ball.connect()
            assert ball.info.details["tip"] == "ball"
            at_ball = np.array(ball.read().tip_m)
            assert np.linalg.norm(at_ball - emu.true_tip_m()) < CHAIN_M
            ball.close()
            point.connect()
            at_point = np.array(point.read().tip_m)
            stylus_z = hci.tip_transform(point.dh, point.read().joints_rad)[:3, 2]
        finally:
            ball.close()
            point.close()
    offset = at_point - at_ball
    assert np.linalg.norm(offset) == pytest.approx(6.1468e-3, abs=1e-9)
    assert abs(np.dot(offset, stylus_z)) == pytest.approx(6.1468e-3, abs=1e-9)


def test_custom_tips_change_d5_d4_a5_as_mstip_dat_does():
    base = hci.DHParams((0.1,) * 6, (0.0, 0.0, 0.26, 0.0, -0.01, 0.01),
                        (0.21, 0.0, 0.0, 0.23, 0.008, -0.134), 0.001)
    tip = hci.custom_tip(0.1, 0.02, -0.03)   # inches, as an MSTIP.DAT holds them
    worn = tip.apply(base)
    assert worn.d_m[5] == pytest.approx(-0.134 + 0.00254)   # D[5] += D5Delta
    assert worn.d_m[4] == pytest.approx(0.008 - 0.000508)   # D[4] -= D4Delta
    assert worn.a_m[5] == pytest.approx(0.01 - 0.000762)    # A[5] += A5Delta
    assert worn.d_m[:4] == base.d_m[:4] and worn.alpha_rad == base.alpha_rad
    assert worn.beta_rad == base.beta_rad
    assert hci.custom_tip(0.242).apply(base) == hci.BALL_TIP.apply(base)


# -- sign-on ----------------------------------------------------------------------------------

def test_a_device_left_in_session_reads_immc_as_commands():
    """The twin does what the issue records of a real unit: in session, IMMC is C9 (product id),
    CD, CD (parameter format) and C3, which then waits for a password and echoes nothing."""
    import serial
    with MicroScribeEmulator(in_session_at=9600) as emu:
        answer = b"\xc9MSCR\0" + b"\xcdFormat DH0.5\0" * 2 + b"\xc3"
        port = serial.serial_for_url(emu.port, baudrate=9600, timeout=2.0)
        try:
            port.write(hci.AUTOBAUD)
            got = port.read(len(answer))
            port.timeout = 0.3
            port.write(hci.AUTOBAUD * 3)
            later = port.read(64)
        finally:
            port.close()
    assert emu.commands == [0xC9, 0xCD, 0xCD, 0xC3]
    assert got == answer
    assert later == b""   # the following IMMCs are a password being typed: never an echo


@pytest.mark.parametrize("baud", [9600, 38400])
def test_signs_on_to_a_device_left_in_session(baud):
    with MicroScribeEmulator(in_session_at=baud) as emu:
        dig = MicroScribeDigitizer(emu.port, baud=baud, timeout_s=0.5)
        try:
            info = dig.connect()
            assert info.serial == "40937" and emu.sessions == 1
            assert emu.commands[0] == hci.END_SESSION
        finally:
            dig.close()


def test_reconnects_after_a_host_that_never_ended_its_session(emulator):
    crashed = MicroScribeDigitizer(emulator.port, baud=38400, timeout_s=0.5)
    crashed.connect()
    crashed.ser.close()   # killed: the port closes, no END reaches the arm
    crashed.ser = None
    dig = MicroScribeDigitizer(emulator.port, baud=38400, timeout_s=0.5)
    try:
        dig.connect()
        emulator.set_joints(on_counts((0.1, 2.0, 5.0, 0.3, 4.0)))
        assert np.linalg.norm(np.subtract(dig.read().tip_m, emulator.true_tip_m())) < CHAIN_M
        assert emulator.sessions == 2
    finally:
        dig.close()


def test_waits_for_a_device_slow_to_sign_on():
    """A unit that needs 1 s to lock onto the rate: 0.45 s at a rate (br2lab's old budget)
    never hears the echo; the SDK's 3 s does."""
    with MicroScribeEmulator(signon_delay_s=1.0) as emu:
        hasty = MicroScribeDigitizer(emu.port, baud=9600, timeout_s=0.5, signon_window_s=0.45)
        with pytest.raises(DigitizerDisconnected, match="no MicroScribe answered"):
            hasty.connect()
        hasty.close()
    with MicroScribeEmulator(signon_delay_s=1.0) as emu:
        dig = MicroScribeDigitizer(emu.port, timeout_s=0.5)   # auto-baud, 3 s at each rate
        try:
            t0 = time.monotonic()
            assert dig.connect().details["baud"] == 9600
            assert time.monotonic() - t0 >= 1.0   # the device took its time, and was waited for
        finally:
            dig.close()


def test_auto_baud_finds_the_rate_of_a_session_left_open():
    """A fresh unit finds the host's rate itself; one left in session hears END only at that
    session's rate, which auto-baud reaches after a window at each rate before it."""
    with MicroScribeEmulator() as emu:
        dig = MicroScribeDigitizer(emu.port, timeout_s=0.5)
        try:
            assert dig.connect().details["baud"] == hci.BAUD_RATES[0]
        finally:
            dig.close()
    with MicroScribeEmulator(in_session_at=19200) as emu:
        dig = MicroScribeDigitizer(emu.port, timeout_s=0.5, signon_window_s=0.2)
        try:
            assert dig.connect().details["baud"] == 19200
            assert emu.commands[0] == hci.END_SESSION and emu.sessions == 1
        finally:
            dig.close()


def test_samples_are_registered_to_the_base_frame(emulator):
    angle = 0.4
    rot = np.array([[math.cos(angle), -math.sin(angle), 0], [math.sin(angle), math.cos(angle), 0],
                    [0, 0, 1]])
    d_pts = np.array([[0.3, 0.0, 0.1], [0.0, 0.3, 0.1], [0.2, 0.2, -0.1], [0.1, -0.2, 0.0]])
    fit = fit_rigid(d_pts, d_pts @ rot.T + [0.5, -0.1, 0.2])
    dig = MicroScribeDigitizer(emulator.port, baud=38400, timeout_s=0.5, registration=fit)
    try:
        dig.connect()
        sample = dig.read()
        assert sample.frame == "base"
        expected = rot @ np.array(emulator.true_tip_m()) + [0.5, -0.1, 0.2]
        assert np.allclose(sample.tip_m, expected, atol=QUANT_M)
    finally:
        dig.close()


def test_stream_uses_respond_to_motion(emulator, digitizer):
    digitizer.connect()
    emulator.set_joint_path(lambda t: (0.5 * t, 0.3, -0.6, 0.0, 0.5))
    samples = list(digitizer.stream(100.0, count=25))
    assert len(samples) == 25 and [s.seq for s in samples] == sorted(s.seq for s in samples)
    t_dev = [s.t_device_s for s in samples]
    assert all(b > a for a, b in itertools.pairwise(t_dev))
    assert hci.RESPOND_TO_MOTION in emulator.commands
    # the base joint turned while streaming: the tip moved
    assert np.linalg.norm(np.subtract(samples[-1].tip_m, samples[0].tip_m)) > 0.0
    assert digitizer.read().seq == 26  # motion mode ended; foreground queries work again


def test_unplugged_mid_stream_raises_disconnected(emulator, digitizer):
    digitizer.connect()
    timer = threading.Timer(0.2, emulator.unplug)   # started once samples flow (a loaded
    got = 0                                          # machine may be slow to the first)
    with pytest.raises(DigitizerDisconnected, match="MicroScribe on"):
        for _ in digitizer.stream(50.0, duration_s=10.0):
            got += 1
            if got == 1:
                timer.start()
                t0 = time.monotonic()
    timer.join()
    assert got >= 1 and time.monotonic() - t0 < 0.2 + 0.5 + 2.0
    with pytest.raises(DigitizerDisconnected):
        digitizer.read()


def test_unplugged_between_two_packets_of_a_stream_raises_disconnected(emulator, digitizer):
    """Pulled right after a packet: the next read first sets the port's timeout, which pyserial
    does by reconfiguring the port, and that fails on a pulled cable (SerialException, 1 run in
    7 of the test above when its unplug fell there): it is the digitizer disconnected too."""
    digitizer.connect()
    with pytest.raises(DigitizerDisconnected, match="MicroScribe on"):
        for _ in digitizer.stream(50.0, duration_s=10.0):
            emulator.unplug()
    with pytest.raises(DigitizerDisconnected):
        digitizer.read()


def test_unplugged_between_reads(emulator, digitizer):
    digitizer.connect()
    digitizer.read()
    emulator.unplug()
    with pytest.raises(DigitizerDisconnected):
        digitizer.read()


def test_hung_device_times_out_mid_read(emulator, digitizer):
    digitizer.connect()
    emulator.muted = True
    t0 = time.monotonic()
    with pytest.raises(DigitizerDisconnected, match="within 0.5 s"):
        digitizer.read()
    assert time.monotonic() - t0 < 0.5 + 2.0


def test_nothing_on_the_port(null_modem):
    dig = MicroScribeDigitizer(null_modem.port_a, baud=9600, timeout_s=0.2, signon_window_s=0.2)
    with pytest.raises(DigitizerDisconnected, match="no MicroScribe answered"):
        dig.connect()
    dig.close()


def test_wrong_device_is_named(null_modem):
    import serial
    other = serial.serial_for_url(null_modem.port_b, baudrate=9600, timeout=0.05)

    def impostor():
        end = time.monotonic() + 60.0                  # a ceiling: it answers at once
        buf = b""
        while time.monotonic() < end:
            buf += other.read(64)
            # BEGIN first: a read may hold a retried IMMC and the BEGIN after it, and clearing
            # the buffer on the IMMC lost the BEGIN (the impostor then never answered it)
            if b"BEGIN" in buf:
                other.write(b"OOPS\0")
                return
            if b"IMMC" in buf:
                other.write(b"IMMC" * buf.count(b"IMMC"))
                buf = buf.rsplit(b"IMMC", 1)[1]

    thread = threading.Thread(target=impostor, daemon=True)
    thread.start()
    # a reply timeout generous enough for a loaded machine (at 0.5 s it once came too late)
    dig = MicroScribeDigitizer(null_modem.port_a, baud=9600, timeout_s=10.0)
    try:
        with pytest.raises(DigitizerError, match="not MSCR"):
            dig.connect()
    finally:
        dig.close()
        thread.join()
        other.close()


def test_missing_port_is_reported():
    dig = MicroScribeDigitizer("/dev/does-not-exist", baud=9600)
    with pytest.raises(DigitizerDisconnected, match="cannot open"):
        dig.connect()
