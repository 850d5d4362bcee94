"""Starting a run from a request body: one way for ``POST /runs`` (and its sessions) and for
the session queue (``queue.py``), which starts the very same bodies later, unattended."""

from __future__ import annotations

from br2lab.errors import FieldError
from br2lab.service.lab import Lab
from br2lab.service.schemas import (
    PLAN_CARRIES,
    CalibrationRequest,
    LoadEstimateRequest,
    RunRequest,
)


def check_run_request(body: RunRequest) -> None:
    """What the schema cannot say: waypoints (with their load) or a plan, never both."""
    if (body.plan is None) == (body.waypoints is None):
        raise FieldError("waypoints", "give either waypoints or a plan, not both or neither")
    if body.plan is not None:
        given = body.model_fields_set & set(PLAN_CARRIES)
        if given:
            raise FieldError(sorted(given)[0], "a plan carries its own load, method, policy, "
                                               "model and tolerance: give these with waypoints")
    elif body.load_g is None:
        raise FieldError("load_g", "is required with waypoints: the load planned for (0 for "
                                   "none)")


def start_run(lab: Lab, body: RunRequest) -> int:
    """Plan (or take the given plan) and start it; the new run's id."""
    check_run_request(body)
    if body.plan is not None:
        the_plan = lab.plan_from_dict(body.plan)
    else:
        the_plan = lab.plan(body.waypoints, body.load_g, body.method, body.policy, body.model,
                            body.continuous, body.tolerance_m)
    feedback = None if body.feedback is None else lab.feedback_spec(body.feedback.model_dump())
    return lab.start_run(the_plan, settle_s=body.settle_s, label=body.label, feedback=feedback)


def start_calibration(lab: Lab, body: CalibrationRequest) -> int:
    return lab.start_calibration(load_g=body.load_g, points=body.points,
                                 settle_s=body.settle_s, label=body.label, seed=body.seed)


def start_load_estimate(lab: Lab, body: LoadEstimateRequest) -> int:
    return lab.start_load_estimate(model=body.model, points=body.points,
                                   settle_s=body.settle_s, label=body.label, load_g=body.load_g)


STARTERS = {"run": (RunRequest, start_run), "calibration": (CalibrationRequest,
                                                            start_calibration),
            "load_estimate": (LoadEstimateRequest, start_load_estimate)}
"""A queue item's kind: the body it carries and how it starts."""
