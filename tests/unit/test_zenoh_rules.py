"""The rules ``cgvf up`` gives the router, as data (no session): who may publish what."""

from __future__ import annotations

import pytest

from lab.router import check_secured_endpoints, is_loopback_endpoint
from swarm.messages import keys
from swarm.zenoh_security import OBSERVER, ROUTER_USER, access_control, swarm_members

SWARM = "unit"


def _allowed(acl: dict, user: str, message: str, flow: str) -> set[str]:
    subjects = {s["id"] for s in acl["subjects"] if user in s.get("usernames", [])}
    rule_ids = {r for p in acl["policies"] if subjects & set(p["subjects"]) for r in p["rules"]}
    return {k for r in acl["rules"] if r["id"] in rule_ids and message in r["messages"] and flow in r["flows"]
            for k in r["key_exprs"]}


@pytest.mark.parametrize("mavlink", [False, True])
def test_every_publication_key_has_exactly_one_owner(mavlink: bool) -> None:
    members = swarm_members(SWARM, [0, 1, 5], mavlink)
    published = [k for m in members for k in m.publishes]
    assert len(published) == len(set(published))
    tokens = [k for m in members for k in m.tokens]
    assert len(tokens) == len(set(tokens))
    assert next(m for m in members if m.name == "recorder").publishes == ()
    assert next(m for m in members if m.name == OBSERVER).publishes == ()


def test_a_robot_may_put_only_under_its_own_keys() -> None:
    acl = access_control(SWARM, swarm_members(SWARM, [0, 1], mavlink=True))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    own = _allowed(acl, "agent-1", "put", "ingress")
    assert own == {keys.omega(SWARM, 1), keys.omega_cell_any(SWARM, 1), keys.omega_slow(SWARM, 1),
                   keys.estimate(SWARM, 1), keys.diag(SWARM, 1), keys.stats(SWARM, "agent", 1),
                   keys.cmd(SWARM, 1)}
    # a robot hears every state of either scheme (cells and slow copies); the recorder the full-rate ones
    assert keys.omega_any(SWARM) in _allowed(acl, "agent-1", "put", "egress")
    assert keys.omega_slow_all(SWARM) not in _allowed(acl, "recorder", "put", "egress")
    assert keys.omega_cells_all(SWARM) in _allowed(acl, "recorder", "put", "egress")
    assert _allowed(acl, "agent-1", "liveliness_token", "ingress") == {
        keys.alive(SWARM, "agent", 1), keys.ready(SWARM, "agent", 1)}
    # only the target announces the epoch (the start barrier) and answers queries for it
    assert _allowed(acl, "target", "put", "ingress") == {keys.target(SWARM), keys.epoch(SWARM)}
    assert _allowed(acl, "target", "declare_queryable", "ingress") == {keys.epoch(SWARM)}
    assert _allowed(acl, "agent-1", "declare_queryable", "ingress") == set()
    assert _allowed(acl, "recorder", "put", "ingress") == set()
    assert _allowed(acl, "bridge", "put", "ingress") == {keys.pose(SWARM, 0), keys.pose(SWARM, 1)}
    assert _allowed(acl, "nobody", "put", "ingress") == set()
    assert keys.pose(SWARM, 1) in _allowed(acl, "agent-1", "put", "egress")
    assert keys.pose(SWARM, 0) not in _allowed(acl, "agent-1", "put", "egress")
    assert _allowed(acl, ROUTER_USER, "put", "ingress") == {f"{keys.prefix(SWARM)}/**"}


@pytest.mark.parametrize(("endpoint", "loopback"), [
    ("tcp/127.0.0.1:7447", True), ("tcp/127.3.0.1:7447", True), ("tcp/[::1]:7447", True),
    ("tcp/localhost:7447", True), ("tcp/0.0.0.0:7447", False), ("tcp/10.0.0.2:7447", False),
    ("tcp/robot.example:7447", False), ("tcp/[::]:7447", False),
])
def test_loopback_endpoints(endpoint: str, loopback: bool) -> None:
    assert is_loopback_endpoint(endpoint) is loopback


def test_plaintext_off_loopback_is_refused_by_name() -> None:
    check_secured_endpoints(["tcp/127.0.0.1:7447", "tls/0.0.0.0:7447"], "router listen")
    with pytest.raises(ValueError, match=r"router listen: tcp/0.0.0.0:7447 is plaintext .* tls/0.0.0.0:7447"):
        check_secured_endpoints(["tcp/0.0.0.0:7447"], "router listen")
