"""The senders' encoders without a message object (``wire.encode_robot_state``,
``wire.encode_velocity_command``, ``wire.encode_vehicle_pose``): the message's bytes for every input it accepts, and its
error, naming the field, for every input it refuses."""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from swarm import messages as wire


def outcome(make: Callable[[], bytes]) -> tuple[str, Any]:
    try:
        return "ok", make()
    except Exception as error:  # the kind and the text must agree
        return type(error).__name__, str(error)


def random_floats(rng: random.Random, count: int) -> tuple[float, ...]:
    return tuple(rng.choice((rng.uniform(-1e3, 1e3), 0.0, -0.0, 1e-300, math.inf, math.nan)) for _ in range(count))


def test_a_robot_state_encodes_to_the_messages_bytes() -> None:
    rng = random.Random(7)
    for _ in range(2000):
        robot_id = rng.choice((0, 1, rng.randrange(wire.MAX_ROBOT_ID + 1), wire.MAX_ROBOT_ID))
        seq = rng.choice((0, 1, rng.randrange(2**32), 2**32 - 1))
        t, bound = random_floats(rng, 2)
        args = (robot_id, seq, t, random_floats(rng, 2), random_floats(rng, 2), bound)
        got = wire.encode_robot_state(*args)
        assert got == wire.RobotState(*args).to_bytes()
        # and a receiver reads it back (non-finite values aside, which it refuses)
        if all(map(math.isfinite, (t, bound, *args[3], *args[4]))):
            back = wire.RobotState.from_bytes(got)
            assert (back.robot_id, back.seq, back.omega_rad) == (robot_id, seq, args[3])


def test_a_velocity_command_encodes_to_the_messages_bytes() -> None:
    rng = random.Random(8)
    for _ in range(2000):
        args = (rng.randrange(1000), rng.randrange(2**32), rng.uniform(-10, 100), random_floats(rng, 3))
        assert wire.encode_velocity_command(*args) == wire.VelocityCommand(*args).to_bytes()


STATE_EDGES = [
    (3, 17, 1, (0, 1), [0.1, 0.2], 1),  # ints for floats, a list for a pair
    (True, 17, 1.25, (0.5, -0.25), (0.1, 0.2), 0.75),  # a bool for the id
    (np.int64(3), 1, 1.5, (0.5, 0.1), (0.1, 0.2), 0.3),  # numpy integers and floats
    (3, 1, np.float64(1.5), np.array([0.5, 0.1]), (0.1, 0.2), np.float32(0.3)),
    (3, 1, "1.5", (0.5, -0.25), (0.1, 0.2), 0.75),  # a number as text: the message takes it
    (3, -1, 1.25, (0.5, -0.25), (0.1, 0.2), 0.75),  # out of range
    (3, 2**32, 1.25, (0.5, -0.25), (0.1, 0.2), 0.75),
    (2**31, 1, 1.25, (0.5, -0.25), (0.1, 0.2), 0.75),
    (3, 1, 1.5, (0.5,), (0.1, 0.2), 0.75),  # wrong lengths
    (3, 1, 1.5, (0.5, 1, 2), (0.1, 0.2), 0.75),
    (3, 1, 1.5, (0.5, "x"), (0.1, 0.2), 0.75),  # not a number
    (3, 1, 1.5, (0.5, 0.1), (0.1, 0.2), None),
    (3, 1.0, 1.5, (0.5, 0.1), (0.1, 0.2), 0.3),  # a float for the sequence number
]


@pytest.mark.parametrize("args", STATE_EDGES, ids=range(len(STATE_EDGES)))
def test_a_robot_state_that_is_not_plain_is_the_messages_to_judge(args: tuple[Any, ...]) -> None:
    assert outcome(lambda: wire.encode_robot_state(*args)) == outcome(lambda: wire.RobotState(*args).to_bytes())


COMMAND_EDGES = [
    (3, 1, 0.5, (1, 2, 3)),
    (3, 1, 0.5, np.array([1.0, 2.0, 3.0])),
    (3, 1, 0.5, (1.0, 2.0)),
    (3, 1, 0.5, (1.0, 2.0, "z")),
    (-3, 1, 0.5, (1.0, 2.0, 3.0)),
    (3, 2**32, 0.5, (1.0, 2.0, 3.0)),
    (3, 1, None, (1.0, 2.0, 3.0)),
]


@pytest.mark.parametrize("args", COMMAND_EDGES, ids=range(len(COMMAND_EDGES)))
def test_a_velocity_command_that_is_not_plain_is_the_messages_to_judge(args: tuple[Any, ...]) -> None:
    assert outcome(lambda: wire.encode_velocity_command(*args)) == outcome(
        lambda: wire.VelocityCommand(*args).to_bytes()
    )


def test_a_vehicle_pose_encodes_to_the_messages_bytes() -> None:
    rng = random.Random(9)
    for _ in range(2000):
        robot_id = rng.choice((0, rng.randrange(wire.MAX_ROBOT_ID + 1), wire.MAX_ROBOT_ID))
        (t,) = random_floats(rng, 1)
        args = (robot_id, rng.randrange(2**32), t, random_floats(rng, 3), random_floats(rng, 3))
        got = wire.encode_vehicle_pose(*args)
        assert got == wire.VehiclePose(*args).to_bytes()
        if all(map(math.isfinite, (t, *args[3], *args[4]))):
            back = wire.VehiclePose.from_bytes(got, wire.keys.pose("demo", robot_id))
            assert (back.robot_id, back.seq, back.t_send, back.pos_enu_m, back.vel_enu_m_s) == args


POSE_EDGES = [
    (3, 1, 0.5, (1, 2, 3), [0.1, 0.2, 0.3]),  # ints for floats, a list for a triple
    (True, 1, 0.5, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)),  # a bool for the id
    (np.int64(3), 1, 0.5, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)),
    (3, 1, np.float64(0.5), np.array([1.0, 2.0, 3.0]), (np.float32(0.1), 0.0, 0.0)),
    (3, 1, 0.5, (1.0, 2.0), (0.0, 0.0, 0.0)),  # wrong lengths
    (3, 1, 0.5, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 0.0)),
    (3, 1, 0.5, (1.0, 2.0, "z"), (0.0, 0.0, 0.0)),  # not a number
    (3, 1, "0.5", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)),  # a number as text: the message takes it
    (-3, 1, 0.5, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)),  # out of range
    (2**31, 1, 0.5, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)),
    (3, 2**32, 0.5, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)),
    (3, 1, None, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)),
]


@pytest.mark.parametrize("args", POSE_EDGES, ids=range(len(POSE_EDGES)))
def test_a_vehicle_pose_that_is_not_plain_is_the_messages_to_judge(args: tuple[Any, ...]) -> None:
    assert outcome(lambda: wire.encode_vehicle_pose(*args)) == outcome(lambda: wire.VehiclePose(*args).to_bytes())
