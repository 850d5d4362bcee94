"""Controllers: what a run does next, given what the last setpoint did and what was measured.

The executor (``br2lab.runs.executor``) is one loop for every kind of run: it asks its
controller for the first setpoint, applies it, waits, measures the tip, and hands the
measurement back for the next one, until the controller says it is done::

    setpoint = controller.first()
    while setpoint is not None:
        apply, settle, measure -> measurement (or None where nothing was measured)
        setpoint = controller.next(setpoint, measurement)

Open loop (``OpenLoop``, the paper's runs) replays a ``PressurePlan`` step by step and ignores
the measurements; feedback, calibration and load estimation are controllers of the same shape.
A controller never talks to hardware and never sleeps: it is plain arithmetic that tests can
drive with made-up measurements, and every setpoint it returns is checked against the limits
again by the executor's driver and by the bridge.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from br2lab.control.planner import PressurePlan

SETPOINT_KINDS = ("move", "vent", "hold", "correction", "calibration", "probe", "approach")
"""move/vent/hold: a plan's steps; correction: feedback; calibration and probe: the designed
setpoints of calibration and load-estimation runs; approach: a setpoint on the way that fixes
the side a FREE's play holds from (its tip is not data)."""


@dataclass(frozen=True)
class Setpoint:
    """One setpoint a controller asks for, with what the run store keeps about it."""

    kpa: dict[str, float]
    """bend, rot1, rot2 in kPa."""
    waypoint: int
    kind: str = "move"
    plan_step: int | None = None
    """The plan's step this carries out (None for setpoints the plan does not have)."""
    measure: bool = False
    """The controller needs the tip measured here to go on (with a manual digitizer, the run
    waits for the operator's reading at such setpoints only)."""
    predicted_tip_m: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.kind not in SETPOINT_KINDS:
            raise ValueError(f"kind must be one of {', '.join(SETPOINT_KINDS)}, got {self.kind!r}")


@dataclass(frozen=True)
class Measurement:
    """The tip measured after a setpoint settled, and the pressures behind it."""

    step: int
    """The run's step (its count of setpoints sent) the measurement belongs to."""
    tip_m: tuple[float, float, float]
    """The mean of ``samples_m``, in the arm's base frame."""
    samples_m: tuple[tuple[float, float, float], ...]
    source: str
    applied_kpa: dict[str, float] = field(default_factory=dict)
    """What the DAC commanded when the tip was taken (a slew limit may still be ramping)."""
    measured_kpa: dict[str, float] = field(default_factory=dict)
    """What the regulators reported reaching (the ITV monitor or the twin), empty if unknown."""

    @property
    def reached_kpa(self) -> dict[str, float]:
        """The best knowledge of the pressures at the tip: measured where the regulators
        report it, else commanded."""
        return {**self.applied_kpa, **self.measured_kpa}


class Controller(Protocol):
    """A run's decision maker (see the module docstring)."""

    kind: str
    """Stored with the run: open_loop | feedback | calibration | load_estimate."""

    def settings(self) -> dict[str, Any]: ...
    def first(self) -> Setpoint | None: ...
    def next(self, done: Setpoint, measurement: Measurement | None) -> Setpoint | None: ...


class OpenLoop:
    """The plan's steps in order, whatever is measured: the paper's open-loop run."""

    kind = "open_loop"

    def __init__(self, plan: PressurePlan, arm=None):
        """``arm``: the plan's model's arm (its limits and exclusive groups; the BR²'s by
        default, as ``PressurePlan.check_limits``)."""
        plan.check_limits(arm)
        self.plan = plan
        self._ends = {w.last_step for w in plan.waypoints}

    def settings(self) -> dict[str, Any]:
        return {}

    def first(self) -> Setpoint | None:
        return self.setpoint(0)

    def next(self, done: Setpoint, measurement: Measurement | None) -> Setpoint | None:
        return self.setpoint(done.plan_step + 1)

    def setpoint(self, i: int) -> Setpoint | None:
        """The plan's step ``i`` as a setpoint (None past the last)."""
        if i >= len(self.plan.steps):
            return None
        step = self.plan.steps[i]
        return Setpoint(kpa=step.kpa, waypoint=step.waypoint, kind=step.kind, plan_step=i,
                        measure=i in self._ends, predicted_tip_m=step.predicted_tip_m)


class Designed:
    """A run over a fixed list of designed setpoints, in order, whatever is measured: the base
    of calibration sessions and load-estimate probes (which fit from the stored run after)."""

    kind = "designed"
    setpoints: list[Setpoint]

    def first(self) -> Setpoint | None:
        self._next = 1
        return self.setpoints[0] if self.setpoints else None

    def next(self, done: Setpoint, measurement: Measurement | None) -> Setpoint | None:
        """The next in the list (a pose may appear twice: counted, not looked up)."""
        i, self._next = self._next, self._next + 1
        return self.setpoints[i] if i < len(self.setpoints) else None
