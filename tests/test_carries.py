"""Carries of sort_cans against the operator's two transport modes: rim crossing, clearance, mode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uaf_mini.analysis import carries as C
from uaf_mini.sim import scene

ROOT = Path(__file__).resolve().parents[1]
OPERATOR = ROOT / "data" / "course_eval" / "sort_cans" / "expert"
Z0 = scene.TABLE_TOP + scene.CAN_HALF_HEIGHT


@pytest.fixture(scope="module")
def rims():
    return C.sort_rims()


@pytest.fixture(scope="module")
def bands(rims):
    return C.operator_bands(C.carries_of_evaluation(OPERATOR, rims))


def _carry(y_end, height=0.12, n=40):
    """A can lifted from the row at x 0.40, y 0, carried to (0.25, y_end) at ``height`` above the table."""
    x = np.linspace(scene.CAN_ROW_X, 0.25, n)
    y = np.linspace(0.0, y_end, n)
    z = np.full(n, Z0 + height)
    return np.stack([x, y, z], axis=1)


def test_the_operators_carries_follow_one_mode_each_and_clear_everything(rims, bands):
    rows = C.carries_of_evaluation(OPERATOR, rims, bands)
    assert len(rows) >= 40
    assert {r["mode"] for r in rows} == set(C.MODES)  # both modes, nothing between or outside
    assert min(r["min_clearance_m"] for r in rows) > 0
    assert (
        bands["box_green"][1] < 0 < bands["box_red"][0]
    )  # the green band on the robot's right, the red on its left, a gap between


def test_rim_crossing_and_modes_of_synthetic_carries(rims, bands):
    assert C.rim_crossing_y(_carry(0.10)) == pytest.approx(
        0.10 * (scene.CAN_ROW_X - C.FAR_RIM_X) / 0.15, abs=3e-3
    )
    assert C.classify(C.rim_crossing_y(_carry(0.25)), bands) == "box_red"
    assert C.classify(C.rim_crossing_y(_carry(-0.25)), bands) == "box_green"
    assert C.classify(C.rim_crossing_y(_carry(0.0)), bands) == "between the modes"  # over the shared wall
    assert C.classify(C.rim_crossing_y(_carry(1.5)), bands) == "outside"
    assert C.classify(C.rim_crossing_y(_carry(0.0)[:3]), bands) == "no crossing"  # never reached the rim
    low = C.measure(C.CanCarry(0, 0, _carry(0.0, height=0.02), 0.0, np.zeros((0, 4))), rims)
    high = C.measure(C.CanCarry(0, 0, _carry(0.0, height=0.2), 0.0, np.zeros((0, 4))), rims)
    assert (
        low["min_clearance_m"] < 0 < high["min_clearance_m"]
    )  # dragged through the shared wall, or above it


def test_carries_are_cut_from_a_trajectory_with_the_standing_cans_as_obstacles():
    n = 60
    t = np.arange(n) / 10
    still = np.tile([scene.CAN_ROW_X, -0.1, Z0], (n, 1))
    moved = np.tile([scene.CAN_ROW_X, 0.0, Z0], (n, 1))
    moved[10:40] = _carry(0.1, n=30)  # lifted from step 10 to 39, then set down
    z = {"t": t, "object_can_0": moved, "object_can_1": still}

    class Npz(dict):
        files = property(lambda self: list(self))

    out = C.carries_of_trajectory(Npz(z), seed=7)
    assert len(out) == 1 and out[0].can == 0 and out[0].seed == 7
    assert out[0].start_s == pytest.approx(1.0) and len(out[0].path) == 30
    assert out[0].obstacles.shape == (1, 4) and out[0].obstacles[0, 1] == pytest.approx(-0.1)
    with pytest.raises(ValueError, match="holds no can"):
        C.carries_of_trajectory(Npz({"t": t, "object_cube": still}), seed=0)
