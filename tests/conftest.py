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
