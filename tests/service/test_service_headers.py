"""Every response carries a Content-Security-Policy that lets a page run only the service's own
scripts, and ``X-Content-Type-Options: nosniff`` (issue 18, item 2). The browser side (the UI
and the documentation pages working under their policies) is tests/web/test_web_headers.py."""

from __future__ import annotations

import base64
import hashlib
import re

import pytest

from br2lab.service.headers import UI_POLICY
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import AUTH


def directives(policy: str) -> dict[str, list[str]]:
    out = {}
    for part in policy.split(";"):
        name, *sources = part.split()
        out[name] = sources
    return out


def assert_strict(policy: str) -> None:
    d = directives(policy)
    assert d["default-src"] == ["'self'"]
    assert d["script-src"][0] == "'self'"
    assert not {"'unsafe-inline'", "'unsafe-eval'", "*", "data:", "blob:"} & set(
        d["script-src"]), d["script-src"]
    assert d["object-src"] == ["'none'"] and d["base-uri"] == ["'none'"]
    assert d["frame-ancestors"] == ["'none'"]


def replies(client):
    """One reply of every kind the service sends: the UI's files, the API, refusals at each
    layer, the e-stop."""
    big = b"{" + b" " * (2 << 20) + b"}"
    return {
        "index": client.get("/"),
        "module": client.get("/js/app.js"),
        "health": client.get("/health"),
        "plan": client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "method": "exact"}),
        "422": client.post("/plan", json={"waypoints": "x"}),
        "404": client.get("/runs/99"),
        "401": client.post("/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0}),
        "405": client.put("/plan"),
        "413": client.post("/plan", content=big, headers={"Content-Type": "application/json"}),
        "400 host": client.get("/health", headers={"Host": "evil.example"}),
        "403 origin": client.post("/estop", headers={"Origin": "http://evil.example"}),
        "export": client.get("/runs/1/export?format=csv", headers=AUTH),
        "estop": client.post("/estop", json={"reason": "headers"}),
        "openapi": client.get("/openapi.json"),
        "docs static": client.get("/docs-static/swagger-ui-bundle.js"),
    }


def test_every_reply_says_its_policy_and_nosniff(client):
    for what, reply in replies(client).items():
        assert reply.headers.get("x-content-type-options") == "nosniff", what
        policy = reply.headers.get("content-security-policy")
        assert policy == UI_POLICY, (what, reply.status_code, policy)
    assert_strict(UI_POLICY)
    assert directives(UI_POLICY)["script-src"] == ["'self'"]
    assert directives(UI_POLICY)["style-src"] == ["'self'"]      # no inline style either


@pytest.mark.parametrize("path", ["/docs", "/redoc"])
def test_the_documentation_pages_allow_their_own_inline_script_by_its_hash_only(client, path):
    reply = client.get(path)
    assert reply.status_code == 200
    policy = reply.headers["content-security-policy"]
    assert_strict(policy)
    scripts = re.findall(r"<script>(.*?)</script>", reply.text, re.DOTALL)
    hashes = {f"'sha256-{base64.b64encode(hashlib.sha256(s.encode()).digest()).decode()}'"
              for s in scripts}
    assert set(directives(policy)["script-src"]) == {"'self'", *hashes}
    assert len(hashes) == (1 if path == "/docs" else 0)       # Swagger UI's start, nothing else
    assert "/docs-static/" in reply.text and "cdn" not in reply.text.lower()
