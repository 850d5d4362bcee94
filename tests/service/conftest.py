"""Fixtures of the service tests."""

from __future__ import annotations

import pytest

from tests.service.svc import make_client


@pytest.fixture
def client(tmp_path):
    with make_client(tmp_path) as c:
        yield c
