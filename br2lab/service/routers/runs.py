"""Runs: start them (a plan, a calibration session, a load estimate), follow them, control
them, type readings into them, and report and export what they measured."""

from __future__ import annotations

import asyncio
from typing import Annotated, Literal

from fastapi import APIRouter, Header, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, PlainTextResponse, Response, StreamingResponse

from br2lab.runs.report import render_comparison, render_csv, render_markdown
from br2lab.service import starts
from br2lab.service.deps import AUTH, GET, LabDep, RunId, replies, sse, text_200
from br2lab.service.lab import ImplausibleReading
from br2lab.service.schemas import (
    CalibrationRequest,
    LoadEstimateRequest,
    PauseRequest,
    ReportOut,
    RunCreated,
    RunOut,
    RunRequest,
    SampleRequest,
)

router = APIRouter(tags=["runs"])

SSE_POLL_S = 0.05
SSE_KEEPALIVE_S = 15.0
STARTS = replies(401, 403, 409, 413, 503)


def _created(lab, run_id: int) -> dict:
    run = lab.get_run(run_id)
    return {"id": run_id, "state": run["state"], "url": f"/runs/{run_id}",
            "events": f"/runs/{run_id}/events",
            "warnings": run.get("meta", {}).get("warnings", [])}


@router.post("/runs", status_code=202, response_model=RunCreated, dependencies=AUTH,
             responses=STARTS)
def create_run(body: RunRequest, lab: LabDep):
    """Plan (or take a given plan) and run it on the rig, open loop or with ``feedback`` on
    the measured tip; 409 while another run holds the rig or a fault is latched."""
    return _created(lab, starts.start_run(lab, body))


@router.post("/calibrations", status_code=202, response_model=RunCreated, dependencies=AUTH,
             responses=STARTS)
def start_calibration(body: CalibrationRequest, lab: LabDep):
    """A calibration session: an ordinary run (events, pause, abort, e-stop) over designed
    setpoints spread over both halves, each pose approached from below and from above. With a
    manual digitizer it asks for a reading at every measured point (``GET /rig``). Fit a model
    to it with ``POST /models``."""
    return _created(lab, starts.start_calibration(lab, body))


@router.post("/load-estimates", status_code=202, response_model=RunCreated,
             dependencies=AUTH, responses=STARTS)
def start_load_estimate(body: LoadEstimateRequest, lab: LabDep):
    """A short run over strongly bent probe poses; its report carries ``load_estimate_g``
    and ``load_estimate_sd_g``, fitted from the measured sag with the model in use."""
    return _created(lab, starts.start_load_estimate(lab, body))


@router.get("/runs", response_model=list[RunOut], responses=GET)
def list_runs(lab: LabDep, limit: Annotated[int, Query(ge=1, le=1000)] = 100,
              offset: Annotated[int, Query(ge=0, le=2**62)] = 0):
    """Runs, newest first, without their plans."""
    return JSONResponse(lab.list_runs(limit, offset))


@router.get("/runs/{run_id}", response_model=RunOut, responses=replies(404, 503))
def get_run(run_id: RunId, lab: LabDep):
    """A run with its plan and counts."""
    return Response(lab.run_json(run_id), media_type="application/json")   # made in a worker


@router.get("/runs/{run_id}/events",
            responses=replies(404, 503) | {200: {"content": {"text/event-stream": {}}}})
async def run_events(run_id: RunId, request: Request, lab: LabDep,
                     last_event_id: Annotated[int, Header(   # no null: a header is text
                         ge=0, le=2**62, description="resume after this event id")] = None,
                     after: Annotated[int | None, Query(ge=0, le=2**62)] = None):
    """Server-Sent Events: every state change, setpoint and sample of the run, resumable
    with ``Last-Event-ID`` (or ``?after=``). The stream ends after the run has ended."""
    await run_in_threadpool(lab.get_run, run_id)
    cursor = last_event_id if last_event_id is not None else (after or 0)

    async def stream():
        nonlocal cursor
        quiet = 0.0
        yield "retry: 1000\n\n"
        while True:
            events = await run_in_threadpool(lab.events, run_id, cursor)
            for e in events:
                cursor = e.id
                yield sse(e)
            if events:
                quiet = 0.0
                continue
            if await run_in_threadpool(lab.run_ended, run_id):
                # the final state event may have been written since the read above
                for e in await run_in_threadpool(lab.events, run_id, cursor):
                    cursor = e.id
                    yield sse(e)
                yield "event: end\ndata: {}\n\n"
                return
            if await request.is_disconnected():
                return
            await asyncio.sleep(SSE_POLL_S)
            quiet += SSE_POLL_S
            if quiet >= SSE_KEEPALIVE_S:
                quiet = 0.0
                yield ": keep-alive\n\n"

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


CONTROL = {"dependencies": AUTH, "responses": replies(401, 403, 404, 409, 413, 503),
           "response_model": RunOut,
           "description": "Takes effect at the run's next check (within a settle period): the "
                          "reply's state may still be the old one; the event stream says when "
                          "it changed."}


@router.post("/runs/{run_id}/abort", summary="Abort a live run", **CONTROL)
def abort_run(run_id: RunId, lab: LabDep):
    return lab.control(run_id, "abort")


@router.post("/runs/{run_id}/pause", summary="Pause a live run", **CONTROL)
def pause_run(run_id: RunId, lab: LabDep, body: PauseRequest | None = None):
    """The operator's pause, with the reason the run shows while paused (``reason``; stored
    as the run's reason and in its ``state`` event). A suspension and an e-stop are apart."""
    return lab.control(run_id, "pause", body.reason if body else "")


@router.post("/runs/{run_id}/resume", summary="Resume a paused or an interrupted run", **CONTROL)
def resume_run(run_id: RunId, lab: LabDep):
    """A paused run goes on. An interrupted open-loop run (the service stopped, the bridge
    restarted) starts again at the waypoint after its last completed one, keeping every
    setpoint and sample it has; its report says where (``resumed``)."""
    return lab.resume(run_id)


@router.post("/runs/{run_id}/samples", status_code=201, dependencies=AUTH,
             responses=replies(401, 403, 404, 409, 413, 503))
def add_sample(run_id: RunId, body: SampleRequest, lab: LabDep):
    """A digitizer reading typed in by the operator for the step the run waits at (any other
    step is a 409 naming it). A reading far from the tip the model predicts there, or at the
    base, is a 422 at ``tip`` of type ``implausible_reading`` saying how far (and which unit slip
    it looks like), unless ``confirm`` is true."""
    try:
        event = lab.submit_sample(run_id, body.tip, body.unit, body.step, body.frame,
                                  confirm=body.confirm)
    except ImplausibleReading as exc:
        return JSONResponse({"detail": [{"loc": ["body", "tip"], "msg": lab.public(exc.message),
                                         "type": "implausible_reading"}]}, status_code=422)
    return {"event_id": event.id, **event.data}


@router.get("/runs/{run_id}/report", response_model=ReportOut,
            responses=replies(404, 503) | text_200("text/csv", "text/markdown"))
def report(run_id: RunId, lab: LabDep, format: Literal["json", "csv", "md"] = "json"):
    """Table II: per waypoint the planned pressures, predicted and measured errors (and, with
    feedback, the error after each correction); a calibration's points and fits; a load
    estimate's load."""
    rep = lab.report(run_id)
    if format == "csv":
        return PlainTextResponse(render_csv(rep), media_type="text/csv", headers={
            "Content-Disposition": f'attachment; filename="run-{run_id}-report.csv"'})
    if format == "md":
        return PlainTextResponse(render_markdown(rep), media_type="text/markdown")
    return JSONResponse(rep)


@router.get("/reports", responses=replies(404, 503) | text_200("text/csv", "text/markdown"))
def compare(lab: LabDep, runs: Annotated[str, Query(
                pattern=r"^[0-9]{1,18}(,[0-9]{1,18}){0,19}$",
                description="run ids, comma separated (e.g. one run per load)")],
            format: Literal["json", "csv", "md"] = "json"):
    """Several runs side by side, as the paper's Table II sets its loads beside one another."""
    rep = lab.compare([int(v) for v in runs.split(",")])
    if format == "csv":
        return PlainTextResponse(render_comparison(rep, "csv"), media_type="text/csv", headers={
            "Content-Disposition": 'attachment; filename="runs-compared.csv"'})
    if format == "md":
        return PlainTextResponse(render_comparison(rep, "md"), media_type="text/markdown")
    return JSONResponse(rep)


@router.get("/runs/{run_id}/export", responses=replies(404, 503) | text_200("text/csv") | {
    200: {"content": {"text/csv": {"schema": {"type": "string"}},
                      "application/x-hdf5": {"schema": {"type": "string",
                                                        "format": "binary"}}}}})
def export(run_id: RunId, lab: LabDep, format: Literal["json", "csv", "hdf5"] = "json"):
    """Everything stored for the run: setpoints, samples (with their raw readings and the
    pressures reached), events, as JSON, CSV (one row per setpoint under a metadata header) or
    HDF5."""
    if format == "csv":
        return PlainTextResponse(lab.export_csv(run_id), media_type="text/csv", headers={
            "Content-Disposition": f'attachment; filename="run-{run_id}.csv"'})
    if format == "hdf5":
        return Response(lab.export_hdf5(run_id), media_type="application/x-hdf5", headers={
            "Content-Disposition": f'attachment; filename="run-{run_id}.h5"'})
    return Response(lab.export_json(run_id), media_type="application/json")
