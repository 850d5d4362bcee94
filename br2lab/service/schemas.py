"""Request and response models of the REST API (apart from the planner's and the store's own
types), with the examples the OpenAPI schema shows."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from br2lab.control.calibration import DEFAULT_POINTS, MIN_POINTS
from br2lab.control.feedback import METHODS as FEEDBACK_METHODS
from br2lab.control.planner import ALIAS_SUFFIX, DEFAULT_TOLERANCE_M, MAX_WAYPOINTS
from br2lab.control.policy import POLICY_NAME
from br2lab.physics.arm import LEGACY_ARM, load_arm
from br2lab.physics.model import LOAD_MAX_G
from br2lab.physics.modelfile import NAME_PATTERN

Finite = Annotated[float, Field(allow_inf_nan=False)]
Point = Annotated[list[Finite], Field(min_length=3, max_length=3,
                                      description="[x, y, z] in metres, base frame (Z up)")]
Load = Annotated[float, Field(ge=0.0, le=LOAD_MAX_G, allow_inf_nan=False,
                              description=f"tip load in grams, 0 to {LOAD_MAX_G:g}")]
Method = Literal["policy", "exact", "continuous"]

PAPER_WAYPOINTS = [[0.069418, -0.011553, -0.298296], [0.188424, 0.0, -0.198997],
                   [0.177314, -0.066003, -0.194549], [0.146754, -0.062068, -0.238483]]
"""The paper's Table II waypoints: the nominal model's tips at its 0 g pressures (48.26, 55.15),
(151.68, 0), (158.58, 103.42), (124.1, 124.1) kPa (bend, rot1), to the micrometre (so a run's
report and ``evaluate``'s Table II agree to the digit)."""


class _Strict(BaseModel):
    """A request body: unknown fields refused, and every value of its own JSON type: a
    number is never ``true`` or ``"12"`` (pydantic's lax mode read ``"step": true`` as step 1),
    a boolean never ``1``, an integer never ``2.0``."""

    model_config = ConfigDict(extra="forbid", strict=True)


PolicyName = Annotated[str, Field(max_length=64, pattern=POLICY_NAME.pattern,
                                  description="a policy's name from GET /policies (never a "
                                              "path)")]


ModelName = Annotated[str, Field(max_length=64, pattern=NAME_PATTERN.pattern,
                                 description="a model's name from GET /models (never a path); "
                                             "default: the model in use")]
Tolerance = Annotated[float, Field(ge=1e-4, le=0.1, allow_inf_nan=False,
                                   description="a waypoint is on target when its predicted "
                                               "error is within this, in metres")]
Settle = Annotated[float, Field(ge=0.0, le=60.0, allow_inf_nan=False)]
Label = Annotated[str, Field(max_length=200)]


class FeedbackRequest(_Strict):
    """Close the loop on the measured tip at every waypoint (``br2lab.control.feedback``)."""

    tolerance_m: float = Field(0.002, ge=1e-4, le=0.05, allow_inf_nan=False,
                               description="corrections stop within this of the target")
    max_corrections: int = Field(3, ge=0, le=20, description="at most this many per waypoint")
    method: Literal[FEEDBACK_METHODS] = Field(
        "newton", description="newton: continuous pressures (Gauss-Newton, Broyden); "
                              "policy: the Q-network on the measured tip (lattice steps)")


METHOD_DEFAULT = ("policy, exact or continuous; default: policy on an arm with a pressure "
                  "lattice, continuous on one without (GET /arm's lattice is null)")


class PlanRequest(_Strict):
    waypoints: list[Point] = Field(min_length=1, max_length=MAX_WAYPOINTS)
    load_g: Load = 0.0
    policy: PolicyName | None = None
    method: Method | None = Field(None, description=METHOD_DEFAULT)
    model: ModelName | None = None
    continuous: bool = Field(False, description="finish each waypoint off the lattice, at the "
                                                "pressures whose model tip is nearest it")
    tolerance_m: Tolerance = DEFAULT_TOLERANCE_M

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"waypoints": PAPER_WAYPOINTS, "load_g": 0, "method": "policy"}]})


PLAN_CARRIES = ("load_g", "method", "policy", "model", "continuous", "tolerance_m")
"""What a plan handed in carries itself: not to be given beside it."""


def _plan_numbers(plan: dict[str, Any]) -> dict[str, Any]:
    """The numbers ``Planner.adopt`` reads from a plan handed in, each a JSON number (an
    integer where it counts): it reads them with float() and int(), which took ``true`` as 1
    kPa, ``"12"`` as 12 and a step 1.7 as step 1. Everything else it checks itself."""
    def number(where: str, value: Any, integer: bool = False) -> None:
        ok = (isinstance(value, int) or (isinstance(value, float) and not integer)) and \
            not isinstance(value, bool)
        if not ok:
            kind = "an integer" if integer else "a number"
            raise ValueError(f"{where} = {value!r} must be {kind}")

    for key in ("load_g", "tolerance_m"):
        if key in plan:
            number(key, plan[key])
    for i, step in enumerate(plan.get("steps") or []):
        if isinstance(step, dict):
            for key in ("step", "waypoint"):
                if key in step:
                    number(f"steps.{i}.{key}", step[key], integer=True)
            for key, value in step.items():
                if key.endswith(ALIAS_SUFFIX) and key != "pressures_kpa":
                    number(f"steps.{i}.{key}", value)
            if isinstance(step.get("pressures_kpa"), dict):
                for channel, value in step["pressures_kpa"].items():
                    number(f"steps.{i}.pressures_kpa.{channel}", value)
    for i, waypoint in enumerate(plan.get("waypoints") or []):
        if isinstance(waypoint, dict) and isinstance(waypoint.get("target_m"), list):
            for j, value in enumerate(waypoint["target_m"]):
                number(f"waypoints.{i}.target_m.{j}", value)
    return plan


class RunRequest(_Strict):
    waypoints: list[Point] | None = Field(None, min_length=1, max_length=MAX_WAYPOINTS)
    plan: Annotated[dict[str, Any], AfterValidator(_plan_numbers)] | None = Field(
        None, description="a PressurePlan from POST /plan, run as it is (instead of waypoints)")
    load_g: Load | None = Field(None, description="the tip load planned for: required with "
                                                  "waypoints (the arm moves: no silent 0 g)")
    policy: PolicyName | None = None
    method: Method | None = Field(None, description=METHOD_DEFAULT)
    model: ModelName | None = None
    continuous: bool = False
    tolerance_m: Tolerance = DEFAULT_TOLERANCE_M
    feedback: FeedbackRequest | None = Field(None, description="close the loop on the "
                                                               "measured tip (needs a digitizer)")
    settle_s: Settle | None = Field(
        None, description="seconds to wait after each setpoint (default: the rig file's)")
    label: Label = ""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"waypoints": PAPER_WAYPOINTS, "load_g": 0, "settle_s": 0.5,
                      "label": "Table II, 0 g"}],
        # waypoints (with load, method, policy) or a plan (which carries its own), never both
        "oneOf": [{"required": ["waypoints", "load_g"],
                   "properties": {"waypoints": {"type": "array"}}},
                  {"required": ["plan"], "properties": {"plan": {"type": "object"}},
                   "not": {"anyOf": [{"required": [k]} for k in PLAN_CARRIES]}}]})


class CalibrationRequest(_Strict):
    load_g: Load = Field(description="the load on the tip during the session (0: unloaded)")
    points: int = Field(DEFAULT_POINTS, ge=MIN_POINTS, le=200,
                        description="measured setpoints (poses from below and from above)")
    settle_s: Settle | None = None
    label: Label = ""
    seed: int = Field(0, ge=0, le=2**31 - 1, description="of the design's Sobol sequence")

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"load_g": 0, "points": 36, "label": "calibration, unloaded"}]})


_FIRST, _SECOND = load_arm(LEGACY_ARM).channel_names[:2]   # the examples' channels: the BR²'s

MAX_TIPS = 10_000
"""Setpoints one ``POST /tips`` solves at most (a second or so on the nominal model)."""

Kpa = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class TipsRequest(_Strict):
    """Forward kinematics for experiment scripts: the model's tip at each setpoint."""

    pressures_kpa: list[dict[str, Kpa]] = Field(
        min_length=1, max_length=MAX_TIPS,
        description="setpoints, each {channel: kPa} over the arm's channels (GET /arm); a "
                    "channel not named is vented (0 kPa); each within its limit and its "
                    "exclusive group")
    load_g: Load = 0.0
    model: ModelName | None = None

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra={"examples": [
        {"pressures_kpa": [{_FIRST: 100.0, _SECOND: 60.0}, {_FIRST: 50.0}], "load_g": 0}]})


class TipsOut(BaseModel):
    model: str
    model_hash: str
    arm: str
    load_g: float
    tips_m: list[list[float]] = Field(description="[x, y, z] in metres, base frame, one per "
                                                  "setpoint in order")


class ChannelOut(BaseModel):
    name: str
    kind: str = Field(description="bending, twisting or extending")
    segment: str
    limit_kpa: float = Field(description="the arm's limit (the rig's, GET /health "
                                         "limits_kpa, may be lower)")


class SegmentOut(BaseModel):
    name: str
    length_m: float
    channels: list[str]


class ArmOut(BaseModel):
    name: str
    hash: str = Field(description="the arm's structure hash (a model file names it)")
    description: str
    segments: list[SegmentOut] = Field(description="from the base")
    channels: list[ChannelOut] = Field(description="in the arm's order: the order of every "
                                                   "pressure vector")
    exclusive: list[list[str]] = Field(description="groups never pressurised two at once")
    lattice: dict[str, Any] | None = Field(description="{axes: [{name, channels, count, "
                                                       "max_kpa}]}, or null: the arm plans "
                                                       "off any lattice")


class LoadEstimateRequest(_Strict):
    model: ModelName | None = None
    points: int = Field(7, ge=2, le=7, description="probe poses measured")
    settle_s: Settle | None = None
    label: Label = ""
    load_g: Load | None = Field(None, description="the simulated rig only: the load its arm "
                                                  "carries meanwhile (a real arm carries what "
                                                  "hangs on it, which is what is estimated)")


class ModelRequest(_Strict):
    name: ModelName = Field(description="the new model's name (it must not exist yet)")
    runs: list[Annotated[int, Field(ge=1, le=2**63 - 1, strict=True)]] = Field(
        min_length=1, max_length=50, description="runs whose measured tips the fit uses")
    fit: list[Annotated[str, Field(max_length=64)]] | None = Field(
        None, max_length=40, description="rod parameters to fit (default: the arm's stiffness, "
                                         "FREE laws and every term a real arm adds)")
    pressures: Literal["commanded", "measured"] = "commanded"
    folds: int = Field(5, ge=0, le=20, description="k-fold held-out error (0: none; not 1)")
    base: ModelName | None = Field(None, description="the model to start from (default: the "
                                                     "model in use)")
    acknowledge: bool = Field(False, description="keep a weak fit (every session at one load, "
                                                 "or a parameter whose sd exceeds its value): "
                                                 "its warnings go on its card and its plans; "
                                                 "without, such a fit is a 422 at `acknowledge`")

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"name": "my-arm", "runs": [3]}]})


class _Open(BaseModel):
    """A reply documented by its main fields; it may carry more."""

    model_config = ConfigDict(extra="allow")


class HealthOut(_Open):
    status: str = Field(description="ok; degraded while the run store cannot write (no run "
                                    "starts: `store` says why)")
    store: dict[str, Any] = Field(description="writable, error (why not), kept_writes (outcomes "
                                              "and events waiting to be written)")
    version: str
    rig: str
    rig_connected: bool
    model: str
    model_hash: str
    limits_kpa: dict[str, float]
    load_max_g: float
    max_waypoints: int


class RunOut(_Open):
    id: int
    label: str
    kind: str
    state: str
    reason: str
    load_g: float
    settle_s: float
    meta: dict[str, Any]
    controller: dict[str, Any]


class ReportOut(_Open):
    run_id: int
    kind: str
    state: str
    waypoints: list[dict[str, Any]]
    summary: dict[str, Any]


class ModelCard(_Open):
    name: str
    hash: str
    description: str
    params: dict[str, Any]
    provenance: dict[str, Any]
    in_use: bool = False


class PauseRequest(_Strict):
    reason: str = Field("", max_length=200, description="why the operator paused the run")


class SampleRequest(_Strict):
    tip: Annotated[list[Finite], Field(min_length=3, max_length=3)] = Field(
        description="the measured tip [x, y, z] in `unit`, base frame (Z up)")
    unit: Literal["m", "cm", "mm"] = "m"
    step: int = Field(ge=0, le=2**62, description="the step the reading is of: the one the run "
                                                   "waits at (GET /rig: executor."
                                                   "awaiting_sample.step); any other is a 409")
    frame: Literal["base", "digitizer"] = Field(
        "base", description="digitizer: apply the rig's registration to the base frame")
    confirm: bool = Field(False, description="record it although it is far from the tip the "
                                             "model predicts there, or at the base (otherwise "
                                             "a 422 at `tip` says how far)")

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"tip": [5.83, -3.46, -29.74], "unit": "cm", "step": 0}]})


class EStopReply(BaseModel):
    latched: bool
    vented: bool = Field(description="the bridge confirmed it vented every channel")
    error: str | None = Field(description="why the bridge could not be told (then it vents on "
                                          "its own watchdog)")
    estop_id: int = Field(description="this e-stop's number; GET /rig's latch names it")
    note: str | None = Field(None, description="what in the request was not read (the e-stop "
                                               "was made all the same)")


class ClearRequest(_Strict):
    latch: str | None = Field(description="the latch to release: GET /rig's `latch`, as read "
                                          "by whoever made sure the arm is safe; null when "
                                          "nothing was latched")

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"latch": "3f2a9c01b7d4"}]})


class ErrorReply(BaseModel):
    """401, 403, 404, 409, 413, 503: one message."""

    detail: str


class FieldError(BaseModel):
    loc: list[str | int] = Field(description="where: body, query, path or header, then the "
                                             "field's path")
    msg: str
    type: str


class ValidationReply(BaseModel):
    """422: one entry per invalid field."""

    detail: list[FieldError]


class RunCreated(BaseModel):
    id: int
    state: str
    url: str
    events: str
    warnings: list[str] = Field(default_factory=list, description="in words: what may make the "
                                                                  "run's measurements unsound")


PlanPressures = Annotated[dict[str, float], Field(
    description="{channel: kPa} for every channel of the plan's arm (GET /arm), in its order; "
                "beside it, each channel's pressure again as `<channel>_kpa` (the first waves' "
                "fields: docs/formats.md)")]


class _WithAliases(BaseModel):
    """A step or waypoint: its fields, and the generated ``<channel>_kpa`` aliases."""

    model_config = ConfigDict(extra="allow")


class PlanStepOut(_WithAliases):
    step: int
    waypoint: int
    pressures_kpa: PlanPressures
    predicted_tip_m: list[float]
    kind: Literal["move", "vent", "hold", "approach"]


class WaypointPlanOut(_WithAliases):
    index: int
    target_m: list[float]
    half: str = Field(description="the lattice sheet planned on: the channel of the arm's "
                                  "exclusive axis in use")
    first_step: int
    n_steps: int
    pressures_kpa: PlanPressures
    predicted_tip_m: list[float]
    predicted_error_m: float
    reachable: bool
    nearest_reachable_m: list[float]
    nearest_distance_m: float
    optimal_steps: int = Field(description="the optimum: fewest actions to any lattice point "
                                           "within 1 cm of the target (as Table I)")
    exact_steps: int = Field(description="the exact planner's actions to the nearest point")
    on_target: bool = Field(description="the predicted error is within the plan's tolerance")


class PressurePlanOut(BaseModel):
    load_g: float
    method: str
    policy: str
    policy_hash: str
    model_hash: str
    lattice_hash: str
    waypoints: list[WaypointPlanOut]
    steps: list[PlanStepOut]
    meta: dict[str, Any] = {}
    tolerance_m: float
    warnings: list[str] = Field(description="what the plan misses, in words")


# -- the session queue ----------------------------------------------------------------------

MetaKey = Annotated[str, Field(min_length=1, max_length=40, pattern=r"^[A-Za-z][A-Za-z0-9_.-]*$")]
MetaValue = Annotated[str, Field(max_length=200)] | bool | int | Finite
Meta = Annotated[dict[MetaKey, MetaValue], Field(
    max_length=32, description="the lab's own key/values (up to 32; keys start with a letter)")]


class _QueueItem(_Strict):
    label: Label = ""
    meta: Meta = Field(default_factory=dict)


class QueueRun(_QueueItem):
    kind: Literal["run"]
    request: RunRequest = Field(description="what POST /runs takes")


class QueueCalibration(_QueueItem):
    kind: Literal["calibration"]
    request: CalibrationRequest = Field(description="what POST /calibrations takes")


class QueueLoadEstimate(_QueueItem):
    kind: Literal["load_estimate"]
    request: LoadEstimateRequest = Field(description="what POST /load-estimates takes")


class QueuePrompt(_QueueItem):
    kind: Literal["prompt"]
    text: str = Field(min_length=1, max_length=500, description="what the operator is asked "
                      "to do before the queue goes on (POST /queue/continue)")


QueueItemRequest = Annotated[QueueRun | QueueCalibration | QueueLoadEstimate | QueuePrompt,
                             Field(discriminator="kind")]


class QueueStart(_Strict):
    ignore_failures: bool = Field(False, description="go on past an item that failed (it is "
                                  "marked failed) instead of stopping the queue; an e-stop "
                                  "stops it whatever this says")


class QueueStop(_Strict):
    abort: bool = Field(False, description="abort the item's run now, instead of letting it "
                                           "finish")


class QueueMove(_Strict):
    position: int = Field(ge=0, le=10_000, description="its place among the pending items, "
                                                       "from 0")
