"""Plans: what the service knows to plan with, and dry runs (``POST /plan``)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, Response

from br2lab.errors import FieldError
from br2lab.physics.arm import ALIAS_SUFFIX
from br2lab.physics.model import LOAD_MAX_G
from br2lab.service.deps import CHANNELS_IN_QUERY, GET, POST, LabDep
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


@router.get("/backbone", responses=GET, openapi_extra={CHANNELS_IN_QUERY: True})
def backbone(request: Request, lab: LabDep,
             load_g: Annotated[float, Query(ge=0.0, le=LOAD_MAX_G)] = 0.0,
             model: Annotated[ModelName | None, Query()] = None) -> dict:
    """The arm's centreline at one setpoint (for drawing it): positions along the arm, base
    first, in metres, on the model in use (or ``model``). The setpoint is given as
    ``<channel>_kpa`` query parameters, one per channel of the arm (``GET /arm``; a channel
    not given is vented), each within its limit and its exclusive group."""
    kpa = {}
    for key, value in request.query_params.multi_items():
        if key in ("load_g", "model"):
            continue
        if not key.endswith(ALIAS_SUFFIX):
            raise FieldError(key, "is not a parameter (give load_g, model and <channel>_kpa "
                                  "for the channels of GET /arm)")
        try:
            kpa[key.removesuffix(ALIAS_SUFFIX)] = float(value)
        except ValueError:
            raise FieldError(key, f"= {value!r} must be a number of kPa") from None
    return lab.backbone(kpa, load_g, model)


@router.post("/plan", response_model=PressurePlanOut, responses=POST)
def plan(body: PlanRequest, lab: LabDep):
    """A dry run: the pressure plan for the waypoints, computed from the model alone.
    ``warnings`` says in words which waypoints it misses (``on_target`` per waypoint)."""
    # encoded (as PressurePlanOut) where it is computed, in a planning worker
    return Response(lab.plan_json(body.waypoints, body.load_g, body.method, body.policy,
                                  body.model, body.continuous, body.tolerance_m),
                    media_type="application/json")
