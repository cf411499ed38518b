"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest

from clusterspace.models import rollout


@pytest.fixture
def jit_on(monkeypatch):
    """numba's rollout backend on, whatever CLUSTERSPACE_JIT the caller's shell has."""
    monkeypatch.delenv("CLUSTERSPACE_JIT", raising=False)
    monkeypatch.setattr(rollout, "_COMPILED", {})


@pytest.fixture
def jit_off(monkeypatch):
    """Returns a function that turns numba's backend off (``CLUSTERSPACE_JIT=0``) from then on."""

    def off() -> None:
        monkeypatch.setenv("CLUSTERSPACE_JIT", "0")
        monkeypatch.setattr(rollout, "_COMPILED", {})

    return off


def pytest_collection_modifyitems(config, items):
    """Keep each test module that shares a module- or class-scoped fixture on one worker.

    The suite runs with ``pytest-xdist --dist loadgroup``: tests are handed out one by one
    to whichever worker is free, so a file of a few long tests (real-time DDS runs, whole
    scenarios) no longer keeps one worker busy while the other waits. A fixture computed
    once per module (a scenario run, a browser) would be computed again on each worker that
    gets one of its tests, so such modules go to one worker whole (an ``xdist_group``
    named after the file).
    """
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None:
            continue
        shared = any(fixturedef.scope in ("module", "class", "package")
                     for defs in info.name2fixturedefs.values() for fixturedef in defs)
        if shared:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
