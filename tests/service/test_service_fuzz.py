"""No input yields a 500: fuzzed JSON bodies on every route that takes one."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.service.svc import AUTH, make_client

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
                client.post("/rig/clear", headers=AUTH)
            for run in client.get("/runs").json():          # don't let a fuzzed run linger
                if run["state"] in ("running", "paused", "pending"):
                    client.post(f"/runs/{run['id']}/abort", headers=AUTH)
        check()
