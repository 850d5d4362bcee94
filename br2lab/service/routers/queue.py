"""The session queue: items in order, started one after the other (``br2lab.service.queue``)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends, Path, Request

from br2lab.service.deps import AUTH, GET, replies
from br2lab.service.queue import SessionQueue
from br2lab.service.schemas import QueueItemRequest, QueueMove, QueueStart, QueueStop

router = APIRouter(tags=["queue"])

CHANGE = replies(401, 403, 404, 409, 413, 503)
ItemId = Annotated[int, Path(ge=1, le=2**63 - 1, description="a queue item's id")]


async def get_queue(request: Request) -> SessionQueue:
    return request.app.state.queue


QueueDep = Annotated[SessionQueue, Depends(get_queue)]


@router.get("/queue", responses=GET)
def queue_status(queue: QueueDep):
    """The queue's state (stopped, running, waiting for the operator) and why, the item under
    way, the pending items in order and the ended ones, newest first."""
    return queue.status()


@router.post("/queue", status_code=201, dependencies=AUTH, responses=CHANGE)
def add_item(item: Annotated[QueueItemRequest, Body()], queue: QueueDep):
    """Add an item at the end: a run (what POST /runs takes), a calibration, a load estimate,
    or a prompt for the operator; each with its label and metadata."""
    return queue.add(item)


@router.delete("/queue/items/{item_id}", status_code=204, dependencies=AUTH, responses=CHANGE)
def remove_item(item_id: ItemId, queue: QueueDep):
    """Remove a pending item (an item under way or ended stays)."""
    queue.remove(item_id)


@router.post("/queue/items/{item_id}/move", dependencies=AUTH, responses=CHANGE)
def move_item(item_id: ItemId, body: QueueMove, queue: QueueDep):
    """Put a pending item at a place among the pending ones; their new order."""
    return queue.move(item_id, body.position)


@router.post("/queue/start", dependencies=AUTH, responses=CHANGE)
def start_queue(queue: QueueDep, body: QueueStart | None = None):
    """Start the pending items, one after the other."""
    return queue.start((body or QueueStart()).ignore_failures)


@router.post("/queue/stop", dependencies=AUTH, responses=CHANGE)
def stop_queue(queue: QueueDep, body: QueueStop | None = None):
    """Start no further item (the one under way finishes, unless ``abort``)."""
    return queue.stop((body or QueueStop()).abort)


@router.post("/queue/continue", dependencies=AUTH, responses=CHANGE)
def continue_queue(queue: QueueDep):
    """The operator has done what the prompt asked: go on."""
    return queue.proceed()
