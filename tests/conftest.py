"""Shared fixtures: a private workspace cache per test session, so no test reads the user's."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("BR2LAB_CACHE_DIR", str(tmp_path_factory.mktemp("br2lab-cache")))
    mp.setenv("BR2LAB_DATA_DIR", str(tmp_path_factory.mktemp("br2lab-data")))
    yield
    mp.undo()
