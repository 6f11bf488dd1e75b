"""``[mavlink]`` for vehicles named by URL (issue 10): parsing, round trip, the launcher's plan,
and the geometry of per-vehicle origins."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bridge.frames import VehicleTransform, geodetic_to_enu_m, origin_from_home
from lab.launcher import plan
from swarm.fields import ScenarioError
from swarm.scenario import loads_scenario, scenario_to_toml

ROOT = Path(__file__).resolve().parents[2]
SITL = (ROOT / "scenarios/paper-torus-mavlink.toml").read_text()


def _sitl(mavlink_extra: str, count: int = 3) -> str:
    """The shipped MAVLink scenario with ``count`` robots; ``[[mavlink.vehicle]]`` tables go last."""
    text = SITL.replace("count = 22", f"count = {count}")
    keys, _, tables = mavlink_extra.partition("[[")
    for line in keys.splitlines():  # a key given here replaces the file's
        name = line.split("=")[0].strip()
        text = "\n".join(row for row in text.splitlines() if not row.startswith(f"{name} ")) + "\n"
    text = text.replace('[mavlink]\nprofile = "ardupilot"', '[mavlink]\nprofile = "ardupilot"\n' + keys)
    return text + ("\n[[" + tables if tables else "")


def test_a_url_template_names_every_vehicle_and_no_simhost_is_started() -> None:
    scenario = loads_scenario(_sitl('url = "tcp:127.0.0.1:{sitl}"\n'))
    mav = scenario.mavlink
    assert mav.real_vehicles
    assert [mav.url_of(i) for i in range(3)] == [f"tcp:127.0.0.1:{5760 + 10 * i}" for i in range(3)]
    specs = {s.name: s for s in plan(scenario, Path("s.toml"), Path("/tmp/o"), "tcp/127.0.0.1:1", None, 5.0)}
    assert "simhost" not in specs and "bridge" in specs
    assert "--base-port" not in specs["bridge"].argv


def test_per_vehicle_url_origin_and_unsigned_round_trip() -> None:
    extra = (
        'url = "udpout:10.0.0.{id}:14550"\n'
        '[[mavlink.vehicle]]\nid = 1\nurl = "serial:/dev/ttyUSB0:57600"\norigin_enu_m = [5.0, -2.0, 12.0]\n'
        "unsigned = true\n"
    )
    scenario = loads_scenario(_sitl(extra))
    mav = scenario.mavlink
    assert mav.url_of(0) == "udpout:10.0.0.0:14550" and mav.url_of(1) == "serial:/dev/ttyUSB0:57600"
    assert mav.origin_of(1) == (5.0, -2.0, 12.0) and mav.origin_of(0) is None
    assert mav.signed(0) and not mav.signed(1)
    assert loads_scenario(scenario_to_toml(scenario)) == scenario


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ('url = "tcp:127.0.0.1:{nope}"\n', "mavlink.url: placeholders may be {id}, {port}, {sitl}"),
        ('url = "127.0.0.1"\n', "mavlink.url: expected a connection string"),
        ('url = "tcp:127.0.0.1:5760"\n', "mavlink.vehicle: robots 0 and 1 share the URL"),
        ('dynamics = "fast"\n', "mavlink.dynamics: must be one of"),
        ("[[mavlink.vehicle]]\nid = 0\nurl = 3\n", "mavlink.vehicle[0].url: must be a string"),
        (
            '[[mavlink.vehicle]]\nid = 0\nurl = "tcp:127.0.0.1:5760"\n',
            "mavlink.url: robot 1 has no vehicle URL",
        ),
    ],
)
def test_bad_vehicle_urls_name_the_field(extra: str, message: str) -> None:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(_sitl(extra))
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_a_vehicle_at_the_swarm_home_keeps_the_shared_origin() -> None:
    home = (47.397742, 8.545594, 488.0)
    assert origin_from_home(home, home, np.zeros(3), (0.0, 0.0, 10.0)) == pytest.approx((0.0, 0.0, 10.0))


def test_a_vehicle_homed_east_sees_the_swarm_origin_to_its_west() -> None:
    home = (47.397742, 8.545594, 488.0)
    east_30m = (home[0], home[1] + np.degrees(30.0 / (6_378_137.0 * np.cos(np.radians(home[0])))), 490.0)
    assert geodetic_to_enu_m(east_30m, home) == pytest.approx((30.0, 0.0, 2.0), abs=1e-6)
    # its EKF origin is 4 m north of its home (HOME_POSITION x = -4 m in its local NED)
    origin = origin_from_home(home, east_30m, np.array([-4.0, 0.0, 0.0]), (0.0, 0.0, 10.0))
    assert origin == pytest.approx((-30.0, -4.0, 8.0), abs=1e-6)
    # the swarm origin, mapped into that vehicle's local frame and back, is the swarm origin
    t = VehicleTransform(origin)
    assert t.pos_local_ned_to_swarm_enu(t.pos_swarm_enu_to_local_ned(np.zeros(3))) == pytest.approx(
        np.zeros(3)
    )


def test_the_phase_label_carries_the_vehicles_last_words_without_key_characters() -> None:
    from types import SimpleNamespace

    from bridge.bridge import phase_label
    from bridge.startup import Phase

    vehicle = SimpleNamespace(statustexts=[(9.0, "PreArm: Need Position Estimate #1/2 *?$")])
    link = SimpleNamespace(
        sequence=SimpleNamespace(phase=Phase.ARM, vehicle=vehicle),
        problem=None,
        origin_known=True,
        clock=lambda: 10.0,
    )
    assert phase_label(link) == "arm (PreArm: Need Position Estimate 12)"  # type: ignore[arg-type]
    link.clock = lambda: 30.0  # an old text is no reason
    assert phase_label(link) == "arm"  # type: ignore[arg-type]
    link.origin_known = False
    assert phase_label(link) == "arm (waiting for HOME_POSITION)"  # type: ignore[arg-type]
    link.sequence.phase, link.origin_known = Phase.STREAM, True
    assert phase_label(link) == "stream"  # type: ignore[arg-type]
