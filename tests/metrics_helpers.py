"""Comparing two runs' metrics (``metrics.json`` dicts) engine against engine."""

from __future__ import annotations

import pytest

#: Wall-clock figures: the only entries of a run's metrics that differ by engine.
TIMING = ("compute_time",)


def assert_same_metrics(a: dict, b: dict, path: str = "") -> None:
    """Every entry of ``a`` equals ``b``'s (floats to 1e-9 relative), timings aside."""
    assert a.keys() == b.keys(), path
    for k in a:
        if k in TIMING:
            continue
        if isinstance(a[k], dict):
            assert_same_metrics(a[k], b[k], f"{path}.{k}")
        elif isinstance(a[k], float):
            assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-12, nan_ok=True), f"{path}.{k}"
        else:
            assert a[k] == b[k], f"{path}.{k}"
