"""The FastAPI application: routes -> dependencies (settings, lab, token) -> the Lab core.

``create_app(settings)`` builds an app; ``br2lab serve`` runs it on uvicorn. Errors keep one
shape, FastAPI's own validation body ``{"detail": [{"loc": [...], "msg": ..., "type": ...}]}``,
so a client (and the web UI) can show each message next to the field it names; other errors are
``{"detail": "..."}``. Messages never show the server's folders (``Lab.public``).

What a request meets before its route (outermost first): ``headers.SecurityHeaders`` (the
Content-Security-Policy and ``nosniff`` on every reply), the Host check (Starlette's
``TrustedHostMiddleware``: only the names the service is bound to), ``guard.SameOrigin``,
``guard.Admission`` (the body limit, 413; bounded work, 503 past it: the e-stop passes), and on
every route a refusal of query parameters it does not take.
``POST /estop`` has its own module (``estop.py``). The routes, one router per resource, are in
``routers/``; ``/docs`` and ``/redoc`` are served from files bundled in the package
(``fastapi-offline``), so they work in a lab without internet.
"""

from __future__ import annotations

import gc
from contextlib import asynccontextmanager

from fastapi import Depends, FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline
from starlette.middleware.trustedhost import TrustedHostMiddleware

from br2lab import __version__
from br2lab.errors import FieldError
from br2lab.runs.executor import RigBusy
from br2lab.runs.store import QueueItemNotFound, RunNotFound, RunStore, StoreFault
from br2lab.service.deps import detail, known_query_only
from br2lab.service.estop import request_checks
from br2lab.service.guard import Admission, SameOrigin
from br2lab.service.headers import SecurityHeaders, add_docs_pages
from br2lab.service.lab import Lab, ModelNotFound, RigUnavailable
from br2lab.service.planning import PlanningUnavailable
from br2lab.service.queue import QueueRefused, SessionQueue
from br2lab.service.routers import arm, models, plans, queue, rig, runs
from br2lab.service.settings import Settings

ROUTERS = (rig.router, arm.router, plans.router, runs.router, queue.router, models.router)
DOCS_STATIC = "/docs-static"


def create_app(settings: Settings | None = None, store: RunStore | None = None) -> FastAPI:
    """``store``: the run store, if opened already (``br2lab serve`` does, to refuse a damaged
    one by name before anything starts); else the app opens it at startup."""
    settings = settings or Settings.from_env()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        app.state.lab = await run_in_threadpool(Lab, settings, store)
        app.state.queue = SessionQueue(app.state.lab)
        # Everything loaded so far (torch, numpy, the drivers: ~240 000 objects) lives as long
        # as the service: out of the collector's sight, a full collection no longer stops every
        # thread, the e-stop's included, for 100-200 ms (measured under export load).
        gc.collect()
        gc.freeze()
        try:
            yield
        finally:
            await run_in_threadpool(app.state.queue.close)
            await run_in_threadpool(app.state.lab.close)
            gc.unfreeze()                    # what this app held can be collected again

    limits = settings.limits
    app = FastAPIOffline(
        title="br2lab", version=__version__, lifespan=lifespan,
        description="Plan and run pressure sequences on the BR² soft arm, open loop or closed "
                    "on the measured tip; calibrate its model from digitized runs.",
        dependencies=[Depends(known_query_only)], static_url=DOCS_STATIC, docs_url=None,
        redoc_url=None)                       # /docs and /redoc: add_docs_pages, below
    app.state.settings = settings
    app.state.estop_checks = request_checks(settings.trusted_hosts())  # where it begins
    app.add_middleware(Admission, limits=limits)                 # innermost of the three
    app.add_middleware(SameOrigin, trusted_hosts=settings.trusted_hosts())
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=settings.trusted_hosts())
    app.add_middleware(SecurityHeaders, pages=add_docs_pages(app, DOCS_STATIC))  # outermost

    def public(text: str) -> str:
        lab = getattr(app.state, "lab", None)
        return lab.public(text) if lab is not None else text

    # -- errors ------------------------------------------------------------------------------

    @app.exception_handler(RequestValidationError)
    async def _invalid(request, exc: RequestValidationError):
        # FastAPI's body echoes the input, which may be NaN (not JSON): keep loc, msg, type.
        detail = [{"loc": list(e.get("loc", ())), "msg": public(str(e.get("msg", ""))),
                   "type": e.get("type", "value_error")} for e in exc.errors()]
        return JSONResponse({"detail": detail}, status_code=422)

    @app.exception_handler(FieldError)
    async def _field_error(request, exc: FieldError):
        return JSONResponse({"detail": detail(exc.field, public(exc.message))},
                            status_code=422)

    @app.exception_handler(405)
    async def _method_not_allowed(request, exc):
        # Starlette names the methods of the first route on the path; say all of them
        methods = sorted({m for r in app.state.api_routes
                          if r.path_regex.fullmatch(request.url.path) for m in r.methods})
        return JSONResponse({"detail": f"{request.method} is not a method of this path "
                                       f"(it takes {', '.join(methods)})"}, status_code=405,
                            headers={"Allow": ", ".join(methods)})

    @app.exception_handler(QueueItemNotFound)
    async def _no_item(request, exc: QueueItemNotFound):
        return JSONResponse({"detail": exc.args[0]}, status_code=404)

    @app.exception_handler(RunNotFound)
    async def _not_found(request, exc: RunNotFound):
        return JSONResponse({"detail": f"no run with id {exc.args[0]}"}, status_code=404)

    @app.exception_handler(ModelNotFound)
    async def _no_model(request, exc: ModelNotFound):
        why = f": {public(exc.args[1])}" if len(exc.args) > 1 else ""
        return JSONResponse({"detail": f"no usable model named {exc.args[0]!r}{why} (GET "
                                       "/models lists those there are)"}, status_code=404)

    @app.exception_handler(RigBusy)
    @app.exception_handler(QueueRefused)
    async def _busy(request, exc: RuntimeError):
        return JSONResponse({"detail": public(str(exc))}, status_code=409)

    @app.exception_handler(RigUnavailable)
    @app.exception_handler(PlanningUnavailable)
    @app.exception_handler(StoreFault)
    async def _unavailable(request, exc: RuntimeError):
        return JSONResponse({"detail": public(str(exc))}, status_code=503)

    # -- routes: one router per resource (br2lab.service.routers), the UI's files last ------

    for router in ROUTERS:
        app.include_router(router)

    if settings.web_dir.is_dir():
        # One GET route per file of the UI, not a mount at "/": a mount takes every method on
        # every path, so PUT /plan got the static files' 405 (Allow: GET, HEAD), GET /estop
        # their 404, and any file in the folder was served.
        static = StaticFiles(directory=settings.web_dir, html=True)

        async def web_file(request: Request):
            return await static.get_response(static.get_path(request.scope), request.scope)
        files = sorted(p.relative_to(settings.web_dir).as_posix()
                       for p in settings.web_dir.rglob("*")
                       if p.is_file() and not p.name.startswith(".")
                       and p.suffix not in (".md", ".py", ".pyc"))   # not its package's files
        for path in ["", *files]:
            app.add_api_route(f"/{path}", web_file, methods=["GET"], include_in_schema=False,
                              name=f"web:{path or 'index'}")
    else:
        @app.get("/", include_in_schema=False)
        def index():
            return HTMLResponse("<p>br2lab service. The web UI is not installed; the API is "
                                "at <a href='/docs'>/docs</a>.</p>")

    # every route of the API and the UI, flat (FastAPI keeps included routers lazily)
    app.state.api_routes = [r for r in app.routes if isinstance(r, APIRoute)] + [
        r for router in ROUTERS for r in router.routes if isinstance(r, APIRoute)]
    return app

