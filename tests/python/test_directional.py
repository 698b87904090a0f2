"""scripts/directional.py: the per-pair figures of the paired-scene measurement."""

from __future__ import annotations

import pytest

from importance import directional


def test_summary_counts_lowered_pedestrians_and_a_car_that_outranks_them() -> None:
    rows: list[dict[str, object]] = [
        # Lowered (0.2 < 0.6) and the car (0.9) outranks 0.3.
        {"clip": "a", "pedestrians_with_lead": [0.1, 0.3], "pedestrians_without_lead": [0.6], "lead_car": 0.9},
        # Raised (0.7 > 0.5); the car (0.6) does not outrank 0.7.
        {"clip": "b", "pedestrians_with_lead": [0.7], "pedestrians_without_lead": [0.5], "lead_car": 0.6},
        # No pedestrian left visible with the car: not a usable pair.
        {"clip": "c", "pedestrians_with_lead": [], "pedestrians_without_lead": [0.5], "lead_car": 0.6},
    ]
    s = directional.summary(rows)
    assert s["pairs"] == 2
    assert s["lowered"] == 0.5 and s["car_outranks"] == 0.5
    assert s["pedestrian_with_lead"] == pytest.approx((0.2 + 0.7) / 2)
    assert s["pedestrian_without_lead"] == pytest.approx((0.6 + 0.5) / 2)
    assert s["lead_car"] == pytest.approx(0.75)
