"""What the routes share: the Lab, the token, the query-parameter check, the documented replies.

Everything here is async or cheap: FastAPI runs a synchronous dependency in the request pool,
which under load is exactly where the e-stop must never wait (``estop.py``).
"""

from __future__ import annotations

import json
import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request
from fastapi.exceptions import RequestValidationError
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer

from br2lab.service.guard import is_estop
from br2lab.service.lab import Lab
from br2lab.service.schemas import ErrorReply, ValidationReply

RunId = Annotated[int, Path(ge=1, le=2**63 - 1, description="a run's id")]


def detail(field: str, message: str) -> list[dict]:
    """FastAPI's validation shape for our own checks: ``waypoints[2]`` -> loc body.waypoints.2"""
    loc = ["body"] + [p for p in field.replace("[", ".").replace("]", "").split(".") if p]
    loc = [int(p) if p.isdigit() else p for p in loc]
    return [{"loc": loc, "msg": message, "type": "value_error"}]


def sse(e) -> str:
    data = json.dumps(e.data | {"run_id": e.run_id, "t_wall": e.t_wall})
    return f"id: {e.id}\nevent: {e.kind}\ndata: {data}\n\n"


async def get_lab(request: Request) -> Lab:     # async: no request-pool thread for this
    return request.app.state.lab


_bearer = HTTPBearer(auto_error=False, description="the token `br2lab serve` printed")
_token_header = APIKeyHeader(name="X-BR2Lab-Token", auto_error=False,
                             description="the same token, in a header of its own")


async def require_token(
        request: Request,
        bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)] = None,
        header: Annotated[str | None, Depends(_token_header)] = None) -> None:
    """The token of the settings, as ``Authorization: Bearer <token>`` or ``X-BR2Lab-Token``."""
    expected = request.app.state.settings.token.encode()
    given = header or (bearer.credentials if bearer else "")
    if not given or not secrets.compare_digest(given.encode(), expected):
        raise HTTPException(401, "a valid token is required (header 'Authorization: Bearer "
                                 "<token>'; the server prints it at start)",
                            headers={"WWW-Authenticate": "Bearer"})


def _query_names(dependant) -> set[str]:
    found = {f.alias for f in dependant.query_params}
    for sub in dependant.dependencies:
        found |= _query_names(sub)
    return found


CHANNELS_IN_QUERY = "x-channels-in-query"
"""A route's ``openapi_extra`` flag: it takes ``<channel>_kpa`` query parameters for the
channels of the arm (``GET /backbone``), which it checks against the arm itself."""


async def known_query_only(request: Request) -> None:
    """422 for a query parameter the route does not declare (nothing hidden is reachable)."""
    route = request.scope.get("route")
    if route is None or not route.include_in_schema or is_estop(request.scope):
        return            # the web UI's files: a query there reaches nothing; the e-stop: any
    allowed = _query_names(route.dependant)
    unknown = sorted(set(request.query_params) - allowed)
    if (route.openapi_extra or {}).get(CHANNELS_IN_QUERY):   # the route checks them itself
        unknown = [k for k in unknown if not k.endswith("_kpa")]
    if unknown:
        takes = ", ".join(sorted(allowed)) or "none"
        raise RequestValidationError([{
            "loc": ("query", unknown[0][:40]), "type": "extra_forbidden",
            "msg": f"unknown query parameter (this route takes: {takes})"}])


LabDep = Annotated[Lab, Depends(get_lab)]
AUTH = [Depends(require_token)]

_REPLIES = {
    400: "the Host header is not a name this service answers to (plain text)",
    401: "no token, or not the service's",
    403: "a browser sent it from another site (its Origin is not this service)",
    404: "no run with that id",
    409: "the rig is held by another run, or a fault is latched (the message names it)",
    413: "the request body is larger than the service takes (the message names the limit)",
    422: "a field, header or query parameter is invalid (its `loc` names it)",
    503: "busy (past a limit on concurrent work: retry after `Retry-After`), or the rig is "
         "not connected",
}


def replies(*codes: int) -> dict[int | str, dict]:
    """OpenAPI ``responses`` for ``codes`` (400 and 422 always: every route may give them)."""
    out: dict[int | str, dict] = {}
    for code in sorted({400, 422, *codes}):
        model = ValidationReply if code == 422 else ErrorReply
        out[code] = {"description": _REPLIES[code]} | (
            {} if code == 400 else {"model": model})
    return out


def text_200(*media_types: str) -> dict[int, dict]:
    """A 200 that may also be text (``format=csv``, ``md``, an event stream)."""
    return {200: {"content": {m: {"schema": {"type": "string"}} for m in media_types}}}


GET = replies(503)
POST = replies(403, 413, 503)
