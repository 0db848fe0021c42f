"""The policy-naming grammar: the paper's Table I names, round trips, errors."""

from __future__ import annotations

import itertools

import pytest

from uaf_mini import layout
from uaf_mini.ablation.naming import GRAMMAR, TABLE_I_POLICIES, TABLE_I_RUNS, SensorConfig, canonical, parse

# name -> (state size, camera count), with 12 pressure values per hand
TABLE_I = {
    "A": (30, 2),
    "A-P": (54, 2),
    "SW": (28, 4),
    "S_LWA": (30, 5),
    "WA": (30, 4),
    "WA-P": (54, 4),
    "WA-PV_AT_A": (82, 4),
    "W_RA": (30, 3),
    "S": (28, 2),
    "S_LWA-P": (54, 5),
    "S_LWA-PV_AT_A": (82, 5),
}


def test_table_i_list_is_the_eleven_policies():
    assert tuple(TABLE_I) == TABLE_I_POLICIES
    runs = [n for task in TABLE_I_RUNS.values() for n in task]
    assert len(runs) == 15 and set(runs) == set(TABLE_I_POLICIES)


@pytest.mark.parametrize("name", TABLE_I_POLICIES)
def test_table_i_sizes(name):
    cfg = parse(name)
    state_dim, n_cams = TABLE_I[name]
    assert cfg.state_dim == state_dim == len(cfg.state_names)
    assert len(cfg.cameras) == n_cams
    assert str(cfg) == name
    assert parse(str(cfg)) == cfg


def test_camera_meaning():
    assert parse("S_LWA").cameras == (
        "cam_left_high",
        "cam_left_wrist",
        "cam_right_wrist",
        "cam_left_active",
        "cam_right_active",
    )
    assert parse("W_RA").cameras == ("cam_right_wrist", "cam_left_active", "cam_right_active")
    assert parse("S").cameras == layout.STATIC_CAMERAS
    assert parse("A").image_keys == tuple(layout.image_key(c) for c in layout.ACTIVE_CAMERAS)


def test_proprio_meaning_of_wa_pv_at_a():
    cfg = parse("WA-PV_AT_A")
    assert cfg.pressure and cfg.velocity_arm and cfg.torque_arm
    assert not cfg.velocity_hand and not cfg.torque_hand
    names = set(cfg.state_names)
    for side in layout.SIDES:
        assert f"{side}_arm_qvel_0" in names and f"{side}_arm_torque_6" in names
        assert f"{side}_hand_qvel_0" not in names and f"{side}_hand_torque_0" not in names
        assert f"{side}_hand_pressure_11" in names
    assert "camera_qpos_0" in names and "camera_qpos_1" in names


def test_camera_qpos_exactly_with_an_active_camera():
    assert "camera_qpos_0" not in parse("SW").state_names
    assert "camera_qpos_0" not in parse("S-PVT").state_names
    assert "camera_qpos_0" in parse("A_R").state_names
    assert "camera_qpos_0" in parse("S_LW_RA_L").state_names


def test_state_names_keep_master_order():
    for name in TABLE_I_POLICIES + ("SWA-PVT", "W-V_HT_H"):
        names = parse(name).state_names
        pos = [layout.STATE_NAMES.index(n) for n in names]
        assert pos == sorted(pos)
        # joint positions of arms and hands are always there
        for part in ("left_arm", "right_arm", "left_hand", "right_hand"):
            assert set(layout.STATE_NAMES[layout.state_slice(part, "qpos")]) <= set(names)


def test_full_sensor_set_is_the_master_state():
    cfg = parse("SWA-PVT")
    assert cfg.state_names == layout.STATE_NAMES
    assert cfg.cameras == layout.CAMERAS


def test_latex_and_description():
    cfg = parse("S_LWA-PV_AT_A")
    assert cfg.latex() == "S$_L$WA-PV$_A$T$_A$"
    assert cfg.describe() == "static left + wrist + active cameras; pressure, arm velocities, arm torques"
    assert parse("A").latex() == "A"
    assert parse("W_RA").latex() == "W$_R$A"
    assert parse("A").describe() == "active cameras; joint positions only"
    assert parse("S-V_H").describe() == "static cameras; hand velocities"


def _all_configs():
    sides = [(), ("L",), ("R",), ("L", "R")]
    for s, w, a in itertools.product(sides, repeat=3):
        cams = []
        for letter, kept in zip("SWA", (s, w, a)):
            pair = {"S": layout.STATIC_CAMERAS, "W": layout.WRIST_CAMERAS, "A": layout.ACTIVE_CAMERAS}[letter]
            cams += [pair[0]] if "L" in kept else []
            cams += [pair[1]] if "R" in kept else []
        if not cams:
            continue
        for flags in itertools.product([False, True], repeat=5):
            yield SensorConfig(tuple(cams), *flags)


def test_round_trip_over_every_configuration():
    seen = set()
    for cfg in _all_configs():
        name = str(cfg)
        assert parse(name) == cfg, name
        assert name not in seen
        seen.add(name)
    assert len(seen) == 63 * 32


def test_cameras_are_stored_in_layout_order():
    a = SensorConfig(("cam_right_active", "cam_left_wrist"))
    assert a.cameras == ("cam_left_wrist", "cam_right_active")
    assert a == parse("W_LA_R")


def test_backbone_prefix_and_whitespace():
    assert parse("R-WA-PV_AT_A") == parse("WA-PV_AT_A")
    assert canonical(" R-A ") == "A"


@pytest.mark.parametrize(
    "bad, reason",
    [
        ("WA-X", "'X' is not a sensor letter"),
        ("AA", "appears twice"),
        ("W_Q", "'_Q'"),
        ("-P", "no camera"),
        ("", "empty"),
        ("   ", "empty"),
        ("A-", "nothing after '-'"),
        ("AW", "order S, W, A"),
        ("A-TP", "order P, V, T"),
        ("A-P_A", "'P' takes no subscript"),
        ("A-V_L", "use _A (arms) or _H (hands)"),
        ("A-P-V", "more than one '-'"),
        ("S_", "must be followed by a subscript"),
        ("A-S", "cameras go before '-'"),
        ("P", "proprioception goes after '-'"),
        ("a", "not a camera letter"),
        ("A+P", "unexpected character '+'"),
    ],
)
def test_malformed_names(bad, reason):
    with pytest.raises(ValueError) as err:
        parse(bad)
    msg = str(err.value)
    assert reason in msg
    assert GRAMMAR in msg


def test_config_validation():
    with pytest.raises(ValueError, match="at least one camera"):
        SensorConfig(())
    with pytest.raises(ValueError, match="unknown camera"):
        SensorConfig(("cam_top",))
    with pytest.raises(TypeError):
        parse(None)  # type: ignore[arg-type]
