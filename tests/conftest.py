"""Shared fixtures: a private workspace cache per test session, so no test reads the user's; and
the rule of the two tiers (README, Tests).

A test is marked ``slow`` when it takes more than about two seconds on a quiet 2-core machine: it
starts a real ``br2lab serve`` or bridge process, drives a browser, starts Ray, trains, runs a
benchmark, or searches many cases (hypothesis) or a fine reference solve. ``pytest -m "not
slow"`` is the fast tier a developer runs while working (at most 3 minutes on 2 cores);
``pytest`` runs everything, as CI does. Browser tests are slow by this rule without saying so.

CI runs the suite on two pytest-xdist workers (``-n 2 --dist loadgroup``; most slow tests wait on
a server, a bridge or a browser rather than compute). Each test file is one group, so a module's
fixtures (a server started once for its tests) are never made twice; the deployment tests that
share the session's installation (``image``, ``installed``) are one group, so it is made once.
"""

from __future__ import annotations

import pytest

SHARED_INSTALL = {"image", "installed"}
"""Session fixtures of tests/deploy that install br2lab into a fresh venv (minutes of pip)."""


def pytest_collection_modifyitems(items):
    for item in items:
        if item.get_closest_marker("browser") is not None:
            item.add_marker(pytest.mark.slow)
        shares_install = SHARED_INSTALL & set(getattr(item, "fixturenames", ()))
        item.add_marker(pytest.mark.xdist_group(
            "deploy-install" if shares_install else item.nodeid.split("::")[0]))


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("BR2LAB_CACHE_DIR", str(tmp_path_factory.mktemp("br2lab-cache")))
    mp.setenv("BR2LAB_DATA_DIR", str(tmp_path_factory.mktemp("br2lab-data")))
    yield
    mp.undo()
