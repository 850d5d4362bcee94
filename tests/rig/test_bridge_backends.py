"""The bridge's backends: the ITV0050 twin's physics, and the myRIO FPGA register writes.

The nifpga backend cannot meet a real FPGA in CI; here NI's ``nifpga`` module is replaced by a
register map that records what the bridge writes, which is what that backend's correctness is:
the register names of the default personality, 12-bit codes, the latch, the caps.
"""

from __future__ import annotations

import ast
import math
import subprocess
import sys
import types
from pathlib import Path

import pytest

from br2bridge.backends import BackendError, NiFpgaBackend, SimBackend

BRIDGE_DIR = Path(__file__).resolve().parents[2] / "hardware" / "br2bridge"


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def twin(**kwargs):
    clock = Clock()
    params = dict(tau_s=0.1, hysteresis_kpa=0.0, noise_kpa=0.0, accuracy_fs=0.0)
    params.update(kwargs)
    return SimBackend(["bend"], {"bend": 1.0}, clock=clock, **params), clock


def test_twin_is_a_first_order_lag():
    backend, clock = twin()
    backend.write_volts({"bend": 0.5})           # 90 kPa nominal
    clock.t = 0.1
    assert backend.true_kpa()["bend"] == pytest.approx(90 * (1 - math.exp(-1)), rel=1e-6)
    clock.t = 1.0
    assert backend.true_kpa()["bend"] == pytest.approx(90.0, abs=0.01)


def test_zero_volts_vents_and_any_input_regulates_to_the_floor():
    backend, clock = twin()
    backend.write_volts({"bend": 0.001})         # 0.18 kPa nominal: the 1 kPa floor
    clock.t = 2.0
    assert backend.true_kpa()["bend"] == pytest.approx(1.0, abs=1e-6)
    backend.write_volts({"bend": 0.0})
    clock.t = 4.0
    assert backend.true_kpa()["bend"] < 1e-6


def test_hysteresis_depends_on_the_direction_of_approach():
    backend, clock = twin(hysteresis_kpa=4.0)
    backend.write_volts({"bend": 0.5})
    clock.t = 2.0
    from_below = backend.true_kpa()["bend"]
    backend.write_volts({"bend": 0.9})
    clock.t = 4.0
    backend.write_volts({"bend": 0.5})
    clock.t = 6.0
    from_above = backend.true_kpa()["bend"]
    assert from_above - from_below == pytest.approx(4.0, abs=0.01)


def test_static_error_is_within_the_accuracy_and_seeded():
    errors = []
    for seed in range(20):
        backend, clock = twin(accuracy_fs=0.01, seed=seed)
        backend.write_volts({"bend": 1.0})
        clock.t = 5.0
        errors.append(backend.true_kpa()["bend"] - 180.0)
    assert max(abs(e) for e in errors) <= 9.0 and len({round(e, 6) for e in errors}) > 10
    again, clock = twin(accuracy_fs=0.01, seed=3)
    again.write_volts({"bend": 1.0})
    clock.t = 5.0
    assert again.true_kpa()["bend"] - 180.0 == pytest.approx(errors[3])


class FakeRegister:
    def __init__(self, log, name, value=0):
        self.log, self.name, self.value = log, name, value

    def write(self, value):
        self.log.append((self.name, value))
        self.value = value

    def read(self):
        return self.value


def fake_nifpga(monkeypatch, scaling=None):
    log = []

    class Session:
        def __init__(self, bitfile, resource):
            log.append(("open", bitfile, resource))
            names = ["SYS.RDY", "AO.SYS.GO"] + [f"AO.{c}.VAL" for c in ("A_0", "A_1", "B_0")] \
                + [f"AI.{c}.VAL" for c in ("A_0", "A_1", "B_0")]
            self.registers = {n: FakeRegister(log, n) for n in names}
            for ao, (weight, offset) in (scaling or {}).items():
                self.registers[f"AO{ao}WGHT"] = FakeRegister(log, f"AO{ao}WGHT", weight)
                self.registers[f"AO{ao}OFST"] = FakeRegister(log, f"AO{ao}OFST", offset)
            self.registers["SYS.RDY"].value = True
            self.registers["AI.A_0.VAL"].value = round(2.0 / 5 * 4095)  # monitor 2 V

        def close(self):
            log.append(("close",))

    monkeypatch.setitem(sys.modules, "nifpga", types.SimpleNamespace(Session=Session))
    return log


def test_nifpga_writes_codes_to_the_default_personality_and_latches(monkeypatch):
    log = fake_nifpga(monkeypatch)
    caps = {"bend": 0.9576, "rot1": 1.0725, "rot2": 1.0725}
    backend = NiFpgaBackend(["bend", "rot1", "rot2"], caps,
                            {"bend": "A_0", "rot1": "A_1", "rot2": "B_0"}, monitor={"bend": "A_0"})
    backend.open()
    assert log[0] == ("open", "/var/local/natinst/bitfiles/NiFpga_MyRio1900Fpga60.lvbitx", "RIO0")
    assert ("AO.A_0.VAL", 0) in log and log[-1] == ("AO.SYS.GO", True)  # vented at open
    del log[:]
    backend.write_volts({"bend": 0.5, "rot2": 1.0})
    assert log == [("AO.A_0.VAL", round(0.5 / 5 * 4095)), ("AO.B_0.VAL", 819),
                   ("AO.SYS.GO", True)]
    assert backend.read_kpa()["bend"] == pytest.approx(900 * (2.0 - 1.0) / 4, abs=1.0)
    del log[:]
    with pytest.raises(BackendError, match="outside"):
        backend.write_volts({"bend": 0.96})
    assert log == []  # nothing reached the FPGA
    backend.close()
    assert ("AO.A_0.VAL", 0) in log and log[-1] == ("close",)


def test_nifpga_failures_are_backend_errors(monkeypatch):
    fake_nifpga(monkeypatch)
    backend = NiFpgaBackend(["bend"], {"bend": 1.0}, {"bend": "A_0"})
    with pytest.raises(BackendError, match="not open"):
        backend.write_volts({"bend": 0.1})
    backend.open()
    backend._session.registers["AO.A_0.VAL"].write = lambda value: (_ for _ in ()).throw(
        RuntimeError("FPGA gone"))
    with pytest.raises(BackendError, match="FPGA write failed: FPGA gone"):
        backend.write_volts({"bend": 0.1})
    with pytest.raises(ValueError, match="no AO register"):
        NiFpgaBackend(["bend", "rot1"], {"bend": 1, "rot1": 1}, {"bend": "A_0"})


def test_nifpga_missing_package_is_explained(monkeypatch):
    monkeypatch.setitem(sys.modules, "nifpga", None)
    with pytest.raises(BackendError, match="pip install nifpga"):
        NiFpgaBackend(["bend"], {"bend": 1.0}, {"bend": "A_0"}).open()


# -- deployable alone ---------------------------------------------------------------------------

@pytest.mark.parametrize("path", sorted(BRIDGE_DIR.glob("*.py")), ids=lambda p: p.name)
def test_bridge_source_is_python_37(path):
    ast.parse(path.read_text(), filename=str(path), feature_version=(3, 7))


def test_bridge_imports_nothing_of_br2lab():
    code = (f"import sys; sys.path.insert(0, {str(BRIDGE_DIR.parent)!r}); "
            "import br2bridge.__main__, br2bridge.transports, br2bridge.core; "
            "assert br2bridge.__file__.startswith(sys.path[0]); "
            "bad = [m for m in sys.modules if m.split('.')[0] in "
            "('br2lab', 'numpy', 'torch', 'scipy', 'fastapi', 'zmq', 'serial', 'nifpga')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-I", "-c", code], cwd=BRIDGE_DIR.parent,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr


# -- myRIO factory calibration (AO weight/offset) and the nominal-calibration guard ---------------

def test_ao_code_uses_weight_and_offset_in_nanovolts():
    from br2bridge.backends import ao_code
    # hand-derived: 1 V with 1.221 mV per code and a -5 mV offset: (1 + 0.005) / 0.001221 = 823.1
    assert ao_code(1.0, weight_nv=1_221_000, offset_nv=-5_000_000) == 823
    assert ao_code(1.0) == round(1.0 / 5 * 4095) == 819  # nominal, no registers
    assert ao_code(0.0, weight_nv=1_221_000, offset_nv=-5_000_000) == 0  # vent is code 0
    # never above the cap's code, whatever the rounding
    cap = ao_code(0.9576, weight_nv=1_221_000, offset_nv=-5_000_000, floor=True)
    assert cap * 0.001221 - 0.005 <= 0.9576


def test_nifpga_applies_the_factory_calibration_registers_when_present(monkeypatch):
    log = fake_nifpga(monkeypatch, scaling={"A_0": (1_221_000, 2**32 - 5_000_000)})
    backend = NiFpgaBackend(["bend", "rot2"], {"bend": 1.0725, "rot2": 1.0725},
                            {"bend": "A_0", "rot2": "B_0"})
    backend.open()
    assert backend.scaling["bend"] == (1_221_000, -5_000_000)  # offset is a signed 32-bit nV
    assert backend.scaling["rot2"] is None  # no registers for B_0 in this personality
    del log[:]
    backend.write_volts({"bend": 1.0, "rot2": 1.0})
    assert log == [("AO.A_0.VAL", 823), ("AO.B_0.VAL", 819), ("AO.SYS.GO", True)]


def test_nifpga_refuses_an_implausible_factory_calibration(monkeypatch):
    fake_nifpga(monkeypatch, scaling={"A_0": (2_500_000, 0)})
    backend = NiFpgaBackend(["bend"], {"bend": 1.0}, {"bend": "A_0"})
    with pytest.raises(BackendError, match="AOA_0WGHT"):
        backend.open()


def test_nominal_calibration_is_refused_on_the_real_dac_without_the_flag():
    from br2bridge.__main__ import ConfigError, build_core, build_parser, load_config
    args = ["--zmq", "tcp://127.0.0.1:*", "--backend", "nifpga"]
    with pytest.raises(ConfigError, match="--allow-nominal-calibration"):
        build_core(load_config(build_parser().parse_args(args)))
    core = build_core(load_config(build_parser().parse_args(args + [
        "--allow-nominal-calibration"])))
    assert core.backend.name == "nifpga"
    # the sim backend needs no flag
    assert build_core(load_config(build_parser().parse_args(["--zmq", "x"])))
