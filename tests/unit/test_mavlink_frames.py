"""ENU <-> NED, the per-vehicle transform, saturation and type_mask helpers (bridge/frames.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bridge.frames import (
    TYPE_MASK_POSITION_ONLY,
    TYPE_MASK_VELOCITY_ONLY,
    VehicleTransform,
    describe_type_mask,
    enu_ned_swap,
    enu_ned_swap_floats,
    frame_name,
    saturate_velocity,
    saturate_velocity_floats,
    setpoint_kind,
)

finite = st.floats(-1e6, 1e6, allow_nan=False)


def test_enu_to_ned_known_axes() -> None:
    # East 1, north 2, up 3 -> north 2, east 1, down -3.
    np.testing.assert_array_equal(enu_ned_swap(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(enu_ned_swap(np.array([[0.0, 0.0, 1.0]])), [[0.0, 0.0, -1.0]])


@given(st.lists(finite, min_size=3, max_size=3))
def test_enu_ned_is_an_involution(vec: list[float]) -> None:
    v = np.array(vec)
    np.testing.assert_array_equal(enu_ned_swap(enu_ned_swap(v)), v)


def test_enu_ned_rejects_wrong_shape() -> None:
    with pytest.raises(ValueError, match="length 3"):
        enu_ned_swap(np.zeros(2))


def test_torus_bottom_flies_above_ground() -> None:
    # The paper's torus dips to z = -2 m; with the swarm origin 10 m up it is 8 m above the vehicle's origin.
    t = VehicleTransform((0.0, 0.0, 10.0))
    ned = t.pos_swarm_enu_to_local_ned(np.array([6.0, 0.0, -2.0]))
    np.testing.assert_allclose(ned, [0.0, 6.0, -8.0])
    np.testing.assert_allclose(t.pos_local_ned_to_swarm_enu(ned), [6.0, 0.0, -2.0])


@given(st.lists(finite, min_size=3, max_size=3), st.lists(finite, min_size=3, max_size=3))
def test_transform_round_trip(pos: list[float], origin: list[float]) -> None:
    t = VehicleTransform(tuple(origin))  # type: ignore[arg-type]
    back = t.pos_local_ned_to_swarm_enu(t.pos_swarm_enu_to_local_ned(np.array(pos)))
    np.testing.assert_allclose(back, pos, atol=1e-6)


@given(st.lists(finite, min_size=3, max_size=3), st.lists(finite, min_size=3, max_size=3))
def test_the_float_forms_are_the_array_forms(vec: list[float], origin: list[float]) -> None:
    # the bridge's per-pose path (floats) against the array path, bit for bit
    v = np.array(vec)
    assert enu_ned_swap_floats(*vec) == tuple(enu_ned_swap(v).tolist())
    t = VehicleTransform(tuple(origin))  # type: ignore[arg-type]
    assert t.pos_local_ned_to_swarm_enu_floats(*vec) == tuple(t.pos_local_ned_to_swarm_enu(v).tolist())


def test_velocity_ignores_origin_offset() -> None:
    np.testing.assert_array_equal(
        VehicleTransform.vel_enu_to_ned(np.array([1.0, 0.0, 0.5])), [0.0, 1.0, -0.5]
    )


def test_transform_rejects_bad_origin() -> None:
    with pytest.raises(ValueError, match="origin_enu_m"):
        VehicleTransform((0.0, float("nan"), 1.0))


def test_saturation_keeps_direction_and_caps_norm() -> None:
    v = saturate_velocity(np.array([30.0, 40.0, 0.0]), 10.0)
    np.testing.assert_allclose(v, [6.0, 8.0, 0.0])
    np.testing.assert_array_equal(saturate_velocity(np.array([1.0, 2.0, 2.0]), 10.0), [1.0, 2.0, 2.0])


def test_saturation_climb_limit() -> None:
    v = saturate_velocity(np.array([0.0, 1.0, -10.0]), 15.0, max_climb_m_s=2.0)
    assert abs(v[2]) == pytest.approx(2.0)
    assert v[1] / v[2] == pytest.approx(1.0 / -10.0)


@given(st.lists(finite, min_size=3, max_size=3), st.floats(0.1, 100))
def test_saturation_never_exceeds(vec: list[float], limit: float) -> None:
    assert np.linalg.norm(saturate_velocity(np.array(vec), limit)) <= limit * (1 + 1e-12)


@given(
    st.lists(finite, min_size=3, max_size=3),
    st.lists(finite, min_size=3, max_size=3).map(lambda v: np.array(v)),
    st.floats(0.1, 100),
    st.one_of(st.none(), st.floats(0.1, 10)),
)
def test_the_float_saturation_is_the_array_one(
    vec: list[float], many: np.ndarray, limit: float, climb: float | None
) -> None:
    # the bridge's per-setpoint path (floats) against the (N, 3) array form, which is computed
    # apart (norm, minimum), row by row; a (3,) array goes through the float path itself
    out = saturate_velocity_floats(*vec, limit, climb)
    assert all(type(v) is float for v in out)
    rows = saturate_velocity(np.stack([np.array(vec), many]), limit, climb)
    np.testing.assert_allclose(rows[0], out, rtol=1e-15, atol=0)
    assert tuple(saturate_velocity(np.array(vec), limit, climb).tolist()) == out


def test_saturation_refuses_nan() -> None:
    with pytest.raises(ValueError, match="finite"):
        saturate_velocity(np.array([np.nan, 0.0, 0.0]), 5.0)
    with pytest.raises(ValueError, match="finite"):
        saturate_velocity_floats(0.0, np.inf, 0.0, 5.0)


def test_type_masks_are_the_documented_numbers() -> None:
    assert TYPE_MASK_VELOCITY_ONLY == 0x0DC7 == 3527
    assert TYPE_MASK_POSITION_ONLY == 0x0DF8 == 3576
    assert setpoint_kind(3527) == "velocity"
    assert setpoint_kind(3527 | 1 << 9) == "velocity"
    assert setpoint_kind(3576) == "position"
    assert setpoint_kind(0) == "unsupported"  # everything used: position+velocity+accel+yaw


def test_type_mask_names() -> None:
    text = describe_type_mask(3527)
    assert text.startswith("velocity-only")
    for name in ("X", "Y", "Z", "AX", "AY", "AZ", "YAW", "YAW_RATE"):
        assert name in text.split("(")[1]
    assert "VX" not in text
    assert "unknown bits" in describe_type_mask(0x1DC7)


def test_frame_names() -> None:
    assert frame_name(1) == "MAV_FRAME_LOCAL_NED"
    assert frame_name(8) == "MAV_FRAME_BODY_NED"
    assert frame_name(250) == "UNKNOWN(250)"
