"""Calibration, closed loop and the load estimate of the two-segment arm over the service, on
the simulated rig wearing a twin of it that is not the model (issue 20)."""

from __future__ import annotations

import numpy as np
import pytest

from br2lab.physics.arm import load_arm
from br2lab.physics.model import RodModel
from tests.service.svc import AUTH, fast_rig, make_client, wait_state

TWO = "br2-two-segment"
TWIN = {"prox_kappa_max_per_m": 7.0, "dist_kappa_max_per_m": 8.3}
"""What the twin the rig wears differs in from the arm file (and the fit frees). The fit's
residual is not asserted near the noise: on this rig a pose approached from above read up to
16 mm from the same pose approached from below with no play anywhere (the simulated
digitizer's warm-started solve of the two-segment rod, a second equilibrium, or a reading
before it settled: reported to the lead), which the diagnosis then rightly flags."""


def post(client, path: str, body: dict, status: int = 202) -> dict:
    reply = client.post(path, json=body, headers=AUTH)
    assert reply.status_code == status, reply.text
    return reply.json()


@pytest.mark.slow
def test_a_two_segment_session_fit_closed_loop_and_load_estimate_over_the_service(tmp_path):
    arm = load_arm(TWO)
    channels = list(arm.channel_names)
    rig = fast_rig(tmp_path, "two", digitizer_lines='noise_m = 0.0\nunit = "m"', settle_s=1.0,
                   arm="[arm]\n" + "".join(f"{k} = {v}\n" for k, v in TWIN.items()))
    with make_client(tmp_path / "data", arm=TWO, rig_path=str(rig)) as client:
        session = post(client, "/calibrations", {"load_g": 0, "points": 16, "label": "cal"})
        run = wait_state(client, session["id"], ("done", "failed"))
        assert run["state"] == "done", run["reason"]
        setpoints = client.get(f"/runs/{session['id']}/export").json()["setpoints"]
        for sp in setpoints:                 # every setpoint within the arm's limits and groups
            assert list(sp["pressures_kpa"]) == channels
            arm.check_pressures(arm.vector(sp["pressures_kpa"]))
        card = post(client, "/models", {"name": "two-fit", "runs": [session["id"]],
                                        "fit": list(TWIN), "folds": 0}, status=201)
        fit = card["fit"]
        assert fit["rms_m"] < fit["rms_before_m"]
        diagnosis = fit["diagnosis"]         # judged against the default noise, mapped per channel
        assert diagnosis["ratio"] == pytest.approx(     # the card rounds it to 3 decimals
            diagnosis["rms_m"] / diagnosis["expected_rms_m"], abs=5.1e-4)
        assert diagnosis["misses"] == (diagnosis["ratio"] > 2.0)
        assert [c["channel"] for c in diagnosis["by_channel"]] == channels
        listed = {m["name"]: m for m in client.get("/models").json()}
        assert listed["two-fit"]["fit"]["diagnosis"] == diagnosis      # the card over REST

        truth = RodModel(arm.with_params(TWIN))
        targets = truth.tip_positions(np.array([[120.0, 40.0, 0.0, 80.0, 0.0, 60.0],
                                                [60.0, 0.0, 90.0, 100.0, 50.0, 0.0]]), 0.0)
        run = post(client, "/runs", {"waypoints": targets.tolist(), "load_g": 0,
                                     "model": "two-fit", "tolerance_m": 0.001,
                                     "feedback": {"tolerance_m": 0.001}})
        done = wait_state(client, run["id"], ("done", "failed"))
        assert done["state"] == "done", done["reason"]
        report = client.get(f"/runs/{run['id']}/report").json()
        assert report["kind"] == "feedback"
        for row in report["waypoints"]:
            assert row["measured_error_cm"] <= 0.1 + 1e-9 or row["corrections"] == 3, row

        probe = post(client, "/load-estimates", {"model": "two-fit", "points": 4, "load_g": 6.0})
        done = wait_state(client, probe["id"], ("done", "failed"))
        assert done["state"] == "done", done["reason"]
        estimate = client.get(f"/runs/{probe['id']}/report").json()
        assert estimate["load_estimate_g"] == pytest.approx(6.0, abs=0.3), estimate
