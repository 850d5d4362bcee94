"""The Python client against ``br2lab serve`` on a loopback port: every call of the second wave
(calibration, fit, load estimate, plans and feedback runs on the fitted model, side-by-side
reports, exports) and the progress lines a person reads."""

from __future__ import annotations

import io

import h5py
import numpy as np
import pytest

from br2lab.client import ApiError, Client, describe, print_progress
from br2lab.service.process import ServiceProcess
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import TOKEN
from tests.service.test_service_loop import FIT, rig_file

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("client")
    server = ServiceProcess(tmp / "data", rig=rig_file(tmp, "sim"), token=TOKEN)
    try:
        with Client(server.url, token=TOKEN) as client:
            yield client
    finally:
        server.stop()


def test_the_second_wave_through_the_client(lab, capsys):
    sessions = []
    for load_g in (0, 12):                        # unloaded, then a known load hung on the tip
        sessions.append(lab.calibrate(load_g, points=8, label=f"cal {load_g} g"))
        run = lab.wait(sessions[-1], progress=print_progress)
        assert run["state"] == "done", run["reason"]
    cal, loaded = sessions
    out = capsys.readouterr().out
    assert "step 1 (waypoint 1, calibration)" in out and "tip (" in out and "state done" in out

    card = lab.fit_model("arm", [cal, loaded], fit=FIT + ["tip_mass_g"], folds=0)
    assert card["name"] == "arm" and card["provenance"]["runs"] == [cal, loaded]
    assert lab.model("arm")["hash"] == card["hash"]
    assert {m["name"] for m in lab.models()} >= {"nominal", "arm"}
    with pytest.raises(ApiError) as again:
        lab.fit_model("arm", [cal])
    assert again.value.status == 409

    estimate = lab.estimate_load(model="arm", sim_load_g=6.0)
    assert abs(estimate["load_estimate_g"] - 6.0) < 3.0 and estimate["load_estimate_sd_g"] > 0

    plan = lab.plan(PAPER_WAYPOINTS[:2], 6.0, method="exact", model="arm", tolerance_m=0.005)
    assert plan["model_hash"] == card["hash"] and plan["tolerance_m"] == 0.005
    run_id = lab.run(PAPER_WAYPOINTS[:1], 6.0, method="exact", model="arm", feedback={},
                     label="closed")            # (the paper's second is beyond this arm at 6 g)
    assert lab.wait(run_id)["state"] == "done"
    report = lab.report(run_id)
    assert report["waypoints"][0]["measured_error_cm"] < 0.3

    side = lab.compare([cal, run_id])
    assert [r["run_id"] for r in side["runs"]] == [cal, run_id]
    assert "closed" in lab.compare([cal, run_id], format="md")
    with h5py.File(io.BytesIO(lab.export(run_id, format="hdf5"))) as f:
        assert len(f["samples"]["tip_m"]) >= report["summary"]["n_measured"]

    points = np.array(lab.backbone({"bend": 100.0, "rot1": 60.0}, load_g=6.0,
                                   model="arm")["points_m"])
    assert points.shape[1] == 3 and np.allclose(points[0], 0.0, atol=1e-6)
    assert len(lab.workspace(6.0, model="arm")) > 0


def test_the_arm_and_its_tips_through_the_client(lab):
    arm = lab.arm()
    channels = [c["name"] for c in arm["channels"]]
    assert arm["name"] == "br2" and len(channels) == 3
    setpoint = {channels[0]: 100.0, channels[1]: 60.0}
    tips = lab.tips([setpoint, {}])            # at 0 g: the tip table planners start with
    plan = lab.plan([tips[0]], 0, method="exact")
    assert plan["waypoints"][0]["predicted_error_m"] < 0.01       # where the model puts it
    assert np.allclose(tips[1][:2], 0.0, atol=1e-9)               # vented: straight down
    with pytest.raises(ApiError) as refused:
        lab.tips([{channels[0]: 1e3}])
    assert refused.value.status == 422 and f"{channels[0]}_kpa" in str(refused.value)


def test_run_without_a_load_is_refused_before_any_request():
    with pytest.raises(ValueError, match="load_g"):
        Client("http://127.0.0.1:9").run(PAPER_WAYPOINTS)


@pytest.mark.parametrize("kind, data, expected", [
    ("setpoint", {"step": 2, "waypoint": 0, "kind": "plan", "bend_kpa": 100.0, "rot1_kpa": 60.0,
                  "rot2_kpa": 0.0}, "step 3 (waypoint 1, plan): bend 100.0 rot1 60.0 rot2 0.0 kPa"),
    ("state", {"state": "aborted", "reason": "operator"}, "state aborted: operator"),
    ("sample", {"tip_m": [0.01, -0.02, -0.3], "source": "sim"},
     "  tip (1.00, -2.00, -30.00) cm from sim"),
    ("rig", {"anything": 1}, None),
])
def test_progress_lines_number_steps_from_one(kind, data, expected):
    assert describe(kind, data) == expected


def test_session_command_runs_a_calibration_and_a_load_estimate(lab, capsys, tmp_path,
                                                                  monkeypatch):
    from br2lab.cli import main

    url = str(lab.http.base_url).rstrip("/")
    assert main(["session", "calibration", "--load", "0", "--points", "6", "--label", "cli",
                 "--url", url, "--token", TOKEN]) == 0
    out = capsys.readouterr().out
    run_id = int(out.split("run ", 1)[1].split()[0])
    assert lab.get_run(run_id)["kind"] == "calibration" and lab.get_run(run_id)["label"] == "cli"
    assert "step 1 (pose 1, calibration)" in out and f"--runs {run_id}" in out   # not waypoints

    (tmp_path / "token").write_text(TOKEN + "\n")          # the token from the data folder
    monkeypatch.delenv("BR2LAB_TOKEN", raising=False)
    assert main(["session", "load-estimate", "--points", "3", "--url", url,
                 "--data-dir", str(tmp_path)]) == 0
    assert "load estimate: " in capsys.readouterr().out

    with pytest.raises(SystemExit) as refused:          # a bad request: exit 2 naming the field
        main(["session", "calibration", "--load", "99", "--url", url, "--token", TOKEN])
    assert refused.value.code == 2 and "load_g" in capsys.readouterr().err
    with pytest.raises(SystemExit) as no_token:
        main(["session", "calibration", "--load", "0", "--url", url,
              "--data-dir", str(tmp_path / "empty")])
    assert no_token.value.code == 2 and "--token" in capsys.readouterr().err

    # issue 22: a refused token is one line and exit 4, not an ApiError's traceback
    assert main(["session", "load-estimate", "--url", url, "--token", "not-the-token"]) == 4
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "refused the token (HTTP 401)" in err, err


def test_session_against_a_service_that_is_down_is_one_line_and_exit_3(capsys):
    """Issue 22: ``br2lab session ...`` with no service ended in an httpx.ConnectError
    traceback."""
    import socket

    from br2lab.cli import main

    with socket.socket() as s:             # a port nothing listens on (bound, then closed)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"http://127.0.0.1:{port}"
    for argv in (["calibration", "--load", "0"], ["load-estimate"]):
        assert main(["session", *argv, "--url", url, "--token", TOKEN]) == 3
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"cannot reach the service at {url}" in err, err
        assert "Traceback" not in err and "br2lab serve" in err


def test_typed_readings_through_the_client(tmp_path):
    """``add_sample`` names the step it is of, and a reading the service finds implausible
    comes back as an ApiError saying how far (sent again with ``confirm=True`` it is kept); a
    step other than the one awaited is a 409; a bool is never sent as a number."""
    import time

    server = ServiceProcess(tmp_path / "data", rig=rig_file(tmp_path, "manual", arm=False),
                            token=TOKEN)
    try:
        with Client(server.url, token=TOKEN) as lab:
            run_id = lab.run(PAPER_WAYPOINTS[:2], 0, method="exact", settle_s=0.0)

            def awaited(after=-1):
                end = time.monotonic() + 60
                while time.monotonic() < end:
                    waiting = (lab.rig()["executor"] or {}).get("awaiting_sample")
                    if waiting and waiting["step"] > after:
                        return waiting["step"]
                    time.sleep(0.02)
                raise AssertionError("the run never asked for a reading")

            step = awaited()
            plan = lab.get_run(run_id)["plan"]
            tip_cm = [100 * v for v in plan["steps"][step]["predicted_tip_m"]]
            with pytest.raises(ApiError) as slip:
                lab.add_sample(run_id, tip_cm, step=step, unit="mm")
            assert slip.value.status == 422
            assert slip.value.detail[0]["type"] == "implausible_reading"
            assert "typed in cm with the unit mm?" in str(slip.value)
            with pytest.raises(ValueError, match="True is not a number"):
                lab.add_sample(run_id, [True, 0.0, -0.3], step=step)
            kept = lab.add_sample(run_id, [0.0, 0.0, -0.02], step=step, confirm=True)
            assert kept["step"] == step and kept["tip_m"] == [0.0, 0.0, -0.02]
            second = awaited(after=step)
            with pytest.raises(ApiError) as earlier:
                lab.add_sample(run_id, tip_cm, step=step, unit="cm")
            assert earlier.value.status == 409
            assert f"waits for the reading of step {second + 1}" in str(earlier.value)
            lab.add_sample(run_id, plan["steps"][second]["predicted_tip_m"], step=second)
            assert lab.wait(run_id)["state"] == "done"
            assert [r["n_samples"] for r in lab.report(run_id)["waypoints"]] == [1, 1]
    finally:
        server.stop()


def test_the_two_segment_arm_through_br2lab_serve_and_the_client(tmp_path, capsys):
    """``br2lab serve --arm br2-two-segment --rig`` (a rig file naming no channel: it drives
    the arm's six, its twins settling at once) and the client: GET /arm, a plan by the
    default method (continuous: the arm has no lattice), an open-loop run and its report."""
    from br2lab.physics.arm import load_arm
    from br2lab.physics.model import RodModel
    from tests.service.svc import fast_rig

    arm = load_arm("br2-two-segment")
    setpoint = {"prox_bend": 100.0, "prox_rot1": 60.0, "dist_bend": 90.0, "dist_rot2": 40.0}
    target = RodModel(arm).tip_positions(arm.vector(setpoint, fill=0.0))[0].tolist()
    server = ServiceProcess(tmp_path / "data", rig=fast_rig(tmp_path, "fast", settle_s=1.0),
                            token=TOKEN, extra_args=("--arm", "br2-two-segment"))
    try:
        with Client(server.url, token=TOKEN) as client:
            assert [c["name"] for c in client.arm()["channels"]] == list(arm.channel_names)
            plan = client.plan([target], 0.0, tolerance_m=0.001)
            assert plan["method"] == "continuous" and plan["waypoints"][0]["on_target"]
            run_id = client.run([target], 0.0, tolerance_m=0.001, label="two segments")
            run = client.wait(run_id, progress=print_progress)
            assert run["state"] == "done", run["reason"]
            out = capsys.readouterr().out
            assert "prox_bend " in out and "dist_rot2 " in out   # the progress lines' channels
            report = client.report(run_id)
            assert list(report["waypoints"][0]["pressures_kpa"]) == list(arm.channel_names)
            assert report["waypoints"][0]["measured_error_cm"] < 0.3
            line = client.backbone({"dist_bend": 90.0})
            assert line["kpa"]["dist_bend"] == 90.0
    finally:
        server.stop()
