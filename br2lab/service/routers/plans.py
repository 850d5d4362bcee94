"""Plans: what the service knows to plan with, and dry runs (``POST /plan``)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, Response

from br2lab.errors import FieldError
from br2lab.physics.arm import ALIAS_SUFFIX, Arm, ModelInputError
from br2lab.physics.model import LOAD_MAX_G
from br2lab.service.deps import GET, POST, LabDep, takes_pressures
from br2lab.service.schemas import ModelName, PlanRequest, PressurePlanOut

router = APIRouter(tags=["plans"])


@router.get("/policies", responses=GET)
def policies(lab: LabDep) -> list[dict]:
    """The shipped policies with their cards; ``default`` marks the one plans use unnamed."""
    return lab.policy_cards()


@router.get("/workspace", responses=GET)
def workspace(lab: LabDep, load_g: Annotated[float, Query(ge=0.0, le=LOAD_MAX_G)] = 0.0,
              model: Annotated[ModelName | None, Query()] = None):
    """The lattice tips of both halves at a load (for plotting), in metres."""
    return JSONResponse(lab.workspace(load_g, model))   # encoded here, not on the event loop


@router.get("/backbone", responses=GET)
@takes_pressures
def backbone(request: Request, lab: LabDep,
             load_g: Annotated[float, Query(ge=0.0, le=LOAD_MAX_G)] = 0.0,
             model: Annotated[ModelName | None, Query()] = None) -> dict:
    """The arm's centreline at one setpoint (for drawing it): positions along the arm, base
    first, in metres, on the model in use (or ``model``). The setpoint is a ``<channel>_kpa``
    query field per channel of the model's arm (``GET /arm``; the BR²'s ``bend_kpa``,
    ``rot1_kpa``, ``rot2_kpa``), each from 0 to the channel's limit, one exclusive group's
    channels one at a time; a channel not given is vented."""
    arm = lab.model(model).arm
    return lab.backbone(_query_pressures(request, arm), load_g, model)


def _query_pressures(request: Request, arm: Arm) -> dict[str, float]:
    """The ``<channel>_kpa`` query fields as {channel: kPa}, every channel (0: not given),
    checked by the arm (``Arm.check_pressures``); a FieldError names the field."""
    fields = {f"{c}{ALIAS_SUFFIX}": c for c in arm.channel_names}
    kpa = dict.fromkeys(arm.channel_names, 0.0)
    for key, text in request.query_params.multi_items():
        if not key.endswith(ALIAS_SUFFIX):
            continue
        if key not in fields:
            raise FieldError(key, f"not a channel of arm {arm.name} (its fields: "
                                  f"{', '.join(fields)})")
        try:
            kpa[fields[key]] = float(text)
        except ValueError:
            raise FieldError(key, f"must be a number of kPa, got {text[:40]!r}") from None
    try:
        arm.check_pressures(arm.vector(kpa))
    except ModelInputError as exc:            # the message names the channels' fields
        words = str(exc).split(":")[0].split()
        raise FieldError(next((f for f in reversed(fields) if f in words), "pressures"),
                         str(exc)) from None
    return kpa


@router.post("/plan", response_model=PressurePlanOut, responses=POST)
def plan(body: PlanRequest, lab: LabDep):
    """A dry run: the pressure plan for the waypoints, computed from the model alone.
    ``warnings`` says in words which waypoints it misses (``on_target`` per waypoint)."""
    # encoded (as PressurePlanOut) where it is computed, in a planning worker
    return Response(lab.plan_json(body.waypoints, body.load_g, body.method, body.policy,
                                  body.model, body.continuous, body.tolerance_m),
                    media_type="application/json")
