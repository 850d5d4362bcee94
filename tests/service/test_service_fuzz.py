"""No input yields a 500: fuzzed JSON bodies on every route that takes one."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.service.svc import AUTH, clear, make_client

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**30, 10**30))
scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=20))
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=8), inner, max_size=5)),
    max_leaves=20)
points = st.lists(st.one_of(numbers, scalars), min_size=0, max_size=4)
plan_bodies = st.fixed_dictionaries(
    {}, optional={"waypoints": st.one_of(st.lists(points, max_size=6), values),
                  "load_g": st.one_of(numbers, scalars), "method": st.one_of(
                      st.sampled_from(["policy", "exact", "EXACT", ""]), values),
                  "policy": st.one_of(st.none(), st.text(max_size=120)),
                  "settle_s": st.one_of(numbers, scalars), "label": values, "plan": values,
                  "tip": points, "unit": st.one_of(st.sampled_from(["m", "cm", "km"]), values),
                  "step": st.one_of(numbers, scalars), "reason": values})

ROUTES = ["/plan", "/runs", "/runs/1/samples", "/estop", "/runs/1/abort"]


def test_fuzzed_bodies_never_get_a_500(tmp_path):
    with make_client(tmp_path) as client:
        @settings(max_examples=120, deadline=None, database=None,
                  suppress_health_check=[HealthCheck.too_slow])
        @given(route=st.sampled_from(ROUTES), body=st.one_of(plan_bodies, values))
        def check(route, body):
            import json

            text = json.dumps(body, allow_nan=True)
            reply = client.post(route, content=text, headers=AUTH | {
                "content-type": "application/json"})
            assert reply.status_code < 500, (route, text, reply.text)
            if route == "/estop" and reply.status_code == 200:
                clear(client)
            for run in client.get("/runs").json():          # don't let a fuzzed run linger
                if run["state"] in ("running", "paused", "pending"):
                    client.post(f"/runs/{run['id']}/abort", headers=AUTH)
        check()


huge_ints = st.one_of(st.integers(-10**25, 10**25), st.sampled_from([0, 1, 2**63, -1]))
get_paths = st.one_of(
    st.builds(lambda i: f"/runs/{i}", huge_ints),
    st.builds(lambda i, f: f"/runs/{i}/report?format={f}", huge_ints,
              st.sampled_from(["json", "csv", "md", "pdf", ""])),
    st.builds(lambda i, f: f"/runs/{i}/export?format={f}", huge_ints,
              st.sampled_from(["json", "csv", "xml"])),
    st.builds(lambda a, b: f"/runs?limit={a}&offset={b}", huge_ints, huge_ints),
    st.builds(lambda x: f"/workspace?load_g={x}", st.one_of(numbers, st.text(
        st.characters(min_codepoint=0x21, max_codepoint=0x7e, exclude_characters="#&?%"),
        max_size=5))),
)


def test_fuzzed_gets_never_get_a_500(tmp_path):
    with make_client(tmp_path) as client:
        @settings(max_examples=80, deadline=None, database=None,
                  suppress_health_check=[HealthCheck.too_slow])
        @given(path=get_paths)
        def check(path):
            reply = client.get(path)
            assert reply.status_code < 500, (path, reply.text)
        check()


@pytest.mark.slow
def test_mutated_real_plans_never_get_a_500_and_never_run_past_a_limit(tmp_path):
    from br2lab.service.schemas import PAPER_WAYPOINTS
    from tests.br2 import MAX_KPA

    with make_client(tmp_path) as client:
        plan = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:2], "load_g": 0,
                                          "method": "exact"}).json()
        step_keys = sorted(plan["steps"][0])
        waypoint_keys = sorted(plan["waypoints"][0])

        @settings(max_examples=60, deadline=None, database=None,
                  suppress_health_check=[HealthCheck.too_slow])
        @given(where=st.sampled_from(["step", "waypoint", "top"]),
               index=st.integers(0, 3), key=st.sampled_from(step_keys + waypoint_keys + [
                   "load_g", "method", "model_hash", "steps", "waypoints"]), value=values)
        def check(where, index, key, value):
            import copy

            bad = copy.deepcopy(plan)
            if where == "top":
                bad[key] = value
            else:
                rows = bad["steps" if where == "step" else "waypoints"]
                rows[index % len(rows)][key] = value
            import json

            reply = client.post("/runs", content=json.dumps({"plan": bad, "settle_s": 0.0}),
                                headers=AUTH | {"content-type": "application/json"})
            assert reply.status_code < 500, reply.text
            if reply.status_code == 202:
                run_id = reply.json()["id"]
                client.post(f"/runs/{run_id}/abort", headers=AUTH)
                for sp in client.get(f"/runs/{run_id}/export").json()["setpoints"]:
                    for channel in ("bend", "rot1", "rot2"):
                        assert 0.0 <= sp[f"{channel}_kpa"] <= MAX_KPA[channel]
                for fmt in ("json", "csv", "md"):
                    assert client.get(f"/runs/{run_id}/report?format={fmt}").status_code == 200
        check()
