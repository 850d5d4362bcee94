"""The loop from runs back to models, over REST: calibration sessions, fitted models, plans and
feedback runs on them, load estimates; with the simulated digitizer and with an operator typing
readings in (the manual digitizer), e-stop and abort in the middle of a correction."""

from __future__ import annotations

import time

import numpy as np
import pytest

from br2lab.physics.model import RodModel
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.br2 import br2_model, kpa
from tests.service.svc import AUTH, fast_rig, make_client, wait_state

ARM_SEED = 5
FIT = ["bend_stiffness_nm2", "kappa_max_per_m", "tau_max_rad_per_m", "bend_exponent",
       "bend_offset_kpa", "rot2_gain", "base_tilt_x_rad", "base_tilt_y_rad"]
"""Enough of the family for these tests to converge fast (the arm below differs in these)."""


def rig_file(tmp_path, kind: str, arm: bool = True) -> str:
    digitizer = 'noise_m = 0.0\nunit = "m"' if kind == "sim" else 'unit = "m"'
    return str(fast_rig(tmp_path, f"rig-{kind}", digitizer=kind, digitizer_lines=digitizer,
                        settle_s=0.03, arm=(
                            f"[arm]\nrandom = {ARM_SEED}\nbend_play_kpa = 0.0\n"
                            "rot1_play_kpa = 0.0\nrot2_play_kpa = 0.0\nstiffening_bend_per_kpa "
                            "= 0.0\nstiffening_rot_per_kpa = 0.0\ntip_mass_g = 0.0\n"
                            "twist_stiffness_nm2 = 0.012\nmass_per_length_kg_m = 0.2\n"
                            "rot1_gain = 1.0\nrot1_offset_kpa = 0.0\nrot2_offset_kpa = 0.0\n"
                            if arm else "")))


def post(client, path: str, body: dict, status: int = 202) -> dict:
    reply = client.post(path, json=body, headers=AUTH)
    assert reply.status_code == status, reply.text
    return reply.json()


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """One service on a simulated rig wearing an arm that is not the model."""
    tmp = tmp_path_factory.mktemp("loop")
    with make_client(tmp, rig_path=rig_file(tmp, "sim")) as client:
        yield client


@pytest.fixture(scope="module")
def fitted(sim):
    """A calibration session and the model fitted to it."""
    run = post(sim, "/calibrations", {"load_g": 0, "points": 16, "label": "cal"})
    assert wait_state(sim, run["id"], ("done", "failed"))["state"] == "done"
    card = post(sim, "/models", {"name": "arm5", "runs": [run["id"]], "fit": FIT, "folds": 0},
                status=201)
    return run["id"], card


def test_a_calibration_session_is_an_ordinary_run_over_the_design(sim, fitted):
    run_id, _ = fitted
    run = sim.get(f"/runs/{run_id}").json()
    assert run["kind"] == "calibration" and run["controller"]["points"] == 16
    report = sim.get(f"/runs/{run_id}/report").json()
    assert report["kind"] == "calibration" and len(report["points"]) == 16
    events = sim.get(f"/runs/{run_id}/export").json()["events"]
    assert [e["data"]["state"] for e in events if e["kind"] == "state"][-1] == "done"


def test_a_fit_becomes_a_model_the_service_plans_with(sim, fitted):
    run_id, card = fitted
    fit = card["fit"]
    assert card["name"] == "arm5" and card["provenance"]["runs"] == [run_id]
    assert fit["rms_m"] < fit["rms_before_m"] / 5 and fit["n_points"] == 16
    assert set(card["params"]) >= set(FIT) and all("sd" in card["params"][n] for n in FIT)
    assert "residuals" not in fit or fit["residuals"]
    listed = {m["name"]: m for m in sim.get("/models").json()}
    assert listed["nominal"]["in_use"] and not listed["arm5"]["in_use"]
    assert "residuals" not in listed["arm5"].get("fit", {})
    residuals = sim.get(f"/runs/{run_id}/report").json()["fits"][0]["residuals"]
    assert len(residuals) == 16 and all(r["after_m"] < r["before_m"] + 1e-3 for r in residuals)
    md = sim.get(f"/runs/{run_id}/report?format=md").text
    assert "Fit arm5" in md
    plan = post(sim, "/plan", {"waypoints": PAPER_WAYPOINTS[:2], "model": "arm5",
                               "method": "exact"}, status=200)
    assert plan["model_hash"] == card["hash"]
    assert sim.get("/models/arm5").json()["fit"]["residuals"]
    assert sim.get("/models/nope").status_code == 404


def test_a_policy_trained_on_another_model_is_refused_naming_both(sim, fitted):
    _, card = fitted
    reply = sim.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "model": "arm5"})
    assert reply.status_code == 422
    detail = reply.json()["detail"][0]
    assert detail["loc"] == ["body", "policy"]
    assert card["hash"] in detail["msg"] and "exact" in detail["msg"] and "train" in detail["msg"]


def test_the_family_policy_plans_on_the_fitted_model_at_once(sim, fitted):
    """The fitted arm is one of the shipped family policy's (with the fit's sd's): a Q-network
    plan on it without retraining, refused only at a load the family was not trained over."""
    _, card = fitted
    body = {"waypoints": PAPER_WAYPOINTS[:2], "model": "arm5", "policy": "family"}
    plan = post(sim, "/plan", body, status=200)
    assert plan["method"] == "policy" and plan["policy"] == "family"
    assert plan["model_hash"] == card["hash"]
    reply = sim.post("/plan", json=body | {"load_g": 30})
    assert reply.status_code == 422, reply.text
    detail = reply.json()["detail"][0]
    assert detail["loc"] == ["body", "load_g"] and "0 to 20 g" in detail["msg"]


def test_bad_fits_are_refused_naming_the_field_and_nothing_is_kept(sim, fitted):
    run_id, _ = fitted
    few = post(sim, "/runs", {"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0, "method": "exact"})
    wait_state(sim, few["id"], ("done",))
    cases = [({"name": "tiny", "runs": [few["id"]]}, 422, "runs"),
             ({"name": "arm5", "runs": [run_id]}, 409, None),
             ({"name": "../up", "runs": [run_id]}, 422, "name"),
             ({"name": "x", "runs": [999]}, 404, None),
             ({"name": "x", "runs": [run_id], "fit": ["gravity_m_s2"]}, 422, "fit"),
             ({"name": "x", "runs": [run_id], "folds": 1}, 422, "folds"),
             ({"name": "x", "runs": [True]}, 422, 0),         # not run 1
             ({"name": "x", "runs": [str(run_id)]}, 422, 0)]
    for body, status, field in cases:
        reply = sim.post("/models", json=body, headers=AUTH)
        assert reply.status_code == status, (body, reply.text)
        if field:
            assert reply.json()["detail"][0]["loc"][-1] == field, reply.text
    names = {m["name"] for m in sim.get("/models").json()}
    assert names.isdisjoint({"tiny", "x"})


def test_closed_loop_on_the_fitted_model_reaches_the_arm(sim, fitted):
    arm = br2_model(ARM_SEED)
    rng = np.random.default_rng(1)
    targets = arm.tip_positions(kpa(rng.uniform(60, 160, 3), rng.uniform(30, 170, 3)), 0.0)
    run = post(sim, "/runs", {"waypoints": targets.tolist(), "load_g": 0, "model": "arm5",
                              "method": "exact", "feedback": {"tolerance_m": 0.001}})
    assert wait_state(sim, run["id"], ("done", "failed"))["state"] == "done"
    report = sim.get(f"/runs/{run['id']}/report").json()
    assert report["kind"] == "feedback" and report["controller"]["tolerance_m"] == 0.001
    for row in report["waypoints"]:
        assert row["errors_cm"][0] == row["open_loop_error_cm"]
        assert row["measured_error_cm"] <= 0.1 + 1e-9 or row["corrections"] == 3, row
        assert len(row["errors_cm"]) == row["corrections"] + 1
    assert "open-loop error" in sim.get(f"/runs/{run['id']}/report?format=md").text
    csv = sim.get(f"/runs/{run['id']}/report?format=csv").text
    assert "open_loop_error_cm" in csv and "# kind: feedback" in csv


def test_bad_feedback_is_a_422_naming_the_field(sim):
    for feedback, field in (({"tolerance_m": 0}, "tolerance_m"), ({"method": "magic"}, "method"),
                            ({"max_corrections": 99}, "max_corrections")):
        reply = sim.post("/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                        "feedback": feedback}, headers=AUTH)
        assert reply.status_code == 422 and reply.json()["detail"][0]["loc"][-1] == field


def test_a_load_estimate_reports_the_load_the_arm_carries(tmp_path):
    """On a simulated arm that is the model in use, carrying 9 g."""
    with make_client(tmp_path, rig_path=rig_file(tmp_path, "sim", arm=False)) as client:
        run = post(client, "/load-estimates", {"points": 5, "load_g": 9.0})
        assert wait_state(client, run["id"], ("done",))
        report = client.get(f"/runs/{run['id']}/report").json()
        assert report["kind"] == "load_estimate" and report["model"] == "nominal"
        assert report["load_estimate_g"] == pytest.approx(9.0, abs=0.5)
        assert 0 < report["load_estimate_sd_g"] < 1.0
        assert "Load estimate" in client.get(f"/runs/{run['id']}/report?format=md").text
        reply = client.post("/load-estimates", json={"points": 9}, headers=AUTH)
        assert reply.status_code == 422 and reply.json()["detail"][0]["loc"][-1] == "points"


# -- an operator typing readings in -------------------------------------------------------------

def operate(client, run_id: int, truth: RodModel, until: str | None = None,
            timeout_s: float = 120.0) -> dict:
    """Answer every reading the run asks for with the truth's tip at the pressures applied
    (as a person with a ruler would), until the run ends, or it asks at a setpoint of kind
    ``until`` (then stop answering and return its request)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        run = client.get(f"/runs/{run_id}").json()
        if run["state"] not in ("pending", "running", "paused", "aborting"):
            return run
        rig = client.get("/rig").json()
        awaiting = (rig.get("executor") or {}).get("awaiting_sample")
        if awaiting:
            setpoint = next(s for s in client.get(f"/runs/{run_id}/export").json()["setpoints"]
                            if s["step"] == awaiting["step"])
            if until and setpoint["kind"] == until:
                return awaiting
            tip = truth.tip_positions(kpa(setpoint["bend_kpa"], setpoint["rot1_kpa"],
                                          setpoint["rot2_kpa"]), run["load_g"])[0]
            reply = client.post(f"/runs/{run_id}/samples",
                                json={"tip": tip.tolist(), "step": awaiting["step"]},
                                headers=AUTH)
            assert reply.status_code == 201, reply.text
        time.sleep(0.01)
    raise AssertionError(f"run {run_id} did not end within {timeout_s} s")


@pytest.fixture(scope="module")
def manual(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("manual")
    with make_client(tmp, rig_path=rig_file(tmp, "manual", arm=False)) as client:
        yield client


TRUTH = br2_model(ARM_SEED)
"""What the operator's ruler reads: an arm that is not the model in use."""


def test_a_manual_calibration_and_fit_over_rest(manual):
    run = post(manual, "/calibrations", {"load_g": 0, "points": 12})
    assert operate(manual, run["id"], TRUTH)["state"] == "done"
    samples = manual.get(f"/runs/{run['id']}/export").json()["samples"]
    assert len(samples) == 12 and {s["source"] for s in samples} == {"manual"}
    card = post(manual, "/models", {"name": "typed", "runs": [run["id"]],
                                    "fit": FIT[:6], "folds": 0}, status=201)
    assert card["fit"]["rms_m"] < card["fit"]["rms_before_m"]


def test_a_manual_feedback_run_asks_for_every_correction(manual):
    run = post(manual, "/runs", {"waypoints": PAPER_WAYPOINTS[:2], "load_g": 0,
                                 "method": "exact", "feedback": {"max_corrections": 2}})
    done = operate(manual, run["id"], TRUTH)
    assert done["state"] == "done"
    setpoints = manual.get(f"/runs/{run['id']}/export").json()["setpoints"]
    assert any(s["kind"] == "correction" for s in setpoints)
    report = manual.get(f"/runs/{run['id']}/report").json()
    assert all(len(r["errors_cm"]) == r["corrections"] + 1 for r in report["waypoints"])


@pytest.mark.parametrize("stop", ["estop", "abort"])
def test_an_estop_or_abort_in_a_correction_stops_the_run_vented(manual, stop):
    run = post(manual, "/runs", {"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                 "method": "exact", "feedback": {"tolerance_m": 0.0001}})
    awaiting = operate(manual, run["id"], TRUTH, until="correction")
    assert awaiting["waypoint"] == 0
    if stop == "estop":
        assert manual.post("/estop", json={"reason": "in a correction"}).json()["vented"]
        assert wait_state(manual, run["id"], ("estopped",))["reason"].endswith("in a correction")
        latch = manual.get("/rig").json()["latch"]
        assert manual.post("/rig/clear", json={"latch": latch}, headers=AUTH).status_code == 200
    else:
        assert manual.post(f"/runs/{run['id']}/abort", headers=AUTH).status_code == 200
        assert wait_state(manual, run["id"], ("aborted",))["state"] == "aborted"
    rig = manual.get("/rig").json()
    assert rig["vented"] and all(v == 0.0 for v in rig["applied_kpa"].values())


def test_a_one_load_fit_is_kept_only_acknowledged_and_its_plans_say_so(sim, fitted):
    """Issue 22: a one-session fit freeing the tip's mass was kept silently. Over REST it is a
    422 at ``acknowledge`` (nothing kept); acknowledged, its card carries the warning, and
    so does every plan on it."""
    run_id, _ = fitted
    body = {"name": "one-load", "runs": [run_id], "fit": FIT + ["tip_mass_g"], "folds": 0}
    reply = sim.post("/models", json=body, headers=AUTH)
    assert reply.status_code == 422, reply.text
    (detail,) = reply.json()["detail"]
    assert detail["loc"][-1] == "acknowledge" and "every session at 0 g" in detail["msg"]
    assert "one-load" not in {m["name"] for m in sim.get("/models").json()}
    card = post(sim, "/models", body | {"acknowledge": True}, status=201)
    assert any("every session at 0 g" in w for w in card["fit"]["warnings"])
    plan = post(sim, "/plan", {"waypoints": PAPER_WAYPOINTS[:2], "method": "exact",
                               "model": "one-load"}, status=200)
    assert any(w.startswith("model one-load: every session at 0 g") for w in plan["warnings"])
    adopted = post(sim, "/runs", {"plan": plan, "settle_s": 0.0})     # and when handed back in
    stored = sim.get(f"/runs/{adopted['id']}").json()["plan"]
    assert stored["warnings"] == plan["warnings"]
    wait_state(sim, adopted["id"], ("done", "failed", "aborted"))


def test_a_continuous_plan_handed_in_keeps_its_predictions_in_the_report(sim, fitted):
    """Issue 22: Start run after a continuous plan (``POST /runs {plan: <the /plan reply>}``)
    reported other predictions than the plan's (Table II at 12 g: 0.099 / 1.874 / 4.324 /
    0.576 cm planned, 0.285 / 1.525 / 4.039 / 0.646 reported) and lost ``continuous``."""
    plan = post(sim, "/plan", {"waypoints": PAPER_WAYPOINTS, "load_g": 12.0, "method": "exact",
                               "continuous": True, "model": "arm5"}, status=200)
    run = post(sim, "/runs", {"plan": plan, "settle_s": 0.0})
    assert wait_state(sim, run["id"], ("done", "failed"))["state"] == "done"
    assert sim.get(f"/runs/{run['id']}").json()["plan"]["meta"]["continuous"] is True
    report = sim.get(f"/runs/{run['id']}/report").json()
    assert [r["predicted_error_cm"] for r in report["waypoints"]] == pytest.approx(
        [100 * w["predicted_error_m"] for w in plan["waypoints"]], abs=1e-3)
    # one convention (docs/formats.md): SI keys, the cm ones their aliases (issue 22: the
    # report had predicted_error_cm where the plan had predicted_error_m)
    for row, w in zip(report["waypoints"], plan["waypoints"]):
        assert row["predicted_error_m"] == pytest.approx(w["predicted_error_m"], abs=1e-5)
        assert row["target_m"] == pytest.approx(w["target_m"], abs=1e-5)
        assert row["predicted_error_cm"] == pytest.approx(100 * row["predicted_error_m"])
        assert row["measured_error_m"] == pytest.approx(row["measured_error_cm"] / 100)
    summary = report["summary"]
    assert summary["measured_error_mean_m"] == pytest.approx(
        summary["measured_error_mean_cm"] / 100, abs=1e-5)
