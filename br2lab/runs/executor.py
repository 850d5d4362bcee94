"""The executor: runs a controller on a Regulator, one setpoint at a time, and records it all.

One loop for every kind of run (``br2lab.control.controllers``): ask the controller for a
setpoint; store it, then send it (the driver checks the limits again) and store what the bridge
applied; wait the settle time while sampling the digitizer; store the mean of the last k
samples of that window with the raw samples and the pressures the bridge reports; hand that
measurement to the controller for the next setpoint. With a manual digitizer the run waits, at
the setpoints where the controller needs a measurement, for a reading typed in by the operator
(``submit_sample``); nothing is sampled elsewhere. Steps are the run's own count of setpoints
sent, from 0 (for an open-loop run, the plan's step numbers).

States (``Executor.state``)::

    idle -> running <-> paused          (the operator's)
               |  <-> suspended      (a suspender tripped: rewinds and measures again)
               |-> aborting -> failed (reason "aborted: ...")
               |-> done      (every step applied; regulators vented)
               |-> failed    (any error, a lost bridge included: vented, reason stored;
               |              stored interrupted, resumable, when the bridge restarted)
               '-> estopping -> faulted (e-stop: vented and latched until cleared)

The store's run states mirror these as outcomes: done, aborted, estopped (faulted), failed. The
regulators are vented at the end of every run, whatever the outcome: open loop means no one
watches the arm once the plan is done.

An e-stop comes in two calls from any thread, around the caller's own vent of the regulator
(the service vents without taking any lock): ``estop_begin`` before the vent, ``estop`` once
the e-stop is recorded. From ``estop_begin`` on, the run sends no new setpoint and whatever
ends it (the bridge refusing a set with ``FAULTED`` after the vent, a lost link, the stop
itself) ends it ``estopped``: its thread waits for ``estop`` and stores that outcome with its
reason, so the e-stop's record always comes before the run's end. Were the executor told only
after the vent, a set refused by the vented bridge would end the run ``failed`` first.

Suspenders (the rig file's ``[[suspenders]]``, ``br2lab.runs.suspenders``) are read while a
waypoint is measured: the supply and the digitizer at every sample, the setpoint's shortfall
once the window has settled (before the sample is stored, so no tip is kept at a pose the arm
did not reach), a bridge reboot whenever it shows. A tripped one suspends the run (stored as
``suspended`` with its reason, an event ``suspended``), holds the last setpoint or vents, waits
until every tripped one has cleared for its sleep, then rewinds: the waypoint's channels to
0 kPa, settle, the setpoint again (approached from below, as the FREEs' play wants), and the
measurement is taken again (event ``resumed``). An e-stop ends a suspended run at once.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import numpy as np

from br2lab.control.controllers import Controller, Measurement, Setpoint
from br2lab.runs.store import RunStore, StoreFault
from br2lab.runs.suspenders import Suspender

log = logging.getLogger("br2lab.runs.executor")

EXECUTOR_STATES = ("idle", "running", "paused", "suspended", "aborting", "estopping", "done",
                   "failed", "faulted")

SUSPENDED_POLL_S = 0.1
"""How often a suspended run reads what suspended it."""

ESTOP_RECORD_WAIT_S = 30.0
"""How long a run ended by an e-stop waits for ``estop`` (the e-stop recorded) before storing
its outcome anyway: a bound on a bug, not a timing (the e-stop's own bounds are far shorter)."""


class RigBusy(RuntimeError):
    """Another run holds the rig."""


class _Stop(Exception):
    """Raised inside the run loop when abort or e-stop was requested."""


class _Suspend(Exception):
    """Raised inside a waypoint's measurement when a suspender tripped (its reason)."""


def _suspends(exc: BaseException, watch: str) -> bool:
    """Whether a driver's error is one a ``watch`` suspender waits out: the rig's errors say so
    themselves (``suspends``), so the executor needs none of the rig's classes."""
    return getattr(exc, "suspends", None) == watch


class Executor:
    """Runs one plan at a time on a connected regulator (and digitizer, if any)."""

    def __init__(self, regulator, digitizer, store: RunStore, *, settle_s: float,
                 samples_per_step: int, sample_rate_hz: float, manual: bool = False,
                 manual_timeout_s: float | None = None, suspenders=()):
        """The timing is the rig file's ``[run]`` table (``RunSpec``), where its defaults are;
        ``suspenders`` its ``[[suspenders]]`` (``SuspenderSpec``s)."""
        if not (settle_s >= 0 and np.isfinite(settle_s)):
            raise ValueError(f"settle_s must be >= 0, got {settle_s}")
        if samples_per_step < 1:
            raise ValueError(f"samples_per_step must be >= 1, got {samples_per_step}")
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
        self.regulator = regulator
        self.digitizer = digitizer
        self.store = store
        self.settle_s = float(settle_s)
        self.samples_per_step = int(samples_per_step)
        self.sample_rate_hz = float(sample_rate_hz)
        self.manual = manual
        self.manual_timeout_s = manual_timeout_s
        self._suspenders = [Suspender(spec) for spec in suspenders]
        self._suspension: str | None = None            # why the run is suspended now
        self._cond = threading.Condition()
        self._state = "idle"
        self._run_id: int | None = None
        self._step: int | None = None
        self._awaiting: tuple[int, int] | None = None   # (step, waypoint) waiting for a reading
        self._paused = False
        self._pause_reason = ""
        self._stop_reason: str | None = None
        self._estop_pending: str | None = None        # an e-stop begun, not yet recorded
        self._faulted = False
        self._thread: threading.Thread | None = None
        self._waypoint_of: dict[int, int] = {}        # applied step -> its waypoint
        self._typed: dict[int, Measurement] = {}       # step -> the operator's reading of it

    # -- what the service reads --------------------------------------------------------------

    @property
    def state(self) -> str:
        return self._state

    @property
    def run_id(self) -> int | None:
        return self._run_id

    @property
    def busy(self) -> bool:
        return self._state in ("running", "paused", "suspended", "aborting", "estopping")

    def snapshot(self) -> dict:
        with self._cond:
            return {"state": self._state, "run_id": self._run_id, "step": self._step,
                    "suspended": self._suspension,
                    "awaiting_sample": None if self._awaiting is None else
                    {"step": self._awaiting[0], "waypoint": self._awaiting[1]}}

    # -- control -----------------------------------------------------------------------------

    def start(self, run_id: int, controller: Controller, *,
              resume_at: tuple[int, Setpoint | None] | None = None) -> threading.Thread:
        """Start ``controller`` as run ``run_id`` in a thread of its own; RigBusy if busy.
        ``resume_at`` = (first step, first setpoint) continues an interrupted run there."""
        with self._cond:
            if self.busy:
                raise RigBusy(f"run {self._run_id} holds the rig ({self._state})")
            if self._faulted:
                raise RigBusy("the rig is faulted (e-stop latched): clear the fault first")
            self.store.set_state(run_id, "running")   # before the thread: an abort comes after
            self._state, self._run_id, self._step = "running", run_id, None
            self._paused, self._stop_reason, self._awaiting = False, None, None
            self._estop_pending, self._suspension = None, None
            for suspender in self._suspenders:
                suspender.reset()
            self._waypoint_of, self._typed = {}, {}
            self._thread = threading.Thread(target=self._run, args=(run_id, controller,
                                                                    resume_at),
                                            name=f"run-{run_id}", daemon=True)
            self._thread.start()
            return self._thread

    def _require_run(self, run_id: int) -> None:
        if self._run_id != run_id or not self.busy:
            raise RuntimeError(f"run {run_id} is not live (the executor is {self._state}"
                               + (f" with run {self._run_id})" if self._run_id else ")"))

    def pause(self, run_id: int, reason: str = "") -> None:
        """The operator's pause, stored with its reason (a state apart from a suspension)."""
        with self._cond:
            self._require_run(run_id)
            self._paused, self._pause_reason = True, reason or "by the operator"
            self._cond.notify_all()

    def resume(self, run_id: int) -> None:
        with self._cond:
            self._require_run(run_id)
            self._paused = False
            self._cond.notify_all()

    def abort(self, run_id: int, reason: str = "by the operator") -> None:
        with self._cond:
            self._require_run(run_id)
            if not self._stopping():          # an e-stop under way ends it all the same
                self._stop_reason = f"aborted: {reason}"
                self._state = "aborting"
                try:
                    self.store.set_state(run_id, "aborting", self._stop_reason)
                except StoreFault as exc:     # the abort stands; its outcome is kept
                    log.error("run %d aborting, not stored: %s", run_id, exc)
            self._cond.notify_all()

    def estop_begin(self, reason: str) -> None:
        """An e-stop is under way (call it before venting): latch, send no new setpoint, and
        end the live run ``estopped`` whatever raises in it from now on."""
        with self._cond:
            self._faulted = True
            self._estop_pending = reason
            if self.busy:
                self._state = "estopping"
            else:
                self._state = "faulted"
            self._cond.notify_all()

    def estop(self, reason: str) -> None:
        """The e-stop is recorded: the live run ends as faulted (``estopped``) with ``reason``;
        latch until ``clear_fault``. Alone (no ``estop_begin``) it stops the run at once."""
        with self._cond:
            self._faulted = True
            self._stop_reason = f"e-stop: {reason}"
            self._estop_pending = None
            if self.busy:
                self._state = "estopping"
            else:
                self._state = "faulted"
            self._cond.notify_all()

    def _stopping(self) -> bool:
        return self._stop_reason is not None or self._estop_pending is not None

    def clear_fault(self) -> None:
        with self._cond:
            if self.busy:
                raise RigBusy(f"run {self._run_id} is still stopping")
            self._faulted = False
            if self._state == "faulted":
                self._state = "idle"

    def submit_sample(self, run_id: int, tip_m, step: int | None = None):
        """Store a typed-in reading for ``step`` (default: the step the run waits at, else the
        current one) and wake the run if it was waiting for it. Returns the stored event."""
        tip = [float(v) for v in tip_m]
        try:                 # read outside the lock: an e-stop must never wait behind the bridge
            now_kpa = self._pressures()
        except Exception as exc:  # noqa: BLE001 - the reading is kept; the pressures are extra
            log.warning("pressures for a typed reading not read: %s", exc)
            now_kpa = ({}, {})
        with self._cond:
            self._require_run(run_id)
            if step is None:
                step = self._awaiting[0] if self._awaiting else self._step
            if step is None:
                raise RuntimeError(f"run {run_id} has not applied a setpoint yet")
            waypoint = self._waypoint_of.get(step)
            if waypoint is None or step > (self._step if self._step is not None else -1):
                raise ValueError(f"step: {step} has not been applied in run {run_id}")
            applied, measured = now_kpa if step == self._step else ({}, {})
            event = self.store.record_sample(run_id, step=step, waypoint=waypoint, tip_m=tip,
                                             source="manual", applied_kpa=applied,
                                             measured_kpa=measured)
            self._typed[step] = Measurement(step=step, tip_m=tuple(tip), samples_m=(tuple(tip),),
                                            source="manual", applied_kpa=applied,
                                            measured_kpa=measured)
            if self._awaiting and self._awaiting[0] == step:
                self._awaiting = None
            self._cond.notify_all()
            return event

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the live run's thread to end; True if it ended."""
        thread = self._thread
        if thread is None:
            return True
        thread.join(timeout)
        return not thread.is_alive()

    # -- the run loop ------------------------------------------------------------------------

    def _check(self, run_id: int) -> None:
        """Block while paused; raise _Stop when abort or e-stop was asked for."""
        with self._cond:
            if self._paused and not self._stopping():
                self._state = "paused"
                self.store.set_state(run_id, "paused", self._pause_reason)
                while self._paused and not self._stopping():
                    self._cond.wait(0.5)
                if not self._stopping():
                    self._state = "running"
                    self.store.set_state(run_id, "running")
            if self._stopping():
                raise _Stop(self._stop_reason or f"e-stop: {self._estop_pending}")

    def _sleep(self, seconds: float) -> None:
        """Interruptible sleep: returns early when abort or e-stop is asked for."""
        with self._cond:
            self._cond.wait_for(self._stopping, timeout=seconds)

    def _run(self, run_id: int, controller: Controller, resume_at=None) -> None:
        try:
            self._check_watchable()
            self.regulator.arm()
            step, setpoint = resume_at if resume_at is not None else (0, controller.first())
            while setpoint is not None:
                self._check(run_id)
                with self._cond:
                    self._waypoint_of[step] = setpoint.waypoint
                    self._step = step
                kpa = self._allowed(setpoint.kpa)
                sent = self.store.record_setpoint(
                    run_id, step=step, waypoint=setpoint.waypoint, pressures_kpa=kpa,
                    kind=setpoint.kind, plan_step=setpoint.plan_step)
                try:
                    applied = self.regulator.set(kpa)
                except Exception as exc:  # noqa: BLE001 - a reboot is waited out, else raised
                    if not _suspends(exc, "bridge"):
                        raise
                    applied = self._wait_out(run_id, step, setpoint, kpa, self._tripped_by(exc))
                self.store.confirm_setpoint(sent, {
                    "seq": applied.seq, "applied_kpa": applied.applied_kpa,
                    "rtt_ms": round(applied.rtt_s * 1000.0, 3), "t_host_s": applied.t_host_s})
                measurement = self._take(run_id, step, setpoint, kpa)
                setpoint, step = controller.next(setpoint, measurement), step + 1
            self._check(run_id)
            try:
                self.regulator.vent()
            except Exception as exc:  # noqa: BLE001 - a rebooted bridge is vented
                if not (_suspends(exc, "bridge") and self._watching("bridge")):
                    raise
                # every step is done and a bridge boots vented: the vent happened anyway
            self._finish(run_id, "done", "")
        except _Stop as stop:
            self._vent_quietly()
            self._finish(run_id, "failed", str(stop))
        except Exception as exc:  # noqa: BLE001 - any failure must vent and be recorded
            self._vent_quietly()
            self._finish(run_id, "failed", self._stop_reason or f"{type(exc).__name__}: {exc}",
                         resumable=_suspends(exc, "bridge"))

    # -- suspenders ---------------------------------------------------------------------------

    def _watching(self, watch: str) -> list[Suspender]:
        return [s for s in self._suspenders if s.watch == watch]

    def _check_watchable(self) -> None:
        """A suspender on a reading this rig does not give would never trip: refuse the run."""
        if self._watching("supply") and self.regulator.read().supply_kpa is None:
            raise RuntimeError("suspenders: a supply suspender needs the bridge's supply_kpa, "
                               "and this bridge reports none (no sensor wired, or a bridge "
                               "before 0.4: hardware/PROTOCOL.md section 10.1)")
        if self._watching("digitizer") and (self.digitizer is None or self.manual):
            raise RuntimeError("suspenders: a digitizer suspender needs a digitizer that is "
                               "sampled (this rig has none, or it is typed in)")

    def _observe(self, watch: str, value: float) -> None:
        """Feed one reading to the suspenders on ``watch``; _Suspend if one tripped."""
        now = time.monotonic()
        for suspender in self._watching(watch):
            if suspender.observe(value, now):
                raise _Suspend(suspender.reason)

    def _tripped_by(self, exc: Exception) -> str:
        """The reason a bridge reboot suspends the run; without a bridge suspender it fails."""
        try:
            self._observe("bridge", 1.0)
        except _Suspend as suspension:
            return str(suspension)
        raise exc

    def _shortfall(self, applied: dict, measured: dict) -> float:
        """How far the channel furthest from its setpoint is short of it, kPa."""
        return max([applied[ch] - measured.get(ch, 0.0) for ch in applied], default=0.0)

    def _take(self, run_id: int, step: int, setpoint: Setpoint, kpa: dict) -> Measurement | None:
        """Settle and measure; while a suspender trips, wait it out and take the waypoint
        again from below."""
        while True:
            try:
                try:
                    return self._measure(run_id, step, setpoint)
                except Exception as exc:  # noqa: BLE001 - a reboot is waited out, else raised
                    if not _suspends(exc, "bridge"):
                        raise
                    raise _Suspend(self._tripped_by(exc)) from exc
            except _Suspend as suspension:
                self._wait_out(run_id, step, setpoint, kpa, str(suspension))

    def _wait_out(self, run_id: int, step: int, setpoint: Setpoint, kpa: dict, reason: str):
        """Suspended: hold or vent, read what tripped until it has cleared for its sleep, then
        rewind (channels to 0 kPa, settle, the setpoint again). Returns that set's Applied.
        A bridge that reboots meanwhile is one more suspension, waited out the same way."""
        while True:
            try:
                return self._wait_out_once(run_id, step, setpoint, kpa, reason)
            except Exception as exc:  # noqa: BLE001 - a reboot is waited out, else raised
                if not _suspends(exc, "bridge"):
                    raise
                reason = self._tripped_by(exc)

    def _wait_out_once(self, run_id: int, step: int, setpoint: Setpoint, kpa: dict,
                       reason: str):
        tripped = [s for s in self._suspenders if s.reason is not None]
        t0 = time.monotonic()
        with self._cond:
            self._state, self._suspension = "suspended", reason
        self.store.set_state(run_id, "suspended", reason)
        self.store.record_event(run_id, "suspended", {"step": step, "waypoint": setpoint.waypoint,
                                                      "reason": reason})
        vented = any(s.spec.while_suspended == "vent" for s in tripped)
        if vented:
            self._vent_quietly()
        while not all(s.cleared(time.monotonic()) for s in tripped):
            self._sleep(SUSPENDED_POLL_S)
            with self._cond:
                if self._stopping():
                    raise _Stop(self._stop_reason or f"e-stop: {self._estop_pending}")
            self._read_while_suspended(tripped)
        for suspender in tripped:
            suspender.reset()
        if vented or any(s.watch == "bridge" for s in tripped):
            self.regulator.arm()
        self.regulator.set({ch: 0.0 for ch in kpa})
        self._sleep(self.settle_s)
        self._check(run_id)
        applied = self.regulator.set(kpa)
        self.store.record_event(run_id, "resumed", {
            "step": step, "waypoint": setpoint.waypoint, "reason": reason,
            "suspended_s": round(time.monotonic() - t0, 3)})
        with self._cond:
            self._suspension = None
            if not self._stopping():
                self._state = "running"
        self.store.set_state(run_id, "running")
        return applied

    def _read_while_suspended(self, tripped: list[Suspender]) -> None:
        """One reading of each tripped suspender's signal (a reboot first: connect again; the
        other readings need the bridge back)."""
        now = time.monotonic()
        for suspender in sorted(tripped, key=lambda s: s.watch != "bridge"):
            if suspender.watch == "bridge":
                if self.regulator.lost is not None:
                    try:
                        self.regulator.connect()
                    except Exception as exc:  # noqa: BLE001 - not back yet: read it again
                        log.info("bridge not back yet: %s", exc)
                suspender.observe(0.0 if self.regulator.lost is None else 1.0, now)
                if self.regulator.lost is not None:
                    return
            elif suspender.watch == "digitizer":
                try:
                    suspender.observe(float(np.linalg.norm(self.digitizer.read().tip_m)), now)
                except Exception as exc:  # noqa: BLE001 - a digitizer fault is a bad reading
                    if not _suspends(exc, "digitizer"):
                        raise
                    suspender.observe(float("inf"), now)
            else:
                reading = self.regulator.read()
                suspender.observe(reading.supply_kpa if suspender.watch == "supply" else
                                  self._shortfall(reading.commanded_kpa, reading.kpa), now)

    def _allowed(self, kpa: dict[str, float]) -> dict[str, float]:
        """What any controller's setpoint must be before it is stored and sent: every channel
        the rig drives, within the limits the driver enforces (the arm's, lowered by the rig
        file and the bridge), finite, and never two channels of one of the arm's exclusive
        groups at once (two rotating FREEs of a module twist it against itself). A ValueError
        (the driver's LimitError is one) fails the run, which vents."""
        limits = self.regulator.limits
        missing = [c for c in limits.channels if c not in kpa]
        if missing:
            raise ValueError(f"{missing[0]}_kpa: missing from the setpoint (the rig drives "
                             f"{', '.join(limits.channels)})")
        limits.check(kpa)
        return kpa

    def _measure(self, run_id: int, step: int, setpoint: Setpoint) -> Measurement | None:
        """Settle, then the tip of this setpoint: sampled, typed in, or None when the rig has
        no digitizer (or, manual, where the controller did not ask for one)."""
        if self.manual:
            self._sleep(self.settle_s)
            return self._await_manual(run_id, step, setpoint.waypoint) if setpoint.measure \
                else None
        return self._settle_and_sample(run_id, step, setpoint.waypoint)

    def _pressures(self) -> tuple[dict[str, float], dict[str, float]]:
        """(commanded, measured) kPa as the bridge reports them now."""
        reading = self.regulator.read()
        return dict(reading.commanded_kpa), dict(reading.kpa)

    def _settle_and_sample(self, run_id: int, step: int, waypoint: int) -> Measurement | None:
        """Sample through the settle window; store the mean of the last k samples begun in
        its last k sample periods. A digitizer slower than the rate (the simulated arm of an
        arm without a lattice solves the rod at each read) gives fewer, and is read once more
        past the window if none began in them: never a tip taken as the regulators had only
        begun to move."""
        if self.digitizer is None:
            self._sleep(self.settle_s)
            return None
        window: deque = deque(maxlen=self.samples_per_step)
        sample = None
        period = 1.0 / self.sample_rate_hz
        end = time.monotonic() + self.settle_s
        recent = end - self.samples_per_step * period     # the window's last k periods
        while True:
            started = time.monotonic()
            try:
                sample = self.digitizer.read()
            except Exception as exc:  # noqa: BLE001 - a digitizer fault may be waited out
                if not (_suspends(exc, "digitizer") and self._watching("digitizer")):
                    raise
                self._observe("digitizer", float("inf"))
                continue                # silent, not yet for its hold time: read again
            if sample.frame != "base":
                raise RuntimeError("the digitizer reports tips in its own frame: register it to "
                                   "the arm's base first (br2lab rig register)")
            self._observe("digitizer", float(np.linalg.norm(sample.tip_m)))
            if self._watching("supply"):
                self._observe("supply", self.regulator.read().supply_kpa)
            window.append((started, sample.tip_m))
            now = time.monotonic()
            if now >= end and started >= recent:     # a slow read: once more, settled
                break
            self._sleep(min(period, end - now))
            self._check(run_id)
        self._check(run_id)         # a reading taken after an e-stop is not this step's tip
        window = [tip for t, tip in window if t >= recent]
        tip = tuple(float(v) for v in np.mean(np.asarray(window), axis=0))
        applied, measured = self._pressures()
        self._observe("setpoint", self._shortfall(applied, measured))
        self.store.record_sample(run_id, step=step, waypoint=waypoint, tip_m=tip,
                                 source=sample.source, n_averaged=len(window), raw=list(window),
                                 applied_kpa=applied, measured_kpa=measured)
        return Measurement(step=step, tip_m=tip, samples_m=tuple(window), source=sample.source,
                           applied_kpa=applied, measured_kpa=measured)

    def _await_manual(self, run_id: int, step: int, waypoint: int) -> Measurement:
        with self._cond:
            if step in self._typed:       # typed in before the run got here
                return self._typed[step]
            self._awaiting = (step, waypoint)
        self.store.record_event(run_id, "awaiting_sample", {"step": step, "waypoint": waypoint})
        deadline = None if self.manual_timeout_s is None else time.monotonic() + \
            self.manual_timeout_s
        with self._cond:
            while self._awaiting is not None:
                if self._stopping():
                    raise _Stop(self._stop_reason or f"e-stop: {self._estop_pending}")
                if deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"no tip reading typed in for step {step} within "
                                       f"{self.manual_timeout_s} s")
                self._cond.wait(0.5)
            return self._typed[step]

    def _vent_quietly(self) -> None:
        try:
            self.regulator.vent()
        except Exception as exc:  # noqa: BLE001 - the bridge vents by itself when the host
            log.warning("could not vent after a failed run: %s", exc)  # goes quiet

    def _finish(self, run_id: int, state: str, reason: str, resumable: bool = False) -> None:
        """Store the run's outcome: done, estopped (an e-stop began before it ended, whatever
        raised first), aborted (stopped by the operator), interrupted (``resumable``: a bridge
        that restarted under it, with no suspender to wait it out), or failed (anything
        else)."""
        if state != "done":
            with self._cond:
                if self._faulted:         # set before the e-stop's vent: it is the outcome
                    self._cond.wait_for(lambda: self._estop_pending is None,
                                        timeout=ESTOP_RECORD_WAIT_S)
                    state = "faulted"
                    reason = self._stop_reason if self._estop_pending is None else \
                        f"e-stop: {self._estop_pending}"
        stored = {"done": "done", "faulted": "estopped"}.get(state) or (
            "aborted" if reason.startswith("aborted:") else
            "interrupted" if resumable else "failed")
        try:
            self.store.set_state(run_id, stored, reason)
        except StoreFault as exc:           # kept by the store, written once it can
            log.error("run %d %s (%s), not stored yet: %s", run_id, stored, reason, exc)
        finally:
            with self._cond:
                self._state = state
                self._awaiting = None
                self._cond.notify_all()

