"""The service's core: one ``Lab`` per process holds the planning, the run store, the rig's drivers
and the executor, and does what the routes ask. Routes stay thin; everything here is plain Python
that tests can drive without HTTP.

The rig is connected at start; if the bridge cannot be reached the service still starts (plans
need no hardware) and reports the rig as disconnected until a run or ``GET /rig`` reconnects.

The e-stop and its latch (``estop``, ``clear_fault``): the e-stop runs on a thread of its own
(``estop_start``, ``estop_soon``), vents first and takes no lock to do it, and only then records
why (a request's body is read after the vent: ``estop_begin``, ``estop_record``); the latch it
sets holds until a clear names it (the ``latch`` of ``GET /rig``, which changes with every
e-stop and bridge fault), and e-stop and clear are serialised by ``_latch_lock`` so a clear
racing an e-stop can never release the newer latch.
"""

from __future__ import annotations

import asyncio
import hashlib
import itertools
import logging
import threading
import time
from collections.abc import Awaitable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from br2lab.control.calibration import Calibration, FitRun
from br2lab.control.controllers import OpenLoop
from br2lab.control.feedback import Feedback, FeedbackSpec
from br2lab.control.load import LoadEstimate
from br2lab.control.planner import DEFAULT_TOLERANCE_M, PlanError, PressurePlan
from br2lab.control.policy import (
    DEFAULT_POLICY,
    PolicyMismatchError,
    QPolicy,
    UnknownPolicyError,
    check_policy_name,
    list_policies,
    load_policy,
    policy_dir,
)
from br2lab.errors import FieldError
from br2lab.physics.model import LOAD_MAX_G, ModelInputError
from br2lab.physics.modelfile import (
    ModelFile,
    ModelFileError,
    Shelf,
    check_name,
    list_models,
    load_model,
    same_name,
    save_model,
)
from br2lab.physics.workspace import Lattice
from br2lab.rig.digitizer import SimDigitizer
from br2lab.rig.regulator import RigError
from br2lab.rig.rigfile import load_rig
from br2lab.rig.safety import ChannelLimits, LimitError
from br2lab.runs.executor import Executor, RigBusy
from br2lab.runs.report import compare_reports
from br2lab.runs.store import END_STATES, LIVE_STATES, RunStore, StoreFault
from br2lab.service.estop import PENDING_REASON, EStopLine, clean_reason
from br2lab.service.planning import Planning
from br2lab.service.reading import Reading
from br2lab.service.settings import Settings

log = logging.getLogger("br2lab.service")


class RigUnavailable(RuntimeError):
    """The bridge cannot be reached (HTTP 503)."""


class ModelNotFound(KeyError):
    """No model of that name (HTTP 404)."""


class LatchChanged(RigBusy):
    """A clear named another latch than the one held now (HTTP 409)."""


class ImplausibleReading(FieldError):
    """A typed reading far from the predicted tip or at the base (HTTP 422 at ``tip``, of type
    ``implausible_reading``): recorded only if the request confirms it."""


UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""The units a reading may be typed in (``SampleRequest.unit``)."""
READING_BASE_RADIUS_M = 0.05
"""No tip comes this near the base: the nominal arm's is never within 26 cm of it, and a
plausible arm's bends less than 270° (``Arm.check_plausible``). A reading here is an empty form, or
centimetres typed as metres' hundredths."""


@dataclass(frozen=True)
class Latch:
    """The service's e-stop latch: which e-stop, why, from where, when."""

    id: int
    reason: str
    by: str
    t_wall: float


@dataclass
class EStopUnderWay:
    """An e-stop between its two halves: latched and vented, not yet recorded."""

    latch: Latch
    clears: int                      # clears done when it began: one since raced it
    regulator: Any                   # the driver it vented (a reconnect may replace it)
    executor: Executor | None        # the executor told of it
    sent: bool = False               # the driver's e-stop went out in the first half
    vented: bool = False             # and the bridge confirmed it
    error: str | None = None


def latch_key(latch: Latch | None, faults) -> str | None:
    """What a clear must name: changes with every e-stop and every latched bridge fault."""
    parts = ([f"estop:{latch.id}"] if latch else []) + [
        f"{f.code}@{f.t_bridge_s:.6f}" for f in faults]
    return hashlib.sha256(";".join(parts).encode()).hexdigest()[:12] if parts else None


def _unit_slip(tip, unit: str) -> str:
    """A reading out of any arm's reach in words: the unit that would put it within a metre
    of the base, the largest such (mm typed into a cm form reads 3 m: "typed in mm?")."""
    from_base = float(np.linalg.norm(np.asarray(tip, dtype=float)))
    fits = [u for u in sorted(UNITS_M, key=UNITS_M.get, reverse=True)
            if u != unit and READING_BASE_RADIUS_M <= from_base * UNITS_M[u] <= 1.0]
    if not fits:
        return "wrong unit?"
    return (f"wrong unit: typed in {fits[0]} with the unit {unit}? in {fits[0]} it is "
            f"{from_base * UNITS_M[fits[0]]:.2f} m from the base")


class Lab:
    def __init__(self, settings: Settings, store: RunStore | None = None):
        """``store``: the run store, opened already (``br2lab serve`` opens it before the app
        starts, so that a damaged one is refused with its name); else it is opened here."""
        self.settings = settings
        self.model_file = load_model(settings.model, arm=settings.arm,
                                     directories=self.model_dirs())
        """The model in use: the planner, the policy loader and the simulated arm all get it."""
        self.rig = load_rig(settings.rig_path, arm=self.model_file.arm)
        """The rig file, read for the model's arm (its channels, limits, exclusive groups)."""
        self.rig.check_arm(self.model_file.arm)
        self.policy_names = tuple(card["name"] for card in list_policies())
        """The policies a request may name (never a path)."""
        if settings.policy is not None and settings.policy not in self.policy_names:
            raise ValueError(f"policy: unknown policy {settings.policy!r}; known: "
                             f"{', '.join(self.policy_names) or '(none)'}")
        self.store = store or RunStore(settings.db_path(), synchronous=settings.synchronous)
        self.reading = Reading(self.store, settings.limits.reading if settings.plan_workers
                               else 0)
        """Exports and reports, made in worker processes under ``br2lab serve`` (those that
        plan, ``plan_workers``, say that it is one) from the store read only."""
        self.shelf = Shelf()
        """The model files of the model folders, each read once (until it changes): those
        there at start here, before anything is served, and from then on by a reading worker
        (whatever is dropped into a folder is opened and parsed there, not beside the
        e-stop; ``GET /models`` takes a reading slot, so as many read at once as there are
        reading workers)."""
        self.models()
        self.shelf.read = self.reading.read_model_files
        self.settle_s = self.rig.run.settle_s
        self.regulator = None
        self.digitizer = None
        self.bridge_info = None
        self.digitizer_info = None
        self.executor: Executor | None = None
        self.connect_error: str | None = None
        folders = {str(p): label for p, label in (
            *((p, "<models>") for d in settings.model_dirs()[1:] for p in (d, d.resolve())),
            (policy_dir().resolve(), "<policies>"), (settings.folder().resolve(), "<data>"),
            (Path(__file__).resolve().parents[2], "<br2lab>"), (Path.home(), "~"))}
        self._folders = dict(sorted(folders.items(), key=lambda kv: -len(kv[0])))
        """What ``public`` hides, the longest first (a folder inside another)."""
        self._latch: Latch | None = None
        """The service's own e-stop latch: set by ``estop``, released only by a
        ``clear_fault`` that names it, whatever happens to the bridge link in between."""
        self._latch_ids = itertools.count(1)
        self._latch_lock = threading.Lock()
        self._clears = 0                     # clears done: an e-stop sees one that raced it
        self._under_way: set[int] = set()
        """E-stops begun and not yet recorded (a clear meanwhile is a 409)."""
        self._estop_thread = ThreadPoolExecutor(1, thread_name_prefix="br2lab-estop")
        self.estop_line = EStopLine.for_rig(self.rig)
        """The e-stop's own socket to a ZeroMQ bridge (``POST /estop`` sends on it first)."""
        self._connect_lock = threading.Lock()
        self._start_lock = threading.Lock()
        self._feedback_policies: dict[tuple[str, str], QPolicy] = {}
        """Policies a policy-feedback run drives, by (model hash, name): loaded once, here."""
        self._fitting: set[str] = set()
        self._fitting_lock = threading.Lock()
        """Names of the models being fitted now (a second fit of one is a 409)."""
        self._reading_lock = threading.Lock()
        """Typed readings one at a time: checked against the step awaited, then recorded."""
        self.planning = Planning(model=self.model_file, policy=settings.policy,
                                 force_policy=settings.force_policy,
                                 workers=settings.plan_workers, directories=self.model_dirs())
        """Plans, adopted plans and workspaces (in worker processes under ``br2lab serve``),
        on the model file loaded here (the workers do not read it again)."""
        self.try_connect()

    # -- the rig -----------------------------------------------------------------------------

    def try_connect(self) -> bool:
        """Connect regulator and digitizer if not yet connected; remember the error if not."""
        with self._connect_lock:
            if self.executor is not None and (self.executor.busy
                                              or getattr(self.regulator, "lost", None) is None):
                return True
            self._close_drivers()
            try:
                self.regulator = self.rig.make_regulator()
                self.bridge_info = self.regulator.connect()
                self.digitizer = self.rig.make_digitizer(self.regulator, self.model_file.model)
                self.digitizer_info = self.digitizer.connect() if self.digitizer else None
            except Exception as exc:  # noqa: BLE001 - reported to the operator, retried later
                self.connect_error = f"{type(exc).__name__}: {exc}"
                log.warning("rig %s not connected: %s", self.rig.name, self.connect_error)
                self._close_drivers()
                return False
            self.connect_error = None
            manual = self.digitizer_info is not None and self.digitizer_info.kind == "manual"
            executor = Executor(self.regulator, None if manual else self.digitizer,
                                self.store, settle_s=self.settle_s,
                                samples_per_step=self.rig.run.samples_per_step,
                                sample_rate_hz=self.rig.run.sample_rate_hz, manual=manual,
                                suspenders=self.rig.suspenders)
            with self._latch_lock:     # an e-stop latches either this executor or the old one
                self.executor = executor
                if self._latch is not None:   # the latch outlives a lost or restarted bridge
                    executor.estop(self._latch.reason)
                    try:
                        self.regulator.estop(self._latch.reason)
                    except Exception as exc:  # noqa: BLE001 - reported by the next status
                        log.warning("could not re-latch the e-stop on the bridge: %s", exc)
            return True

    def _close_drivers(self) -> None:
        for device in (self.digitizer, self.regulator):
            if device is not None:
                try:
                    device.close()
                except Exception as exc:  # noqa: BLE001 - closing a lost device
                    log.debug("closing %s: %s", type(device).__name__, exc)
        self.regulator = self.digitizer = self.executor = None

    def require_rig(self) -> Executor:
        if not self.try_connect():          # reconnects a lost bridge; cheap when connected
            raise RigUnavailable(f"the rig '{self.rig.name}' is not connected: "
                                 f"{self.public(self.connect_error or '')}")
        return self.executor

    def rig_status(self) -> dict[str, Any]:
        out = self._rig_status()
        if out["error"]:
            out["error"] = self.public(out["error"])
        return out

    def _rig_status(self) -> dict[str, Any]:
        latch = self._latch
        out: dict[str, Any] = {"rig": self.rig.name, "transport": self.rig.transport.kind,
                               "connected": False, "error": self.connect_error,
                               "executor": None, "settle_s": self.settle_s,
                               "estop": latch.reason if latch else None,
                               "latch": latch_key(latch, ())}
        if not self.try_connect():
            out["error"] = self.connect_error
            return out
        out["executor"] = self.executor.snapshot()
        try:
            s = self.regulator.status()
        except Exception as exc:  # noqa: BLE001 - a lost bridge is a status, not a crash
            out["error"] = f"{type(exc).__name__}: {exc}"
            return out
        out.update({
            "latch": latch_key(latch, s.faults),
            "connected": True, "error": None, "state": s.state, "armed": s.armed,
            "vented": all(abs(v) < 1e-9 for v in s.applied_kpa.values()),
            "applied_kpa": s.applied_kpa, "measured_kpa": s.measured_kpa,
            "faults": [f.__dict__ for f in s.faults], "heartbeat_age_s": s.heartbeat_age_s,
            "bridge": self.bridge_info.__dict__ if self.bridge_info else None,
            "digitizer": self.digitizer_info.__dict__ if self.digitizer_info else None,
            "sim_arm": self._sim_arm(),
        })
        return out

    def _sim_arm(self) -> dict[str, Any] | None:
        """What the simulated arm really is: the load it carries (pinned or not) and whether it
        is the model in use or an arm of its own (the rig file's [arm])."""
        if not isinstance(self.digitizer, SimDigitizer):
            return None
        return {"true_load_g": self.digitizer.true_load_g,
                "load_pinned": self.digitizer.pinned_load_g is not None,
                "model_hash": self.digitizer.model.hash(),
                "is_model_in_use": self.digitizer.model.hash() == self.model_file.hash}

    @property
    def estop_reason(self) -> str | None:
        return self._latch.reason if self._latch else None

    def estop(self, reason: str, by: str = "local") -> dict[str, Any]:
        """Latch, vent and stop the run, bypassing the run lock and any queue: both halves of
        an e-stop whose reason is known (``estop_begin``, then ``estop_record``).

        The latch is the service's own and holds even when the bridge cannot be reached (then
        the bridge vents by itself once the host falls silent, and is latched again on
        reconnect). ``vented`` says whether the bridge confirmed venting.
        """
        reason = clean_reason(reason)
        return self.estop_record(self.estop_begin(by, reason), reason)

    def estop_start(self, by: str) -> Future[EStopUnderWay]:
        """An e-stop from a request whose head has come, begun at once from the event loop's
        thread: on a ZeroMQ rig the bridge sent ``estop`` on the e-stop's own socket
        (``EStopLine``) here and now, then the first half (``estop_begin``) handed to the
        e-stop's own thread, never behind the request pool or a lock."""
        vented = self.estop_line is not None and self.estop_line.fire()
        return self._estop_thread.submit(self.estop_begin, by, None, vented=vented)

    async def estop_soon(self, reason_soon: Awaitable[tuple[str, str | None]],
                         begun: Future[EStopUnderWay]) -> dict[str, Any]:
        """The rest of an e-stop ``estop_start`` began: ``reason_soon`` (reading the request's
        body: (reason, note)) awaited, then its second half on the e-stop's thread once the
        reason is known, or with the reason in words if reading it failed."""
        reason, note = "unreadable e-stop body: the request ended before it was read", None
        try:
            reason, note = await reason_soon
        finally:                                  # the second half whatever became of the read
            recorded = self._estop_thread.submit(
                lambda: self.estop_record(begun.result(), clean_reason(reason), note))
        return await asyncio.wrap_future(recorded)

    def estop_begin(self, by: str, reason: str | None = None, *,
                    vented: bool = False) -> EStopUnderWay:
        """The first half of an e-stop, which does not wait for its reason: the latch (no new
        run from here on), the live run told (it sends nothing more and, whatever raises in
        it now, the vent's refusals included, ends ``estopped``), then the vent (no lock
        taken: the driver's e-stop has a channel of its own) unless ``vented`` already."""
        latch = Latch(next(self._latch_ids), reason or PENDING_REASON, by, time.time())
        under_way = EStopUnderWay(latch, self._clears, self.regulator, self.executor)
        self._under_way.add(latch.id)            # a clear waits for its record (409)
        self._latch = latch
        if under_way.executor is not None:
            under_way.executor.estop_begin(latch.reason)
        if not vented:
            under_way.sent = True
            under_way.vented, under_way.error = self._vent_and_latch_bridge(
                under_way.regulator, latch.reason)
        return under_way

    def estop_record(self, under_way: EStopUnderWay, reason: str,
                     note: str | None = None) -> dict[str, Any]:
        """The second half: the bridge told the reason (when the vent went without it), then,
        serialised with clears, the latch again should a clear have raced the vent, the fault
        event in the store, and only then the run woken (so the run's stream and export hold
        the e-stop that ended it)."""
        latch = replace(under_way.latch, reason=reason)
        vented, error = under_way.vented, under_way.error
        if reason != under_way.latch.reason or not under_way.sent:
            told, error = self._vent_and_latch_bridge(under_way.regulator, reason)
            vented = vented or told
        with self._latch_lock:
            try:
                if self._latch is None or self._latch.id <= latch.id:
                    self._latch = latch             # its reason; or a clear released it
                if self._clears != under_way.clears or self.regulator is not \
                        under_way.regulator:
                    # a clear or a reconnect came between: latch the bridge of now
                    vented, error = self._vent_and_latch_bridge(self.regulator, reason)
                try:                  # kept by the store if it cannot write now
                    self.store.record_event(None, "fault", {
                        "fault": "estop", "estop_id": latch.id, "reason": reason,
                        "by": latch.by, "vented": vented, "error": None if vented else error,
                        **({"note": note} if note else {})}, keep=True)
                except Exception as exc:  # noqa: BLE001 - a damaged store must not stop it
                    log.error("e-stop %d not stored: %s", latch.id, exc)
            finally:
                self._under_way.discard(latch.id)
                for executor in {under_way.executor, self.executor} - {None}:
                    executor.estop(reason)
        log.warning("e-stop %d from %s: %r (vented: %s%s)", latch.id, latch.by, reason, vented,
                    f", {error}" if error and not vented else "")  # %r: no forged log lines
        return {"latched": True, "vented": vented, "error": None if vented else error,
                "estop_id": latch.id, "note": note}

    def _vent_and_latch_bridge(self, regulator, reason: str) -> tuple[bool, str | None]:
        try:
            if regulator is None:          # not connected: a fresh driver needs no session
                regulator = self.rig.make_regulator()
                try:
                    regulator.estop(reason)
                finally:
                    regulator.close()
            else:
                regulator.estop(reason)
            return True, None
        except Exception as exc:  # noqa: BLE001 - the bridge vents itself when the host is silent
            return False, self.public(f"{type(exc).__name__}: {exc}")

    def clear_fault(self, latch: str | None) -> dict[str, Any]:
        """Release the latch named ``latch`` (``GET /rig``'s): the service's e-stop, the
        executor's and the bridge's faults. LatchChanged (409) when another is latched now."""
        executor = self.require_rig()
        regulator = executor.regulator           # the one this executor drives
        with self._latch_lock:
            held = self._latch
            if self._under_way:
                raise LatchChanged("latch: an e-stop is being made now; read GET /rig again "
                                   "once it has answered")
            try:
                faults = regulator.status().faults
            except RigError as exc:
                raise RigUnavailable(f"the rig '{self.rig.name}' did not answer: {exc}") \
                    from None
            now = latch_key(held, faults)
            if latch != now:
                what = [f"e-stop {held.id} ({held.reason!r}, from {held.by})"] if held else []
                what += [f"bridge fault {f.code} ({f.message})" for f in faults]
                raise LatchChanged(
                    f"latch: {latch!r} is not what is latched now ({now!r}: "
                    f"{'; '.join(what) or 'nothing'}); read GET /rig, make sure the arm is "
                    "safe, and clear the latch it shows")
            executor.clear_fault()          # RigBusy while a run is still stopping
            try:
                regulator.clear_fault()
            except RigError as exc:          # still latched here: a retry can clear it
                raise RigUnavailable(f"the bridge did not clear: {exc}") from None
            self._clears += 1
            if self._latch is held:         # not a newer e-stop that came while we cleared
                self._latch = None
            try:                            # released all the same: kept if the disk is full
                self.store.record_event(None, "info", {"cleared": now}, keep=True)
            except StoreFault as exc:       # a damaged store: the clear stands, logged
                log.error("clear of %s not stored: %s", now, exc)
        return self.rig_status()

    def public(self, text: str) -> str:
        """``text`` without the server's folders (error messages go to any client)."""
        for folder, label in self._folders.items():
            text = text.replace(folder, label)
        return text

    # -- models ----------------------------------------------------------------------------

    def model_dirs(self) -> list[Path]:
        return self.settings.model_dirs()

    def models(self) -> list[ModelFile]:
        return list_models(self.model_dirs(), shelf=self.shelf)

    def model(self, name: str | None = None) -> ModelFile:
        """A model by name (never a path); the model in use for None."""
        if name is None:
            return self.model_file
        try:
            check_name(name, "model")
            return load_model(name, directories=self.model_dirs(), shelf=self.shelf)
        except ModelFileError as exc:
            raise PlanError("model", self.public(str(exc).removeprefix("model "))) from None

    def _model_name(self, name: str | None) -> str | None:
        """None for the model in use (the planners' default), else a checked model name."""
        if name is None or name == self.model_file.name:
            return None
        return self.model(name).name

    def model_for_hash(self, model_hash: str) -> ModelFile:
        """The model a plan was made on (the model in use, or a known one)."""
        if model_hash == self.model_file.hash:
            return self.model_file
        for mf in self.models():
            if mf.hash == model_hash:
                return mf
        raise PlanError("plan", f"was made on rod model {model_hash}, which this service does "
                                "not have: plan it again")

    def feedback_policy(self, model_file: ModelFile, name: str | None) -> QPolicy:
        """The Q-network a policy-feedback run drives, loaded in this process once (its tip
        table comes from the planning workers, where the plan's was made)."""
        name = name or self.settings.policy or DEFAULT_POLICY
        key = (model_file.hash, name)
        with self._connect_lock:
            policy = self._feedback_policies.get(key)
            if policy is None:
                try:
                    policy = load_policy(name, model=model_file.model,
                                         lattice=Lattice.from_arm(model_file.model.arm),
                                         force=self.settings.force_policy,
                                         uncertainty=model_file.uncertainty)
                except (UnknownPolicyError, PolicyMismatchError) as exc:
                    raise PlanError("policy", str(exc)) from exc
                self._feedback_policies = {key: policy}
            return policy

    # -- plans and runs ----------------------------------------------------------------------

    def _known_policy(self, policy, field: str = "policy") -> None:
        """PlanError unless ``policy`` is None or a name of this service's policy folder (the
        list made at start: never a path, never a look at the disk). A path gets the same
        words whether it exists or not, and is not repeated."""
        if policy is None:
            return
        try:
            check_policy_name(policy)
        except UnknownPolicyError as exc:
            raise PlanError(field, f"{exc}; this service knows "
                                   f"{', '.join(self.policy_names) or '(none)'}") from None
        if policy not in self.policy_names:
            raise PlanError(field, f"unknown policy {policy!r}; this service knows "
                                   f"{', '.join(self.policy_names) or '(none)'}")

    def plan(self, waypoints, load_g: float, method: str | None, policy: str | None,
             model: str | None = None, continuous: bool = False,
             tolerance_m: float = DEFAULT_TOLERANCE_M) -> PressurePlan:
        self._known_policy(policy)
        return self.planning.plan(waypoints, load_g, method, policy, self._model_name(model),
                                  continuous, tolerance_m)

    def plan_json(self, waypoints, load_g: float, method: str | None, policy: str | None,
                  model: str | None = None, continuous: bool = False,
                  tolerance_m: float = DEFAULT_TOLERANCE_M) -> bytes:
        """``plan`` as the JSON ``POST /plan`` answers, encoded where it was computed."""
        self._known_policy(policy)
        return self.planning.plan_json(waypoints, load_g, method, policy,
                                       self._model_name(model), continuous, tolerance_m)

    def plan_from_dict(self, data: dict) -> PressurePlan:
        steps = data.get("steps")
        limit = self.settings.limits.max_plan_steps
        if isinstance(steps, list) and len(steps) > limit:
            raise PlanError("plan.steps", f"holds {len(steps)} steps, more than the {limit} a "
                                          "plan handed in may hold; give its waypoints instead")
        self._known_policy(data.get("policy") or None, "plan.policy")
        model = self.model_for_hash(str(data.get("model_hash", ""))) if isinstance(data, dict) \
            and data.get("model_hash") != self.model_file.hash else None
        return self.planning.adopt(data, None if model is None else model.name)

    def start_run(self, plan: PressurePlan, *, settle_s: float | None, label: str,
                  feedback: FeedbackSpec | None = None) -> int:
        """Run a plan, open loop or (``feedback``) closed on the measured tip; RigBusy (409)
        when the rig is held or faulted."""
        limits = self.limits()
        for step in plan.steps:        # the rig file or the bridge may set limits below the arm's
            try:
                limits.check(step.kpa)
            except LimitError as exc:
                raise PlanError("plan", f"step {step.step}: {exc} on rig '{self.rig.name}'") \
                    from None
        if feedback is None:
            controller = OpenLoop(plan, self.model_for_hash(plan.model_hash).arm)
        else:
            self._require_digitizer("feedback", "closing the loop")
            model = self.model_for_hash(plan.model_hash)
            policy = workspace = None
            if feedback.method == "policy":
                self._refuse_if_latched()     # before a tip table is built here for nothing
                self._refuse_if_busy(self.require_rig())
                policy = self.feedback_policy(model, plan.policy or None)
                workspace = self.planning.tip_table(plan.load_g, self._model_name(model.name))
            controller = Feedback(plan, model.model, feedback, limits_kpa=limits.limits_kpa,
                                  policy=policy, workspace=workspace)
        return self._start(controller, plan=plan.to_dict(), load_g=plan.load_g,
                           policy=plan.policy, method=plan.method, settle_s=settle_s,
                           label=label, meta={"model_hash": plan.model_hash,
                                              "policy_hash": plan.policy_hash})

    def _start(self, controller, *, plan: dict, load_g: float, settle_s: float | None,
               label: str, policy: str = "", method: str = "", meta: dict | None = None) -> int:
        """Create the run of ``controller`` and start it: every kind of run starts here, so the
        latch, the bridge's faults and the run lock are checked the same way for all."""
        self._refuse_if_latched()
        executor = self.require_rig()
        self._refuse_if_bridge_faulted(executor)
        self.store.recover()        # StoreFault (503): no run while the store cannot write
        with self._start_lock, self._latch_lock:    # an e-stop either sees this run or stops it
            self._refuse_if_latched()
            self._refuse_if_busy(executor)
            live = self.store.live_runs()     # one live run at most, whatever the store says
            if live:
                raise RigBusy(f"run {live[0]} is live in the run store: it must end first")
            settle = self.settle_s if settle_s is None else settle_s
            warnings = self._settle_warnings(settle)
            true_load = self._carry(load_g)
            run_id = self.store.create_run(
                plan=plan, load_g=load_g, policy=policy, method=method, settle_s=settle,
                label=label, kind=controller.kind, controller=controller.settings(), meta={
                    "rig": self.rig.name, "bridge": getattr(self.bridge_info, "bridge", ""),
                    "cal_id": getattr(self.bridge_info, "cal_id", ""), **(meta or {}),
                    "true_load_g": true_load, "warnings": warnings})
            executor.settle_s = settle
            try:
                executor.start(run_id, controller)
            except RigBusy as exc:
                self.store.set_state(run_id, "failed", f"not started: {exc}")
                raise
            return run_id

    def _refuse_if_bridge_faulted(self, executor) -> None:
        try:
            faults = executor.regulator.status().faults
        except RigError as exc:
            raise RigUnavailable(f"the rig '{self.rig.name}' did not answer: {exc}") from None
        if faults:
            raise RigBusy("the bridge has latched fault(s) " + "; ".join(
                f"{f.code} ({f.message})" for f in faults) + ": clear them first "
                "(POST /rig/clear with the latch of GET /rig)")

    def _settle_warnings(self, settle_s: float) -> list[str]:
        """A settle time too short for the regulators: the run goes on (a lab may want it),
        but its measurements are of a moving tip, and the run and its report say so."""
        floor = self.rig.settle_floor_s
        if self.rig.digitizer.kind == "none" or settle_s >= floor:
            return []
        return [f"settle_s {settle_s:g} s is shorter than the regulators take to settle "
                f"(about {floor:g} s on rig '{self.rig.name}'): tips are measured before the "
                f"arm is at rest"]

    @staticmethod
    def _refuse_if_busy(executor: Executor) -> None:
        """RigBusy (409) while a run holds the rig."""
        if executor.busy:
            raise RigBusy(f"run {executor.run_id} holds the rig ({executor.state})")

    def _carry(self, load_g: float) -> float | None:
        """The simulated arm carries the run's load (unless the rig file pins one); returns the
        load it really carries, None on a real rig (whatever hangs there is the truth)."""
        if isinstance(self.digitizer, SimDigitizer):
            return self.digitizer.carry(load_g)
        return None

    def limits(self) -> ChannelLimits:
        """The limits the driver enforces: the rig file's, tightened by those the bridge
        reported at hello (the rig file's alone while it is not connected)."""
        self.try_connect()
        regulator = self.regulator
        limits = getattr(regulator, "limits", None)
        return limits if isinstance(limits, ChannelLimits) else self.rig.limits()

    def _require_digitizer(self, field: str, what: str) -> None:
        """422 before anything moves: ``what`` measures the tip, and the rig cannot."""
        if self.digitizer is None and self.rig.digitizer.kind == "none":
            raise PlanError(field, f"{what} needs a digitizer; rig '{self.rig.name}' has none")

    def _refuse_if_latched(self) -> None:
        latch = self._latch
        if latch is not None:
            raise RigBusy(f"the rig is faulted (e-stop: {latch.reason}): clear the fault first")

    def control(self, run_id: int, action: str, reason: str = "") -> dict[str, Any]:
        """``abort``, ``pause`` (with the operator's ``reason``) or ``resume`` the live run."""
        self.store.get_run(run_id)   # RunNotFound (404) first
        executor = self.require_rig()
        act = {"abort": executor.abort,
               "pause": lambda run: executor.pause(run, clean_reason(reason)),
               "resume": executor.resume}[action]
        try:
            act(run_id)
        except RuntimeError as exc:
            raise RigBusy(str(exc)) from None
        return self.store.get_run(run_id) | {"executor": executor.snapshot()}

    def resume(self, run_id: int) -> dict[str, Any]:
        """Resume run ``run_id``: a paused live run goes on; an interrupted open-loop run (the
        service stopped, or the bridge restarted under it) starts again at the first plan step
        of the waypoint after its last completed one, its setpoints and samples kept and its
        new steps numbered after them. Anything else is a 409 saying why."""
        run = self.store.get_run(run_id)
        if run["state"] != "interrupted":
            return self.control(run_id, "resume")
        if run["kind"] != "open_loop":
            raise RigBusy(f"run {run_id} is a {run['kind']} run: only an open-loop run resumes "
                          "after an interruption (start the session again)")
        plan = PressurePlan.from_dict(run["plan"])
        controller = OpenLoop(plan, self.model_for_hash(plan.model_hash).arm)
        setpoints, samples = self.store.setpoints(run_id), self.store.samples(run_id)
        plan_step_of = {sp["step"]: sp["plan_step"] for sp in setpoints}
        ends = {w.last_step: w.index for w in controller.plan.waypoints}
        completed = [ends[plan_step_of[s["step"]]] for s in samples
                     if plan_step_of.get(s["step"]) in ends]
        waypoint = max(completed, default=-1) + 1
        plan_step = next((i for i, st in enumerate(controller.plan.steps)
                          if st.waypoint == waypoint), len(controller.plan.steps))
        step = max((sp["step"] for sp in setpoints), default=-1) + 1
        self._refuse_if_latched()
        executor = self.require_rig()
        self._refuse_if_bridge_faulted(executor)
        self.store.recover()
        with self._start_lock, self._latch_lock:
            self._refuse_if_latched()
            self._refuse_if_busy(executor)
            live = self.store.live_runs()
            if live:
                raise RigBusy(f"run {live[0]} is live in the run store: it must end first")
            self._carry(run["load_g"])
            self.store.record_resume(run_id, {"waypoint": waypoint, "plan_step": plan_step,
                                              "step": step, "kept_samples": len(samples)})
            executor.settle_s = run["settle_s"]
            executor.start(run_id, controller,
                           resume_at=(step, controller.setpoint(plan_step)))
        return self.store.get_run(run_id) | {"executor": executor.snapshot()}

    def submit_sample(self, run_id: int, tip, unit: str, step: int, frame: str = "base",
                      confirm: bool = False):
        """A typed reading of ``step``, in ``unit`` (``frame = "digitizer"``: put through the
        rig file's registration first); returns the stored event.

        ``step`` must be the one the run waits at: an earlier one (measured already, or passed)
        or a later one is a RigBusy (409) naming the step awaited, so a reading sent twice or
        late is never averaged into another step's. Unless ``confirm``, a reading further than
        the rig's ``digitizer.far_reading_m`` from the tip the run's model predicts at the
        step's commanded pressures (``_predicted``), or within ``READING_BASE_RADIUS_M`` of the
        base, is an ``ImplausibleReading`` (422 at ``tip``) saying how far, and which unit slip
        it looks like. Readings are taken one at a time: the check and the record are one step.
        """
        run = self.store.get_run(run_id)
        tip_m = self._reading_m(tip, unit, frame)
        if np.linalg.norm(tip_m) > 1.0:
            raise FieldError("tip", f"is {np.linalg.norm(tip_m):.2f} m from the base; the arm "
                                    f"is 0.31 m long ({_unit_slip(tip, unit)})")
        executor = self.require_rig()
        with self._reading_lock:
            snapshot = executor.snapshot()
            if snapshot["run_id"] != run_id or not executor.busy:
                raise RigBusy(f"run {run_id} is not live ({run['state']}): it takes no reading")
            awaiting = snapshot["awaiting_sample"]
            if awaiting is None:
                raise RigBusy(f"run {run_id} is not waiting for a reading now (step "
                              f"{(snapshot['step'] or 0) + 1} is being set or settled): send it "
                              "when GET /rig's executor.awaiting_sample names its step")
            if step != awaiting["step"]:
                which = "an earlier step, the arm has moved on from it" if \
                    step < awaiting["step"] else "a later step, not reached yet"
                raise RigBusy(f"run {run_id} waits for the reading of step "
                              f"{awaiting['step'] + 1} (\"step\": {awaiting['step']}, waypoint "
                              f"{awaiting['waypoint'] + 1}); \"step\": {step} is {which}")
            if not confirm:
                self._check_reading(run, step, tip, unit, frame, tip_m)
            try:
                return executor.submit_sample(run_id, tip_m, step)
            except ValueError as exc:                 # a step not applied (yet) in this run
                raise FieldError("step", str(exc).removeprefix("step: ")) from None
            except RuntimeError as exc:               # the run ended meanwhile
                raise RigBusy(str(exc)) from None

    def _reading_m(self, tip, unit: str, frame: str) -> np.ndarray:
        """A typed tip in metres in the base frame."""
        tip_m = np.asarray(tip, dtype=float) * UNITS_M[unit]
        if frame == "digitizer":
            if self.rig.registration is None:
                raise FieldError("frame", "the rig has no registration to the base frame; give "
                                          "the tip in the base frame")
            tip_m = self.rig.registration.apply(tip_m)
        return tip_m

    def _predicted(self, run: dict, step: int) -> tuple[np.ndarray, str]:
        """Where a reading of ``step`` should be: the tip of the run's model (the model it was
        planned on, for a calibration the model in use when it started) at the pressures
        commanded at that step and the run's load, as (1, 3); for a load estimate, whose load is
        what it measures, the tips at every load from 0 to ``LOAD_MAX_G`` (k, 3). And the words
        for it. Solved where plans are (a model file may take seconds a point)."""
        setpoint = next(s for s in self.store.setpoints(run["id"]) if s["step"] == step)
        kpa = {k: float(v) for k, v in setpoint["pressures_kpa"].items()}
        model_hash = (run.get("plan") or {}).get("model_hash") or \
            (run.get("meta") or {}).get("model_hash", "")
        try:
            model = self.model_for_hash(model_hash)
        except PlanError:                   # its model is gone: the model in use stands in
            model = self.model_file
        estimate = run.get("kind") == "load_estimate"
        loads = np.linspace(0.0, LOAD_MAX_G, 11) if estimate else [float(run["load_g"])]
        tips = np.array([self.planning.backbone(model, kpa, float(load))[-1] for load in loads])
        words = (f"the tip model {model.name!r} predicts at step {step + 1}'s pressures ("
                 + ", ".join(f"{v:.1f}" for v in kpa.values()) + " kPa)"
                 + (f" under any load from 0 to {LOAD_MAX_G:g} g" if estimate
                    else f" at {float(run['load_g']):g} g"))
        return tips, words

    def _check_reading(self, run: dict, step: int, tip, unit: str, frame: str,
                       tip_m: np.ndarray) -> None:
        """``ImplausibleReading`` for a reading far from ``_predicted`` or at the base."""
        far = self.rig.digitizer.far_reading_m
        tips, words = self._predicted(run, step)

        def gap(reading_m: np.ndarray) -> tuple[float, np.ndarray]:
            d = np.linalg.norm(tips - reading_m, axis=1)
            return float(d.min()), tips[int(np.argmin(d))]

        distance, nearest = gap(tip_m)
        from_base = float(np.linalg.norm(tip_m))
        at_base = from_base < READING_BASE_RADIUS_M
        if distance <= far and not at_base:
            return
        cm = ", ".join(f"{100 * v:.2f}" for v in nearest)
        parts = [f"is {100 * from_base:.1f} cm from the base, where no tip of the arm can be "
                 f"(within {100 * READING_BASE_RADIUS_M:g} cm of it)"] if at_base else []
        parts.append(f"is {100 * distance:.1f} cm from {words}, [{cm}] cm"
                     + ("" if distance <= far else
                        f": more than the rig's {100 * far:g} cm (digitizer.far_reading_m)"))
        slips = [(other, gap(self._reading_m(tip, other, frame))[0])
                 for other in UNITS_M if other != unit]
        for other, near in slips:
            if near <= far:                       # in another unit it would be near
                ratio = from_base / max(float(np.linalg.norm(nearest)), 1e-9)
                parts.append(f"it reads {ratio:.2g}× as far from the base as that: typed in "
                             f"{other} with the unit {unit}? (in {other} it is "
                             f"{100 * near:.1f} cm from it)")
                break
        raise ImplausibleReading("tip", "; ".join(parts) + ". Check the unit and the stylus, "
                                 "or send it again with confirm: true")

    def report(self, run_id: int) -> dict[str, Any]:
        """Table II of a run; a calibration run's with the fits made from it (residuals per
        point before and after), a load estimate's with the load fitted from its tips."""
        return self._completed(*self.reading.reports([run_id])[0])

    def _completed(self, run: dict, report: dict, records) -> dict[str, Any]:
        """A run's report (built in a reading worker) with what comes from elsewhere: the fits
        of a calibration (model files), the load of a load estimate (a planning worker)."""
        run_id = run["id"]
        if run.get("kind") == "calibration":
            report["fits"] = [self._fit_summary(mf, run_id) for mf in self.models()
                              if run_id in (mf.provenance.get("runs") or [])
                              and mf.provenance.get("kind") == "fitted"]
        elif run.get("kind") == "load_estimate" and run["state"] == "done":
            try:
                model = self.model_for_hash(run["controller"].get("model_hash", ""))
                report |= self.planning.estimate_load(model, FitRun.from_records(run, *records))
                report["model"] = model.name
            except (ValueError, PlanError) as exc:   # too few tips; a model no longer here
                message = exc.message if isinstance(exc, PlanError) else str(exc)
                report |= {"load_estimate_g": None, "load_estimate_sd_g": None,
                           "load_estimate_error": self.public(message)}
        return report

    @staticmethod
    def _fit_summary(mf: ModelFile, run_id: int) -> dict[str, Any]:
        fit = mf.fit or {}
        return {"model": mf.name, "hash": mf.hash, "rms_before_m": fit.get("rms_before_m"),
                "rms_m": fit.get("rms_m"), "kfold_rms_m": fit.get("kfold_rms_m"),
                "n_points": fit.get("n_points"),
                "residuals": [r for r in fit.get("residuals", []) if r["run"] == run_id]}

    # -- calibration, fitted models, load estimates ------------------------------------------

    def start_calibration(self, *, load_g: float, points: int, settle_s: float | None,
                          label: str, seed: int = 0) -> int:
        """A calibration session: an ordinary run over the designed setpoints."""
        self._require_digitizer("points", "a calibration session (a tip measured at every "
                                          "point)")
        session = Calibration(points, arm=self.model_file.arm,
                              limits_kpa=self.limits().limits_kpa, seed=seed)
        return self._start(session, plan=session.plan_dict(load_g, self.model_file.hash),
                           load_g=load_g, settle_s=settle_s, label=label,
                           meta={"model_hash": self.model_file.hash})

    def start_load_estimate(self, *, model: str | None, points: int, settle_s: float | None,
                            label: str, load_g: float | None) -> int:
        """A short run over the probe setpoints; its report carries the load estimate.
        ``load_g`` is what a simulated arm carries meanwhile (rehearsal); a real one carries
        whatever hangs on it, which is the point."""
        self._require_digitizer("points", "a load estimate (a tip measured at every probe "
                                          "pose)")
        mf = self.model(model)
        probe = LoadEstimate(points, model_name=mf.name, model_hash=mf.hash, arm=mf.arm,
                             limits_kpa=self.limits().limits_kpa)
        return self._start(probe, plan=probe.plan_dict(), load_g=load_g or 0.0,
                           settle_s=settle_s, label=label, meta={"model_hash": mf.hash})

    def fit_model(self, *, name: str, runs: list[int], params: list[str] | None,
                  pressures: str, folds: int, base: str | None,
                  acknowledge: bool = False) -> ModelFile:
        """Fit a model to runs of the store and keep it in the data folder's ``models/``; its
        name must be new (a model file is never overwritten: policies are bound to hashes)."""
        key = name.casefold()             # unique whatever the case: some file systems ignore it
        taken = RigBusy(f"a model named {name!r} exists already: choose another name")
        with self._fitting_lock:          # one fit of a name at a time: the second is a 409
            if key in self._fitting:
                raise taken
            self._fitting.add(key)
        try:
            same = same_name(name, self.model_dirs())    # a file left out of the listing too
            if same:
                raise RigBusy(f"a model named {same!r} exists already: choose another name")
            fitted = self._fit(name, runs, params, pressures, folds, base, acknowledge)
            try:                          # never over a file, whoever wrote it meanwhile
                save_model(fitted, self.settings.folder() / "models" / f"{name}.json",
                           exclusive=True)
            except FileExistsError:
                raise taken from None
        finally:
            with self._fitting_lock:
                self._fitting.discard(key)
        self.store.record_event(None, "info", {"model_fitted": name, "hash": fitted.hash,
                                               "runs": runs})
        return fitted

    def _fit(self, name, runs, params, pressures, folds, base, acknowledge) -> ModelFile:
        try:
            base_model = self.model(base)
        except PlanError as exc:
            raise FieldError("base", exc.message) from None
        data = []
        for run_id in runs:
            run = self.store.get_run(run_id)
            if run["state"] in LIVE_STATES:
                raise FieldError("runs", f"run {run_id} is still {run['state']}")
            data.append(FitRun.from_records(run, self.store.setpoints(run_id),
                                            self.store.samples(run_id)))
        return self.planning.fit(base_model, data, name=name,
                                 params=tuple(params) if params else None,
                                 pressures=pressures, folds=folds, acknowledge=acknowledge)

    # -- what the routes read ---------------------------------------------------------------

    def health(self) -> dict[str, Any]:
        from br2lab import __version__
        from br2lab.control.planner import MAX_WAYPOINTS
        from br2lab.physics.model import LOAD_MAX_G

        limits = self.settings.limits
        store = self.store.status()
        return {"status": "ok" if store["writable"] else "degraded", "store": store,
                "version": __version__, "rig": self.rig.name,
                "rig_connected": self.executor is not None, "model": self.model_file.name,
                "model_hash": self.model_file.hash, "limits_kpa": self.rig.limits().limits_kpa,
                "load_max_g": LOAD_MAX_G, "max_waypoints": MAX_WAYPOINTS,
                "max_body_bytes": limits.max_body_bytes, "max_plan_steps": limits.max_plan_steps,
                "digitizer_unit": self.rig.digitizer.unit if self.rig.digitizer.kind == "manual"
                else "mm", "settle_s": self.settle_s}

    def policy_cards(self) -> list[dict[str, Any]]:
        default = self.settings.policy or DEFAULT_POLICY
        return [card | {"default": card.get("name") == default} for card in list_policies()]

    def workspace(self, load_g: float, model: str | None = None) -> dict:
        return self.planning.workspace(load_g, self._model_name(model))

    def backbone(self, kpa: dict[str, float], load_g: float, model: str | None) -> dict:
        """The centreline at a setpoint, computed where plans are (``Planning``): a point is
        ~1 ms of solver on the nominal model, seconds on a model file of 1 000 RK4 steps, and
        in this interpreter a flood of them held up the e-stop for as long."""
        mf = self.model(model)
        arm = mf.arm
        unknown = [c for c in kpa if c not in arm.channel_names]
        if unknown:
            raise FieldError(f"{unknown[0]}_kpa", f"not a channel of arm {arm.name} (its "
                                                  f"channels: {', '.join(arm.channel_names)})")
        try:
            arm.check_pressures(arm.vector(kpa, fill=0.0), load_g)
        except ModelInputError as exc:            # past a limit, or two of a group at once
            raise FieldError(str(exc).split(" ", 1)[0].rstrip(":"), str(exc)) from None
        path = self.planning.backbone(mf, kpa, load_g)
        return {"model": mf.name, "model_hash": mf.hash,
                "kpa": arm.mapping(arm.vector(kpa, fill=0.0)), "load_g": load_g,
                "points_m": path}

    def arm(self) -> dict[str, Any]:
        """What the arm of the model in use is (``GET /arm``): what a client draws its gauges,
        charts, forms and the arm from, and names pressures by."""
        return arm_description(self.model_file.arm)

    def tips(self, pressures_kpa: list[dict[str, float]], load_g: float,
             model: str | None) -> dict[str, Any]:
        """The model's tips at setpoints (``POST /tips``): ``{channel: kPa}`` each, a channel
        not named vented. Each setpoint is checked by the arm (``Arm.check_pressures``: limits,
        exclusive groups); the first refused one is a FieldError naming it. Solved where plans
        are (one batch: about a millisecond a point on the nominal model)."""
        mf = self.model(model)
        arm = mf.arm
        rows = []
        for i, setpoint in enumerate(pressures_kpa):
            unknown = [c for c in setpoint if c not in arm.channel_names]
            if unknown:
                raise FieldError(f"pressures_kpa[{i}].{unknown[0]}",
                                 f"not a channel of arm {arm.name} (its channels: "
                                 f"{', '.join(arm.channel_names)})")
            rows.append(arm.vector(setpoint, fill=0.0))
        kpa = np.array(rows).reshape(-1, len(arm.channel_names))
        try:
            arm.check_pressures(kpa, load_g)
        except ModelInputError:
            for i, row in enumerate(kpa):       # which one: the arm's own words for it
                try:
                    arm.check_pressures(row, load_g)
                except ModelInputError as exc:
                    raise FieldError(f"pressures_kpa[{i}]", str(exc)) from None
            raise
        tips = self.planning.tips(mf, kpa, load_g)
        return {"model": mf.name, "model_hash": mf.hash, "arm": arm.name, "load_g": load_g,
                "tips_m": tips}

    def model_cards(self) -> list[dict[str, Any]]:
        return [mf.card() | {"in_use": mf.hash == self.model_file.hash} for mf in self.models()]

    def model_card(self, name: str) -> dict[str, Any]:
        for mf in self.models():
            if mf.name == name:
                return mf.to_dict() | {"in_use": mf.hash == self.model_file.hash}
        try:                                 # a file of that name the listing left out: why
            self.model(name)
        except PlanError as exc:
            raise ModelNotFound(name, exc.message) from None
        raise ModelNotFound(name)

    @staticmethod
    def feedback_spec(fields: dict) -> FeedbackSpec:
        try:
            return FeedbackSpec(**fields)
        except ValueError as exc:
            raise FieldError(f"feedback.{str(exc).split(' ')[0]}", str(exc)) from None

    def list_runs(self, limit: int, offset: int) -> list[dict[str, Any]]:
        return self.store.list_runs(limit, offset)

    def get_run(self, run_id: int) -> dict[str, Any]:
        return self.store.get_run(run_id)

    def run_state(self, run_id: int) -> str:
        return self.store.get_run(run_id)["state"]

    def events(self, run_id: int, after: int):
        return self.store.events(run_id, after)

    def run_json(self, run_id: int) -> bytes:
        """GET /runs/{id}'s JSON (a long run's plan is thousands of steps): from a worker."""
        return self.reading.run_json(run_id)

    def export_json(self, run_id: int) -> bytes:
        """Everything stored for the run, as JSON, made in a reading worker."""
        return self.reading.export_json(run_id)

    def export_csv(self, run_id: int) -> str:
        return self.reading.export_csv(run_id)

    def export_hdf5(self, run_id: int) -> bytes:
        return self.reading.export_hdf5(run_id)

    def compare(self, run_ids: list[int]) -> dict[str, Any]:
        """Table II of several runs side by side (each run's report, and the summary rows)."""
        parts = self.reading.reports(list(dict.fromkeys(run_ids)))
        return compare_reports([self._completed(*p) for p in parts])

    def run_ended(self, run_id: int) -> bool:
        return self.store.get_run(run_id)["state"] in END_STATES

    def close(self) -> None:
        """Stop any live run, vent, close the drivers and the store."""
        self._estop_thread.shutdown(wait=True)      # an e-stop under way finishes first
        if self.estop_line is not None:
            self.estop_line.close()
        self.planning.close()
        self.reading.close()
        if self.executor is not None and self.executor.busy:
            try:
                self.executor.abort(self.executor.run_id, "the service is stopping")
            except RuntimeError:
                pass
            self.executor.wait(5.0)
        if self.regulator is not None:
            try:
                self.regulator.vent()
            except Exception as exc:  # noqa: BLE001 - the bridge vents itself when silent
                log.warning("could not vent at shutdown: %s", exc)
        self._close_drivers()
        self.store.close()


def arm_description(arm) -> dict[str, Any]:
    """``GET /arm``'s reply: the arm's name and structure hash, its segments and channels in
    order (each channel's limit is the arm's; GET /health's ``limits_kpa`` are the rig's,
    which may be lower), its exclusive groups and its lattice (null: continuous planning
    only)."""
    lattice = arm.lattice_spec
    return {
        "name": arm.name, "hash": arm.structure_hash, "description": arm.description,
        "segments": [{"name": seg.name, "length_m": arm.leaves[f"{seg.name}.length_m"],
                      "channels": list(seg.channels)} for seg in arm.segments],
        "channels": [{"name": c.name, "kind": c.kind, "segment": c.segment,
                      "limit_kpa": c.limit_kpa} for c in arm.channels],
        "exclusive": [list(group) for group in arm.exclusive],
        "lattice": None if lattice is None else {
            "axes": [{"name": a.name, "channels": list(a.channels), "count": a.count,
                      "max_kpa": a.max_kpa} for a in lattice.axes]},
    }
