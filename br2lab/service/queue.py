"""The session queue: runs, calibrations, load estimates and operator prompts, one after the
other, unattended ("Table II at all five loads" is one queued session).

Items are kept in the run store (its ``queue`` table), so the list survives a restart; the
queue's own state (``running`` or ``stopped``, and why) does not: after a restart it is
stopped, and an item that was under way has failed (``RunStore``), so nothing moves the arm by
itself after a restart. One thread (``br2lab-queue``) starts the next item when the last one
has ended, through the very code ``POST /runs``, ``/calibrations`` and ``/load-estimates`` use
(``starts.py``), so an item is refused or runs exactly as the same request would.

* A run that does not end ``done`` fails its item; the queue stops, unless started with
  ``ignore_failures`` (then it goes on with the next item).
* An e-stop stops the queue whatever ``ignore_failures`` says: its run ends ``estopped``, and a
  latched fault stops a queue between items or waiting at a prompt.
* Another run holding the rig (started by hand) makes the queue wait; it never fails an item.
* A prompt waits for the operator (``POST /queue/continue``).
"""

from __future__ import annotations

import json
import logging
import threading
from typing import Any

from pydantic import BaseModel

from br2lab.errors import FieldError
from br2lab.runs.executor import RigBusy
from br2lab.runs.store import StoreFault
from br2lab.service.lab import Lab, RigUnavailable
from br2lab.service.planning import PlanningUnavailable
from br2lab.service.starts import STARTERS, check_run_request

log = logging.getLogger("br2lab.service.queue")

MAX_PENDING = 200
"""Pending items at most: a session of a day or two."""
MAX_ITEM_BYTES = 256 * 1024
"""An item's request as JSON at most (a plan of ~90 waypoints): the store keeps every item, and
a long plan is better queued as its waypoints, planned when the item starts."""
HISTORY = 100
"""Ended items ``GET /queue`` lists, newest first."""
TICK_S = 0.1
"""How often the queue's thread looks at its item (a run's end is seen within this)."""


class QueueRefused(RuntimeError):
    """A queue action that cannot be taken now (409), with why."""


class SessionQueue:
    """The queue of one service; ``close`` stops its thread (items stay in the store)."""

    def __init__(self, lab: Lab):
        self.lab = lab
        self.store = lab.store
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._closed = False
        self.state = "stopped"
        self.reason = "not started"
        self.ignore_failures = False
        self.current: int | None = None
        self._thread = threading.Thread(target=self._loop, name="br2lab-queue", daemon=True)
        self._thread.start()

    # -- what the routes call ------------------------------------------------------------------

    def add(self, item: BaseModel) -> dict[str, Any]:
        """A new pending item at the end (checked now as its route would check it)."""
        if item.kind == "run":
            try:
                check_run_request(item.request)
            except FieldError as exc:
                raise FieldError(f"request.{exc.field}", exc.message) from None
        if len(self.store.queue_items(("pending",), limit=MAX_PENDING + 1)) >= MAX_PENDING:
            raise QueueRefused(f"the queue holds {MAX_PENDING} pending items, its limit: "
                               "remove some, or let it run")
        request = ({"text": item.text} if item.kind == "prompt" else
                   item.request.model_dump(mode="json", exclude_unset=True))
        size = len(json.dumps(request))
        if size > MAX_ITEM_BYTES:
            raise FieldError("request", f"is {size} bytes as JSON, over the queue's "
                                        f"{MAX_ITEM_BYTES} an item: queue the waypoints (planned "
                                        "when the item starts) rather than a long plan")
        added = self.store.queue_add(kind=item.kind, request=request, label=item.label,
                                     meta=item.meta)
        self._wake.set()
        return added

    def remove(self, item_id: int) -> None:
        with self._lock:
            try:
                self.store.queue_remove(item_id)
            except ValueError as exc:
                raise QueueRefused(str(exc)) from None

    def move(self, item_id: int, position: int) -> list[dict[str, Any]]:
        with self._lock:
            try:
                return self.store.queue_move(item_id, position)
            except ValueError as exc:
                raise QueueRefused(str(exc)) from None

    def start(self, ignore_failures: bool = False) -> dict[str, Any]:
        with self._lock:
            if self.state == "running":
                raise QueueRefused("the queue is running already")
            if self.lab.estop_reason is not None:
                raise QueueRefused(f"an e-stop is latched ({self.lab.estop_reason}): clear it "
                                   "first (POST /rig/clear)")
            if self.current is None and not self.store.queue_items(("pending",), limit=1):
                raise QueueRefused("nothing is pending: add items first (POST /queue)")
            self.state, self.reason, self.ignore_failures = "running", "", ignore_failures
        self._wake.set()
        return self.status()

    def stop(self, abort: bool = False, reason: str = "stopped by the operator") -> dict:
        """Start no further item; with ``abort`` end the item's run now. A prompt being
        waited on goes back to pending."""
        with self._lock:
            self._halt(reason)
            item = self.store.queue_item(self.current) if self.current is not None else None
            if item is not None and item["state"] == "waiting":
                self.store.queue_set(item["id"], "pending")
                self.current = None
            elif item is not None and abort and item["run_id"] is not None:
                try:
                    self.lab.control(item["run_id"], "abort")
                except RigBusy:
                    pass                   # it has ended meanwhile: the loop records it
        self._wake.set()
        return self.status()

    def proceed(self) -> dict[str, Any]:
        """The operator did what the prompt asked: the queue goes on."""
        with self._lock:
            item = self.store.queue_item(self.current) if self.current is not None else None
            if item is None or item["state"] != "waiting":
                raise QueueRefused("the queue is not waiting for the operator")
            self.store.queue_set(item["id"], "done", reason="the operator went on")
            self.current = None
        self._wake.set()
        return self.status()

    def status(self) -> dict[str, Any]:
        with self._lock:
            current = None if self.current is None else next(
                (i for i in self.store.queue_items(("running", "waiting"), limit=10)
                 if i["id"] == self.current), None)
            state, reason, ignore = self.state, self.reason, self.ignore_failures
        return {"state": "waiting" if current and current["state"] == "waiting" and
                state == "running" else state,
                "reason": reason, "ignore_failures": ignore, "current": current,
                "pending": self.store.queue_items(("pending",), limit=MAX_PENDING),
                "history": self.store.queue_items(("done", "failed"), limit=HISTORY)}

    def close(self) -> None:
        self._closed = True
        self._wake.set()
        self._thread.join(timeout=5)

    # -- the thread ----------------------------------------------------------------------------

    def _halt(self, reason: str) -> None:
        if self.state == "running":
            log.info("queue stopped: %s", reason)
        self.state, self.reason = "stopped", reason

    def _loop(self) -> None:
        while not self._closed:
            self._wake.wait(TICK_S)
            self._wake.clear()
            try:
                with self._lock:
                    self._step()
            except StoreFault as exc:         # a full disk: try again next tick, moving nothing
                log.warning("queue: %s", exc)
            except Exception as exc:          # never a dead thread holding a queue "running"
                log.exception("queue step")
                with self._lock:
                    self._halt(f"the queue met an error: {exc}")

    def _step(self) -> None:
        if self.current is not None:
            item = self.store.queue_item(self.current)
            if item["state"] == "waiting":
                if self.lab.estop_reason is not None and self.state == "running":
                    self._halt(f"e-stop: {self.lab.estop_reason}")
                return
            if item["state"] == "running" and not self._ended(item):
                return
            self.current = None
        if self.state != "running":
            return
        if self.lab.estop_reason is not None:
            self._halt(f"e-stop: {self.lab.estop_reason}")
            return
        pending = self.store.queue_items(("pending",), limit=1)
        if not pending:
            self._halt("done: every item has ended")
            return
        item = self.store.queue_item(pending[0]["id"])      # whole: a listed plan has no steps
        if item["kind"] == "prompt":
            self.store.queue_set(item["id"], "waiting")
            self.current = item["id"]
            return
        model, start = STARTERS[item["kind"]]
        request = dict(item["request"])
        if not request.get("label") and item["label"]:
            request["label"] = item["label"]
        try:
            run_id = start(self.lab, model.model_validate(request))
        except RigBusy as exc:
            if self.lab.estop_reason is not None:
                self._halt(f"e-stop: {self.lab.estop_reason}")
            elif "latched" in str(exc) or "faulted" in str(exc):
                self._halt(f"the rig refused item {item['id']}: {exc}")
            return                             # another run holds the rig: wait for it
        except (RigUnavailable, PlanningUnavailable) as exc:
            self._halt(f"item {item['id']} cannot start now: {exc}")
            return
        except (FieldError, ValueError, LookupError) as exc:
            message = f"{exc.field}: {exc.message}" if isinstance(exc, FieldError) else str(exc)
            self._failed(item, f"it could not start: {message}")
            return
        self.store.queue_set(item["id"], "running", run_id=run_id)
        self.current = item["id"]

    def _ended(self, item: dict) -> bool:
        """Whether the item's run has ended; if so its outcome is the item's."""
        run = self.lab.get_run(item["run_id"])
        if not self.lab.run_ended(item["run_id"]):
            return False
        if run["state"] == "done":
            self.store.queue_set(item["id"], "done")
        else:
            self._failed(item, f"run {run['id']} ended {run['state']}"
                               + (f": {run['reason']}" if run.get("reason") else ""))
            if run["state"] == "estopped":
                self._halt(f"e-stop ended run {run['id']}")
        return True

    def _failed(self, item: dict, reason: str) -> None:
        self.store.queue_set(item["id"], "failed", reason=reason)
        if not self.ignore_failures:
            self._halt(f"item {item['id']} failed: {reason}")
