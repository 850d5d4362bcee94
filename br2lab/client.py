"""A small Python client of the br2lab service, for experiment scripts.

    from br2lab.client import Client
    lab = Client("http://127.0.0.1:8000", token="...")       # the token the server printed
    plan = lab.plan([[0.07, -0.01, -0.30]], load_g=6)          # dry run, no hardware
    run_id = lab.run([[0.07, -0.01, -0.30]], load_g=6, label="pilot")
    lab.wait(run_id, progress=print_progress)                   # one line per step
    print(lab.report(run_id, format="md"))

The second wave's loop in the same words (``docs/sim-to-real.md``):

    cal = [lab.calibrate(0), lab.calibrate(12)]                 # unloaded, then 12 g hung on
    for run_id in cal:
        lab.wait(run_id, progress=print_progress)
    card = lab.fit_model("my-arm", cal)                         # least squares, k-fold error
    load = lab.estimate_load(model="my-arm")["load_estimate_g"]  # g (and load_estimate_sd_g)
    run_id = lab.run(waypoints, load, model="my-arm", feedback={})  # closed on the measured tip

Errors from the service raise ``ApiError`` whose message names the field the service named.
"""

from __future__ import annotations

import json
import numbers
from collections.abc import Callable, Iterator
from typing import Any

import httpx

from br2lab.runs.store import END_STATES


class ApiError(RuntimeError):
    """A 4xx/5xx reply; ``status`` and ``detail`` are the service's."""

    def __init__(self, status: int, detail: Any):
        self.status, self.detail = status, detail
        if isinstance(detail, list):
            text = "; ".join(f"{'.'.join(str(p) for p in d.get('loc', [])[1:]) or 'body'}: "
                             f"{d.get('msg', '')}" for d in detail)
        else:
            text = str(detail)
        super().__init__(f"HTTP {status}: {text}")


class Client:
    def __init__(self, base_url: str = "http://127.0.0.1:8000", token: str | None = None,
                 timeout_s: float = 30.0):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(base_url=base_url, headers=headers, timeout=timeout_s)

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _call(self, method: str, path: str, **kwargs) -> Any:
        reply = self.http.request(method, path, **kwargs)
        if reply.status_code >= 400:
            try:
                detail = reply.json().get("detail", reply.text)
            except ValueError:
                detail = reply.text
            raise ApiError(reply.status_code, detail)
        if reply.headers.get("content-type", "").startswith("application/json"):
            return reply.json()
        return reply.text

    # -- reading -----------------------------------------------------------------------------

    def health(self) -> dict:
        return self._call("GET", "/health")

    def policies(self) -> list[dict]:
        return self._call("GET", "/policies")

    def rig(self) -> dict:
        return self._call("GET", "/rig")

    def get_run(self, run_id: int) -> dict:
        return self._call("GET", f"/runs/{run_id}")

    def runs(self, limit: int = 100) -> list[dict]:
        return self._call("GET", "/runs", params={"limit": limit})

    def report(self, run_id: int, format: str = "json") -> Any:
        return self._call("GET", f"/runs/{run_id}/report", params={"format": format})

    def compare(self, run_ids, format: str = "json") -> Any:
        """Several runs side by side (one per load, as the paper's Table II)."""
        return self._call("GET", "/reports", params={
            "runs": ",".join(str(int(r)) for r in run_ids), "format": format})

    def export(self, run_id: int, format: str = "json") -> Any:
        """Everything stored for the run; ``format="hdf5"`` gives the file's bytes."""
        if format == "hdf5":
            reply = self.http.get(f"/runs/{run_id}/export", params={"format": format})
            if reply.status_code >= 400:
                raise ApiError(reply.status_code, reply.json().get("detail", reply.text))
            return reply.content
        return self._call("GET", f"/runs/{run_id}/export", params={"format": format})

    def models(self) -> list[dict]:
        return self._call("GET", "/models")

    def model(self, name: str) -> dict:
        """A model's card: parameters with units, provenance, a fit's residuals."""
        return self._call("GET", f"/models/{name}")

    def arm(self) -> dict:
        """The arm of the model in use: channels (name, kind, segment, limit), segments,
        exclusive groups, lattice; pressures everywhere are ``{channel: kPa}`` by these names."""
        return self._call("GET", "/arm")

    def tips(self, pressures_kpa, load_g: float = 0.0, model: str | None = None) -> list:
        """The model's tips ``[[x, y, z], ...]`` in metres at setpoints ``[{channel: kPa},
        ...]`` (a channel not named is vented), one request for up to 10 000."""
        body = {"pressures_kpa": [dict(p) for p in pressures_kpa], "load_g": load_g} | \
            _given(model=model)
        return self._call("POST", "/tips", json=body)["tips_m"]

    def workspace(self, load_g: float = 0.0, model: str | None = None) -> dict:
        return self._call("GET", "/workspace", params=_given(load_g=load_g, model=model))

    def backbone(self, pressures_kpa: dict[str, float] | None = None, load_g: float = 0.0,
                 model: str | None = None, **channel_kpa: float) -> dict:
        """The arm's centreline at one setpoint: ``{channel: kPa}`` (a channel not named is
        vented), or the channels as ``<channel>_kpa`` keywords (``bend_kpa=100`` on the
        BR²)."""
        given = {f"{c}_kpa": float(v) for c, v in (pressures_kpa or {}).items()} | channel_kpa
        return self._call("GET", "/backbone", params=given | _given(load_g=load_g, model=model))

    # -- planning and running ----------------------------------------------------------------

    def plan(self, waypoints_m, load_g: float = 0.0, *, method: str | None = None,
             policy: str | None = None, model: str | None = None, continuous: bool = False,
             tolerance_m: float | None = None) -> dict:
        """A dry run; each waypoint says whether it is ``on_target`` within ``tolerance_m``."""
        body = {"waypoints": _points(waypoints_m), "load_g": load_g,
                "continuous": continuous} | _given(method=method, policy=policy, model=model,
                                                   tolerance_m=tolerance_m)
        return self._call("POST", "/plan", json=body)

    def run(self, waypoints_m=None, load_g: float | None = None, *, plan: dict | None = None,
            method: str | None = None, policy: str | None = None, model: str | None = None,
            continuous: bool = False, tolerance_m: float | None = None,
            feedback: dict | None = None, settle_s: float | None = None,
            label: str = "") -> int:
        """Start a run of waypoints at the load they are planned for (or of a plan from
        ``plan()``, which carries its own); returns its id. ``feedback`` (``{}`` for the
        defaults, or ``tolerance_m``, ``max_corrections``, ``method``) closes the loop on the
        measured tip."""
        if plan is None and load_g is None:
            raise ValueError("load_g: give the load the waypoints are planned for (0 for none)")
        body: dict[str, Any] = {"label": label} | _given(settle_s=settle_s, feedback=feedback)
        if plan is not None:          # a plan carries its own load, method, policy and model
            body["plan"] = plan
        else:
            body |= {"waypoints": _points(waypoints_m), "load_g": load_g,
                     "continuous": continuous} | _given(method=method, policy=policy,
                                                        model=model, tolerance_m=tolerance_m)
        return int(self._call("POST", "/runs", json=body)["id"])

    def calibrate(self, load_g: float, *, points: int | None = None,
                  settle_s: float | None = None, label: str = "", seed: int = 0) -> int:
        """Start a calibration session with ``load_g`` on the tip; returns its run id."""
        body = {"load_g": load_g, "label": label, "seed": seed} | _given(
            points=points, settle_s=settle_s)
        return int(self._call("POST", "/calibrations", json=body)["id"])

    def fit_model(self, name: str, runs, *, fit: list[str] | None = None,
                  pressures: str = "commanded", folds: int = 5,
                  base: str | None = None) -> dict:
        """Fit a new model to the measured tips of ``runs``; its card (blocks for the fit,
        seconds)."""
        body = {"name": name, "runs": [int(r) for r in runs], "pressures": pressures,
                "folds": folds} | _given(fit=fit, base=base)
        return self._call("POST", "/models", json=body, timeout=httpx.Timeout(600.0))

    def start_load_estimate(self, *, model: str | None = None, points: int | None = None,
                            settle_s: float | None = None, label: str = "",
                            sim_load_g: float | None = None) -> int:
        """Start the load-estimate probe poses; returns the run id (``estimate_load`` waits)."""
        body = {"label": label} | _given(model=model, points=points, settle_s=settle_s,
                                         load_g=sim_load_g)
        return int(self._call("POST", "/load-estimates", json=body)["id"])

    def estimate_load(self, *, model: str | None = None, points: int | None = None,
                      settle_s: float | None = None, label: str = "",
                      sim_load_g: float | None = None,
                      progress: Callable[[str, dict], None] | None = None) -> dict:
        """Run the load-estimate probe poses, wait for them and return the report (its
        ``load_estimate_g`` and ``load_estimate_sd_g``). ``sim_load_g``: on the simulated rig
        only, what its arm carries meanwhile."""
        run_id = self.start_load_estimate(model=model, points=points, settle_s=settle_s,
                                          label=label, sim_load_g=sim_load_g)
        run = self.wait(run_id, progress=progress)
        if run["state"] != "done":
            raise ApiError(409, f"load estimate run {run_id} {run['state']}: {run['reason']}")
        return self.report(run_id)

    def events(self, run_id: int, after: int = 0) -> Iterator[tuple[int | None, str, dict]]:
        """(id, kind, data) of each event of the run, live, until the stream ends."""
        with self.http.stream("GET", f"/runs/{run_id}/events", params={"after": after},
                              timeout=httpx.Timeout(None, connect=10.0)) as reply:
            if reply.status_code >= 400:
                reply.read()
                raise ApiError(reply.status_code, reply.json().get("detail"))
            event_id, kind, data = None, "message", ""
            for line in reply.iter_lines():
                if not line:
                    if data:
                        yield event_id, kind, json.loads(data)
                    event_id, kind, data = None, "message", ""
                elif line.startswith("id:"):
                    event_id = int(line[3:].strip())
                elif line.startswith("event:"):
                    kind = line[6:].strip()
                elif line.startswith("data:"):
                    data += line[5:].strip()

    def wait(self, run_id: int, progress: Callable[[str, dict], None] | None = None) -> dict:
        """Follow the run's events until it ends (resuming if the stream drops); the run."""
        after = 0
        while True:
            try:
                for event_id, kind, data in self.events(run_id, after):
                    after = event_id or after
                    if progress is not None and kind != "end":
                        progress(kind, data)
            except httpx.TransportError:
                pass
            run = self.get_run(run_id)
            if run["state"] in END_STATES:
                return run

    def add_sample(self, run_id: int, tip, *, step: int, unit: str = "m",
                   confirm: bool = False) -> dict:
        """A reading typed in for ``step``, the step the run waits at (``rig()["executor"]
        ["awaiting_sample"]["step"]``, or the ``awaiting_sample`` event's); another step is an
        ApiError 409 naming it. A reading far from the tip the model predicts there (or at the
        base) is an ApiError 422 whose ``detail[0]["type"]`` is ``implausible_reading`` and
        whose message says how far: send it again with ``confirm=True`` if it is right."""
        return self._call("POST", f"/runs/{run_id}/samples",
                          json={"tip": _numbers(tip), "unit": unit, "step": step,
                                "confirm": confirm})

    def abort(self, run_id: int) -> dict:
        return self._call("POST", f"/runs/{run_id}/abort")

    def pause(self, run_id: int, reason: str = "") -> dict:
        return self._call("POST", f"/runs/{run_id}/pause", json={"reason": reason})

    def resume(self, run_id: int) -> dict:
        return self._call("POST", f"/runs/{run_id}/resume")

    # -- the session queue (GET /queue) ---------------------------------------------------

    def queue(self) -> dict:
        """The queue's state, the item under way, the pending items and the ended ones."""
        return self._call("GET", "/queue")

    def queue_add(self, item: dict) -> dict:
        """Add ``{"kind": "run" | "calibration" | "load_estimate", "request": {...}}`` (what
        the kind's route takes) or ``{"kind": "prompt", "text": ...}``, with ``label``/``meta``."""
        return self._call("POST", "/queue", json=item)

    def queue_remove(self, item_id: int) -> None:
        self._call("DELETE", f"/queue/items/{item_id}")

    def queue_move(self, item_id: int, position: int) -> list[dict]:
        return self._call("POST", f"/queue/items/{item_id}/move", json={"position": position})

    def queue_start(self, ignore_failures: bool = False) -> dict:
        return self._call("POST", "/queue/start", json={"ignore_failures": ignore_failures})

    def queue_stop(self, abort: bool = False) -> dict:
        return self._call("POST", "/queue/stop", json={"abort": abort})

    def queue_continue(self) -> dict:
        """The operator did what the queue's prompt asked."""
        return self._call("POST", "/queue/continue")

    def estop(self, reason: str = "emergency stop") -> dict:
        """Vent and latch (no token needed)."""
        return self._call("POST", "/estop", json={"reason": reason})

    def clear_fault(self, latch: str | None) -> dict:
        """Release ``latch``: the ``latch`` of ``rig()``, read once the arm is known safe (a
        newer e-stop or fault than that one is not released: ApiError 409)."""
        return self._call("POST", "/rig/clear", json={"latch": latch})


def _points(waypoints_m) -> list[list[float]]:
    return [_numbers(w) for w in waypoints_m]


def _numbers(values) -> list[float]:
    """Floats of ``values``, refusing what only float() would take for a number (``True`` is 1,
    ``"12"`` is 12): the service would refuse them too, after a round trip."""
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise ValueError(f"{v!r} is not a number")
        out.append(float(v))
    return out


def _given(**fields) -> dict[str, Any]:
    """The fields that were given: the service's defaults stand for the others."""
    return {k: v for k, v in fields.items() if v is not None}


def _setpoint_kpa(data: dict) -> dict[str, float]:
    """A setpoint event's pressures by channel: its ``pressures_kpa``, or (a service of the
    first waves) its ``<channel>_kpa`` fields."""
    if isinstance(data.get("pressures_kpa"), dict):
        return data["pressures_kpa"]
    return {k.removesuffix("_kpa"): v for k, v in data.items()
            if k.endswith("_kpa") and isinstance(v, (int, float))}


def describe(kind: str, data: dict, goal: str = "waypoint") -> str | None:
    """One line a person reads for an event of a run's stream (None for ones not worth it);
    ``goal``: what a setpoint's ``waypoint`` counts (a session's are designed poses)."""
    if kind == "state":
        return f"state {data['state']}" + (f": {data['reason']}" if data.get("reason") else "")
    if kind == "setpoint":
        kpa = " ".join(f"{k} {v:.1f}" for k, v in _setpoint_kpa(data).items())
        return (f"step {data['step'] + 1} ({goal} {data['waypoint'] + 1}, {data['kind']}): "
                f"{kpa} kPa")
    if kind == "sample":
        x, y, z = (100 * v for v in data["tip_m"])
        return f"  tip ({x:.2f}, {y:.2f}, {z:.2f}) cm from {data['source']}"
    if kind == "awaiting_sample":
        return (f"  waiting for a digitizer reading at step {data['step'] + 1} "
                f"(POST /runs/<id>/samples)")
    if kind == "fault":
        return f"FAULT {data.get('reason') or data}"
    return None


def print_progress(kind: str, data: dict, goal: str = "waypoint") -> None:
    """``wait(run_id, progress=print_progress)``: the run's events as readable lines."""
    line = describe(kind, data, goal)
    if line is not None:
        print(line, flush=True)


EXIT_UNREACHABLE = 3
"""``br2lab session``'s exit status when the service cannot be reached (down, wrong --url)."""
EXIT_TOKEN_REFUSED = 4
"""... and when it refuses the token (HTTP 401 or 403)."""


def _unusable(exc: Exception, url: str) -> tuple[str, int] | None:
    """What a command that talks to the service says, and exits with, when it cannot use it
    (None: another error, reported as it is)."""
    if isinstance(exc, httpx.TransportError):
        return (f"cannot reach the service at {url} ({type(exc).__name__}): is `br2lab serve` "
                "running there? (--url, $BR2LAB_URL)", EXIT_UNREACHABLE)
    if isinstance(exc, ApiError) and exc.status in (401, 403):
        return (f"the service at {url} refused the token (HTTP {exc.status}): give the one it "
                "printed at start (--token, $BR2LAB_TOKEN, or --data-dir for its data "
                "folder's)", EXIT_TOKEN_REFUSED)
    return None


# -- ``br2lab session``: the service's sessions from the shell -----------------------------------

def _token(args) -> str:
    if args.token:
        return args.token
    import os
    from pathlib import Path

    from br2lab.runs.store import TOKEN_FILE, default_data_dir

    if os.environ.get("BR2LAB_TOKEN"):
        return os.environ["BR2LAB_TOKEN"]
    path = Path(args.data_dir) if args.data_dir else default_data_dir()
    try:
        return (path / TOKEN_FILE).read_text().strip()
    except OSError:
        raise ValueError(f"--token: give the service's token (or BR2LAB_TOKEN); there is none in "
                         f"the data folder {path}") from None


def cmd_session(args) -> int:
    """Start a calibration session or a load estimate on a running service and follow it.

    Exit status: 0 done, 1 the run ended otherwise, 2 bad input (named), 3 the service cannot
    be reached, 4 it refused the token; each with one line, never a traceback."""
    import sys

    try:
        return _session(args)
    except (httpx.TransportError, ApiError) as exc:
        unusable = _unusable(exc, args.url)
        if unusable is None:
            raise ValueError(str(exc)) from None
        print(f"br2lab session: error: {unusable[0]}", file=sys.stderr)
        return unusable[1]


def _session(args) -> int:
    def progress(kind: str, data: dict) -> None:
        print_progress(kind, data, goal="pose")

    with Client(args.url, token=_token(args)) as lab:
        if args.session == "calibration":
            run_id = lab.calibrate(args.load_g, points=args.points, settle_s=args.settle,
                                   label=args.label)
        else:
            run_id = lab.start_load_estimate(model=args.model, points=args.points,
                                             settle_s=args.settle, label=args.label)
        print(f"run {run_id} started ({args.url}/runs/{run_id})", flush=True)
        run = lab.wait(run_id, progress=progress)
        if run["state"] != "done":
            print(f"run {run_id} {run['state']}: {run['reason']}")
            return 1
        if args.session == "calibration":
            print(f"run {run_id} done: fit it with POST /models {{\"name\": …, \"runs\": "
                  f"[{run_id}, …]}} or br2lab calibrate --runs {run_id},… --out models/NAME.json")
        else:
            report = lab.report(run_id)
            print(f"load estimate: {report['load_estimate_g']:.2f} ± "
                  f"{report['load_estimate_sd_g']:.2f} g (run {run_id})")
    return 0


def cmd_resume(args) -> int:
    """Resume a paused run, or an interrupted open-loop run from the waypoint after its last
    completed one (its setpoints and samples kept), on a running service, and follow it."""
    with Client(args.url, token=_token(args)) as lab:
        try:
            lab.resume(args.run_id)
            print(f"run {args.run_id} resumed ({args.url}/runs/{args.run_id})", flush=True)
            run = lab.wait(args.run_id, progress=print_progress)
        except ApiError as exc:
            raise ValueError(str(exc)) from None
        except httpx.TransportError as exc:
            raise ValueError(f"--url: the service at {args.url} did not answer ({exc})") from None
    print(f"run {args.run_id} {run['state']}" + (f": {run['reason']}" if run["reason"] else ""))
    return 0 if run["state"] == "done" else 1


def cmd_queue(args) -> int:
    """The session queue of a running service: list it, add items (a JSON file of one item or
    a list, or a prompt), start, stop, go on after a prompt, remove or move a pending item."""
    with Client(args.url, token=_token(args)) as lab:
        try:
            if args.action == "add":
                items = [{"kind": "prompt", "text": args.prompt}] if args.prompt else \
                    _items_file(args.file)
                for item in items:
                    added = lab.queue_add(item)
                    print(f"item {added['id']} ({added['kind']}) added", flush=True)
            elif args.action == "start":
                lab.queue_start(args.ignore_failures)
            elif args.action == "stop":
                lab.queue_stop(args.abort)
            elif args.action == "continue":
                lab.queue_continue()
            elif args.action == "remove":
                lab.queue_remove(args.item)
            elif args.action == "move":
                lab.queue_move(args.item, args.position)
            _print_queue(lab.queue())
        except ApiError as exc:
            raise ValueError(str(exc)) from None
        except httpx.TransportError as exc:
            raise ValueError(f"--url: the service at {args.url} did not answer ({exc})") from None
    return 0


def _items_file(path: str | None) -> list[dict]:
    import json

    if not path:
        raise ValueError("queue add: give a JSON file of items, or --prompt TEXT")
    try:
        with open(path, encoding="utf-8") as f:
            data = json.loads(f.read(1 << 20))
    except (OSError, ValueError) as exc:
        raise ValueError(f"queue add {path}: {exc}") from None
    items = data if isinstance(data, list) else [data]
    if not all(isinstance(i, dict) for i in items):
        raise ValueError(f"queue add {path}: an item is a JSON object, or a list of them")
    return items


def _print_queue(status: dict) -> None:
    line = f"queue {status['state']}" + (f": {status['reason']}" if status["reason"] else "")
    print(line)

    def show(item: dict) -> str:
        what = item["request"].get("text") if item["kind"] == "prompt" else item["label"]
        run = f", run {item['run_id']}" if item.get("run_id") else ""
        why = f": {item['reason']}" if item.get("reason") else ""
        return f"  {item['id']:>4} {item['kind']:<13} {item['state']:<8} {what or ''}{run}{why}"

    for title, items in (("now", [status["current"]] if status["current"] else []),
                         ("pending", status["pending"]), ("ended", status["history"][:10])):
        if items:
            print(title)
            for item in items:
                print(show(item))


def _service_args(q, os) -> None:
    q.add_argument("--url", default=os.environ.get("BR2LAB_URL", "http://127.0.0.1:8000"),
                   help="the service (default $BR2LAB_URL or http://127.0.0.1:8000)")
    q.add_argument("--token", help="its token (default $BR2LAB_TOKEN, else the data folder's)")
    q.add_argument("--data-dir", metavar="DIR", help="the service's data folder, for its token")


def add_commands(sub) -> None:
    import os

    p = sub.add_parser("session", help="run a calibration session or a load estimate on a "
                                       "running service, following its progress",
                       description=cmd_session.__doc__)
    kinds = p.add_subparsers(dest="session", required=True, metavar="SESSION")
    cal = kinds.add_parser("calibration", help="designed poses from both directions, measured")
    cal.add_argument("--load", dest="load_g", type=float, required=True,
                     help="the load hung on the tip during the session, in grams (0: none)")
    est = kinds.add_parser("load-estimate", help="probe poses; prints the load on the tip")
    est.add_argument("--model", help="the fitted model to estimate with (default: the "
                                     "service's model in use)")
    for q in (cal, est):
        q.add_argument("--points", type=int, help="measured poses (default: the service's)")
        q.add_argument("--settle", type=float, help="seconds after each setpoint (default: the "
                                                    "rig file's)")
        q.add_argument("--label", default="", help="the run's label")
        _service_args(q, os)
        q.set_defaults(func=cmd_session)
    r = sub.add_parser("resume", help="resume a paused or an interrupted run on a running "
                                      "service, following its progress",
                       description=cmd_resume.__doc__)
    r.add_argument("run_id", type=int, help="the run")
    _service_args(r, os)
    r.set_defaults(func=cmd_resume)
    q = sub.add_parser("queue", help="the session queue of a running service: list, add, "
                                     "start, stop, continue, remove, move",
                       description=cmd_queue.__doc__)
    actions = q.add_subparsers(dest="action", required=True, metavar="ACTION")
    actions.add_parser("list", help="the queue's state and items")
    add = actions.add_parser("add", help="items from a JSON file, or a prompt")
    add.add_argument("file", nargs="?", help="a JSON item or list of items (GET /docs: "
                                             "POST /queue)")
    add.add_argument("--prompt", help="a prompt for the operator, e.g. 'hang 6 g on the tip'")
    start = actions.add_parser("start", help="start the pending items")
    start.add_argument("--ignore-failures", action="store_true",
                       help="go on past a failed item (an e-stop stops the queue anyway)")
    stop = actions.add_parser("stop", help="start no further item")
    stop.add_argument("--abort", action="store_true", help="abort the item's run now")
    actions.add_parser("continue", help="the prompt's task is done: go on")
    rm = actions.add_parser("remove", help="remove a pending item")
    rm.add_argument("item", type=int)
    mv = actions.add_parser("move", help="put a pending item at a place (from 0)")
    mv.add_argument("item", type=int)
    mv.add_argument("position", type=int)
    for a in actions.choices.values():
        _service_args(a, os)
        a.set_defaults(func=cmd_queue)
