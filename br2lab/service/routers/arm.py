"""The arm: what it is (``GET /arm``) and where the model puts its tip (``POST /tips``)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from br2lab.service.deps import GET, POST, LabDep
from br2lab.service.lab import arm_description
from br2lab.service.schemas import ArmOut, ModelName, TipsOut, TipsRequest

router = APIRouter(tags=["arm"])


@router.get("/arm", response_model=ArmOut, responses=GET)
def arm(lab: LabDep, model: Annotated[ModelName | None, Query()] = None):
    """The arm of the model in use (or of ``model``, a model file of the data folder: what its
    plans and drawings name): its segments, its channels (name, kind, segment, limit) in the
    order of every pressure vector, its exclusive groups and its lattice. Clients name
    pressures ``{channel: kPa}`` by these channels; the rig's are those of the model in use."""
    return lab.arm() if model is None else arm_description(lab.model(model).arm)


@router.post("/tips", response_model=TipsOut, responses=POST)
def tips(body: TipsRequest, lab: LabDep):
    """The model's tips at setpoints, batched (forward kinematics for experiment scripts; no
    token: nothing moves). 422 naming the setpoint and the channel for an unknown channel, a
    pressure past its limit, or two channels of an exclusive group at once."""
    return lab.tips(body.pressures_kpa, body.load_g, body.model)
