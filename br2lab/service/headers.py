"""What every response carries so a page of the service runs only the service's own scripts:
a Content-Security-Policy and ``X-Content-Type-Options: nosniff``.

Why: the web UI shows strings that anyone may have put in the service (a model file dropped
into the data folder, a run's label, an e-stop reason). The UI inserts them as text
(``web/js/dom.js``); the policy is the second wall, should a string ever reach the page as
HTML: no inline script, no event-handler attribute, no script from elsewhere, no plugin, no
``<base>`` to redirect the UI's own scripts, no framing by another site, requests to this
service only. ``nosniff`` keeps a browser from running a download (a CSV, a JSON export) as
a page or a script.

The UI's policy is strict; the API documentation pages (``/docs``, ``/redoc``, fastapi-offline's
bundled Swagger UI and ReDoc) have their own: Swagger UI is started by one inline script,
allowed by its SHA-256 (computed here from the page this service serves), and both build their
styles at run time (ReDoc in a worker made from a blob). Those pages show only the OpenAPI
schema, never stored data.
"""

from __future__ import annotations

import base64
import hashlib
import re

from fastapi import FastAPI
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse
from starlette.datastructures import MutableHeaders

UI_POLICY = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
             "connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'; "
             "form-action 'none'")
"""Every response but the documentation pages' (``data:`` images: the page's empty icon)."""

DOCS_POLICY = ("default-src 'self'; script-src 'self' {scripts}; style-src 'self' "
               "'unsafe-inline'; img-src 'self' data:; worker-src 'self' blob:; "
               "object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'none'")

_INLINE_SCRIPT = re.compile(r"<script>(.*?)</script>", re.DOTALL)


def inline_script_hashes(html: str) -> list[str]:
    """The CSP source of each inline script of a page ('sha256-…')."""
    return [f"'sha256-{base64.b64encode(hashlib.sha256(s.encode()).digest()).decode()}'"
            for s in _INLINE_SCRIPT.findall(html)]


def add_docs_pages(app: FastAPI, static_url: str) -> dict[str, str]:
    """Serve ``/docs`` and ``/redoc`` from fastapi-offline's files at ``static_url`` (the app
    is made with their routes off); returns each page's policy by path."""
    swagger = get_swagger_ui_html(
        openapi_url=app.openapi_url, title=f"{app.title} - Swagger UI",
        swagger_js_url=f"{static_url}/swagger-ui-bundle.js",
        swagger_css_url=f"{static_url}/swagger-ui.css",
        swagger_favicon_url=f"{static_url}/favicon.png",
        swagger_ui_parameters=app.swagger_ui_parameters).body.decode()
    redoc = get_redoc_html(
        openapi_url=app.openapi_url, title=f"{app.title} - ReDoc",
        redoc_js_url=f"{static_url}/redoc.standalone.js", with_google_fonts=False,
        redoc_favicon_url=f"{static_url}/favicon.png").body.decode()
    policies = {}
    for path, html in (("/docs", swagger), ("/redoc", redoc)):
        app.add_api_route(path, lambda html=html: HTMLResponse(html), methods=["GET"],
                          include_in_schema=False)
        policies[path] = DOCS_POLICY.format(scripts=" ".join(inline_script_hashes(html)))
    return policies


class SecurityHeaders:
    """ASGI middleware, outermost: the headers on every response, refusals included (a 400
    from the Host check, a 413 at the door, the e-stop's reply)."""

    def __init__(self, app, pages: dict[str, str] | None = None):
        self.app = app
        self.pages = pages or {}

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        policy = self.pages.get(scope["path"], UI_POLICY)

        async def send_with_headers(message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                headers["Content-Security-Policy"] = policy
                headers["X-Content-Type-Options"] = "nosniff"
            await send(message)

        await self.app(scope, receive, send_with_headers)
