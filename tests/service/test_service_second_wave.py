"""The second wave's routes attacked (issue 11): calibration sessions, fits, model files, load
estimates, backbones, reports and feedback runs, as an attacker and as a careless operator
would use them. Each test is a defect that was found and fixed, or an attack that held."""

from __future__ import annotations

from tests.service.svc import AUTH, make_client

NO_DIGITIZER_RIG = """
name = "no-digitizer"
[sim]
tau_s = 0.005
noise_kpa = 0.0
hysteresis_kpa = 0.0
accuracy_fs = 0.0
[digitizer]
kind = "none"
[run]
settle_s = 0.01
"""


def no_digitizer_client(tmp_path):
    rig = tmp_path / "no-digitizer.toml"
    rig.write_text(NO_DIGITIZER_RIG)
    return make_client(tmp_path, rig_path=str(rig))


def test_a_rig_without_a_digitizer_refuses_measuring_runs_before_pressurising(tmp_path):
    """A calibration session or a load estimate measures the tip at every point: on a rig with
    no digitizer they used to run their whole design (the arm pressurised for nothing) and
    the load estimate's report was a 500. Now a 422 naming the field, and no run."""
    with no_digitizer_client(tmp_path) as client:
        for path, body in (("/calibrations", {"load_g": 0, "points": 6}),
                           ("/load-estimates", {"points": 2})):
            reply = client.post(path, json=body, headers=AUTH)
            assert reply.status_code == 422, reply.text
            assert reply.json()["detail"][0]["loc"] == ["body", "points"]
            assert "digitizer" in reply.json()["detail"][0]["msg"]
        assert client.get("/runs").json() == []
        assert client.get("/rig").json()["vented"]
