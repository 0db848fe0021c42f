"""The task-relevant pressure SNR: the formula on known data, and its fall with the noise knob."""

from __future__ import annotations

import numpy as np
import pytest

from uaf_mini.analysis.pressure_snr import snr, snr_sweep


def test_snr_of_known_patterns():
    rng = np.random.default_rng(0)
    held = [
        {"state": "held", "reading": np.r_[np.full(6, 11.0), np.full(6, 3.0)] + rng.normal(0, 1, 12)}
        for _ in range(4000)
    ]
    free = [{"state": "free", "reading": np.full(12, 3.0) + rng.normal(0, 1, 12)} for _ in range(4000)]
    r = snr(held + free)
    # means differ by 8 on 6 taxels: distance 8 * sqrt(6); spread sqrt(12) per state
    assert r["signal"] == pytest.approx(8 * np.sqrt(6), rel=0.02)
    assert r["noise"] == pytest.approx(np.sqrt(12), rel=0.02)
    assert r["snr"] == pytest.approx(8 * np.sqrt(6) / np.sqrt(12), rel=0.03)
    with pytest.raises(ValueError, match="two ticks of each state"):
        snr(held)


def test_more_sensor_noise_lowers_the_snr():
    rows = snr_sweep("cube_in_box", [0, 1], noise_levels=(0.0, 1.0, 8.0), scale="smoke")
    values = [r["snr"] for r in rows]
    assert values[0] > values[1] > values[2] > 1.0, values
    assert rows[0]["held_on"] > 0.3 > rows[0]["free_on"]  # a held cube loads taxels, reaching does not
