"""Plans: what the service knows to plan with, and dry runs (``POST /plan``)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse, Response

from br2lab.physics.model import LOAD_MAX_G
from br2lab.service.deps import GET, POST, LabDep
from br2lab.service.schemas import ModelName, PlanRequest, PressurePlanOut
from br2lab.units import MAX_KPA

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
def backbone(lab: LabDep,
             bend_kpa: Annotated[float, Query(ge=0.0, le=MAX_KPA["bend"])] = 0.0,
             rot1_kpa: Annotated[float, Query(ge=0.0, le=MAX_KPA["rot1"])] = 0.0,
             rot2_kpa: Annotated[float, Query(ge=0.0, le=MAX_KPA["rot2"])] = 0.0,
             load_g: Annotated[float, Query(ge=0.0, le=LOAD_MAX_G)] = 0.0,
             model: Annotated[ModelName | None, Query()] = None) -> dict:
    """The arm's centreline at one setpoint (for drawing it): positions along the arm, base
    first, in metres, on the model in use (or ``model``)."""
    return lab.backbone({"bend": bend_kpa, "rot1": rot1_kpa, "rot2": rot2_kpa}, load_g, model)


@router.post("/plan", response_model=PressurePlanOut, responses=POST)
def plan(body: PlanRequest, lab: LabDep):
    """A dry run: the pressure plan for the waypoints, computed from the model alone.
    ``warnings`` says in words which waypoints it misses (``on_target`` per waypoint)."""
    # encoded (as PressurePlanOut) where it is computed, in a planning worker
    return Response(lab.plan_json(body.waypoints, body.load_g, body.method, body.policy,
                                  body.model, body.continuous, body.tolerance_m),
                    media_type="application/json")
