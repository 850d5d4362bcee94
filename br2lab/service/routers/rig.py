"""The rig: health, its state, the e-stop (its own module and path) and clearing a latch."""

from __future__ import annotations

from fastapi import APIRouter

from br2lab.service.deps import AUTH, GET, LabDep, replies
from br2lab.service.estop import add_estop_route
from br2lab.service.schemas import ClearRequest, HealthOut

router = APIRouter(tags=["rig"])


@router.get("/health", response_model=HealthOut, responses=GET)
def health(lab: LabDep):
    """Alive, and what it plans with: the rig, the model in use, the limits."""
    return lab.health()


@router.get("/rig", responses=GET)
def rig(lab: LabDep) -> dict:
    """The rig's state; ``latch`` is what ``POST /rig/clear`` must name to release it;
    ``sim_arm`` what the simulated arm really is (the load it carries, its own truth or not)."""
    return lab.rig_status()


add_estop_route(router, {code: reply for code, reply in replies(403).items() if code != 422})
"""No 413 or 422: the e-stop vents whatever its body and query (a 400 is the Host check's)."""


@router.post("/rig/clear", dependencies=AUTH, responses=replies(401, 403, 409, 413, 503))
def clear(body: ClearRequest, lab: LabDep) -> dict:
    """Release the latch ``body.latch`` names (``GET /rig``'s ``latch``): the e-stop and the
    bridge's faults. 409 if what is latched now is not that (a newer e-stop or fault: look
    again); 409 too while a stopped run is still venting."""
    return lab.clear_fault(body.latch)
