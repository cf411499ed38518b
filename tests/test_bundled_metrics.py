"""Every bundled scenario gives the metrics it gave before the core was restructured and its
kernels compiled (``tests/data/bundled_metrics.json``, written by the script beside it from
an earlier commit), to 1e-9: the same random draws in the same order, the same arithmetic.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from clusterspace.sim import bundled_scenarios, simulate

REFERENCE = json.loads((Path(__file__).parent / "data" / "bundled_metrics.json").read_text())
#: Metric keys added after the reference was written: compared where the reference has them
#: (a scenario regenerated since), left out of the comparison where it does not.
ADDED_SINCE_REFERENCE = frozenset({"final_error"})


def without_added_keys(ref, got):
    """``got`` less the keys of :data:`ADDED_SINCE_REFERENCE` that ``ref`` does not have."""
    if isinstance(ref, dict) and isinstance(got, dict):
        return {k: without_added_keys(ref.get(k), v) for k, v in got.items()
                if k in ref or k not in ADDED_SINCE_REFERENCE}
    return got


def differences(ref, got, path=""):
    """Where ``got`` differs from ``ref`` (floats by more than 1e-9 relative, or absolute
    below 1), as ``path: ref != got`` lines."""
    if isinstance(ref, dict):
        if not isinstance(got, dict) or ref.keys() != got.keys():
            keys = sorted(got) if isinstance(got, dict) else got
            return [f"{path}: keys {sorted(ref)} != {keys}"]
        return [d for k in ref for d in differences(ref[k], got[k], f"{path}.{k}")]
    if isinstance(ref, list):
        if not isinstance(got, list) or len(ref) != len(got):
            return [f"{path}: {ref} != {got}"]
        return [d for i, (a, b) in enumerate(zip(ref, got, strict=True))
                for d in differences(a, b, f"{path}[{i}]")]
    if isinstance(ref, float) and isinstance(got, int | float) and not isinstance(got, bool):
        same = (ref == got or (math.isnan(ref) and math.isnan(got))
                or abs(ref - got) <= 1e-9 * max(1.0, abs(ref)))
        return [] if same else [f"{path}: {ref!r} != {got!r}"]
    return [] if ref == got else [f"{path}: {ref!r} != {got!r}"]


def test_the_reference_covers_every_bundled_scenario():
    assert sorted(REFERENCE) == sorted(bundled_scenarios())


def test_the_comparison_sees_a_change_in_the_tenth_digit():
    ref = {"mse": {"xc": 0.5041234567}, "settled": [1, None]}
    assert differences(ref, {"mse": {"xc": 0.5041234567}, "settled": [1, None]}) == []
    assert differences(ref, {"mse": {"xc": 0.5041234587}, "settled": [1, None]}) == [
        ".mse.xc: 0.5041234567 != 0.5041234587"]
    assert differences(ref, {"mse": {}, "settled": [1, None]})


def test_only_metrics_added_since_the_reference_are_left_out():
    ref = {"variables": {"xc": {"mse_true": 0.5}}}
    got = {"variables": {"xc": {"mse_true": 0.5, "final_error": 0.01, "other": 1}}}
    assert without_added_keys(ref, got) == {"variables": {"xc": {"mse_true": 0.5, "other": 1}}}
    assert differences(ref, without_added_keys(ref, got))  # an unknown new key still differs
    kept = {"variables": {"xc": {"mse_true": 0.5, "final_error": 0.02}}}
    assert differences(kept, without_added_keys(kept, got | {"variables": {"xc": {
        "mse_true": 0.5, "final_error": 0.01}}})) == [
        ".variables.xc.final_error: 0.02 != 0.01"]


@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_a_bundled_scenario_gives_the_metrics_it_always_gave(name):
    _, metrics, _ = simulate(name)
    metrics.pop("compute_time")
    # through JSON, as the reference went (tuples become lists, inf stays inf)
    got = json.loads(json.dumps(metrics, allow_nan=True))
    assert differences(REFERENCE[name], without_added_keys(REFERENCE[name], got)) == []
