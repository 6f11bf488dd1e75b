"""The host-namespace plan is pure: names, addresses, commands and placement, checked without root."""

from __future__ import annotations

import ipaddress

import pytest

from lab.netns import (
    HostPlan,
    cross_host_link_overrides,
    loss_per_mille,
    loss_ruleset,
    plan_hosts,
)

PRIVATE_OR_PUBLIC = [ipaddress.ip_network(n) for n in ("10.0.0.0/8", "172.16.0.0/12", "192.168.0.0/16")]


def test_addresses_are_loopback_only_and_distinct() -> None:
    for run_id in ("000000", "abcdef", "ffffff", "123456"):
        plan = HostPlan(run_id, 8)
        addresses = [ipaddress.ip_address(plan.address(k)) for k in range(8)]
        assert len(set(addresses)) == 8
        for addr in addresses:
            assert addr in ipaddress.ip_network("127.0.0.0/8")
            assert addr not in ipaddress.ip_network("127.0.0.0/16")  # the machine's own loopback services
            assert not any(addr in net for net in PRIVATE_OR_PUBLIC)


def test_every_address_in_the_commands_is_loopback() -> None:
    plan = HostPlan("a1b2c3", 3)
    for argv in plan.setup_commands():
        for word in argv:
            if word.count(".") == 3 and word.split("/")[0].replace(".", "").isdigit():
                assert ipaddress.ip_interface(word).ip in ipaddress.ip_network("127.0.0.0/8"), argv


def test_names_carry_the_prefix_and_fit_interface_limits() -> None:
    plan = HostPlan("a1b2c3", 64)
    for ns in plan.namespaces:
        assert ns.startswith("cgvf-a1b2c3-")
    for k in (0, 9, 63):
        assert len(plan.host_veth(k)) <= 15 and len(plan.bridge_veth(k)) <= 15
    assert plan.exec_prefix(2) == ["ip", "netns", "exec", "cgvf-a1b2c3-h2"]


def test_route_localnet_is_set_for_every_host_veth_and_ipv6_is_off() -> None:
    plan = HostPlan("a1b2c3", 3)
    flat = [" ".join(argv) for argv in plan.setup_commands()]
    for k in range(3):
        assert any(
            f"net.ipv4.conf.{plan.host_veth(k)}.route_localnet=1" in c
            and "net.ipv4.conf.all.route_localnet=1" in c
            for c in flat
        )
    for ns in plan.namespaces:
        assert any(ns in c and "net.ipv6.conf.default.disable_ipv6=1" in c for c in flat)


@pytest.mark.parametrize(
    ("run_id", "hosts", "field"),
    [
        ("xyz", 2, "run_id"),
        ("ABCDEF", 2, "run_id"),
        ("abcdef", 0, "hosts"),
        ("abcdef", 65, "hosts"),
        ("abcdef", True, "hosts"),
    ],
)
def test_bad_plans_name_the_field(run_id: str, hosts: int, field: str) -> None:
    with pytest.raises(ValueError, match=f"^{field}:"):
        HostPlan(run_id, hosts)


def test_host_index_is_checked() -> None:
    with pytest.raises(ValueError, match="^host:"):
        HostPlan("abcdef", 2).address(2)


def test_loss_rule_uses_numgen_per_mille() -> None:
    assert loss_per_mille(0.05) == 50
    assert "numgen random mod 1000 < 200 counter drop" in loss_ruleset(0.2)
    assert "hook forward" in loss_ruleset(0.2)
    for bad in (-0.1, 1.5, float("nan"), True):
        with pytest.raises(ValueError, match="^host_loss:"):
            loss_per_mille(bad)


def test_agents_round_robin_target_and_recorder_apart() -> None:
    placement = plan_hosts(range(22), 3)
    assert [placement.agents[i] for i in range(6)] == [0, 1, 2, 0, 1, 2]
    counts = [sum(1 for h in placement.agents.values() if h == k) for k in range(3)]
    assert counts == [8, 7, 7]
    assert placement.host_of("target") == 0 and placement.host_of("recorder") == 2
    assert placement.host_of("agent-4") == 1
    assert plan_hosts([0, 1], 1).recorder == 0


def test_cross_host_overrides_cover_exactly_the_links_between_hosts() -> None:
    placement = plan_hosts(range(4), 2)  # hosts 0: 0, 2 (+ target), 1: 1, 3
    rules = cross_host_link_overrides(placement, ["target", 0, 1, 2, 3], [0, 1, 2, 3], 0.03)
    pairs = {(r["from"], r["to"]) for r in rules}
    assert (0, 1) in pairs and (1, 0) in pairs and ("target", 3) in pairs
    assert (0, 2) not in pairs and ("target", 2) not in pairs and (1, 1) not in pairs
    assert all(r["delay_s"] == 0.03 for r in rules)
    assert len(pairs) == 8 + 2
    with pytest.raises(ValueError, match="^host_delay_s:"):
        cross_host_link_overrides(placement, [0], [1], -1.0)


def test_children_run_in_their_host_and_connect_to_its_router() -> None:
    from lab.launcher import ChildSpec, place_on_hosts, with_clock_offsets

    plan = HostPlan("a1b2c3", 2)
    placement = plan_hosts([0, 1, 2], 2)
    routers = [f"tcp/{plan.address(k)}:7447" for k in range(2)]
    specs = [
        ChildSpec(name, ["cgvf-x", "--connect", "unixsock-stream//run/x.sock", "--id", "1"], True)
        for name in ("recorder", "target", "agent-0", "agent-1", "agent-2")
    ]
    placed = {
        s.name: s.argv for s in place_on_hosts(with_clock_offsets(specs, {1: 0.25}), plan, placement, routers)
    }
    assert placed["agent-1"][:4] == plan.exec_prefix(1)
    assert placed["agent-1"][placed["agent-1"].index("--connect") + 1] == routers[1]
    assert placed["agent-1"][-2:] == ["--clock-offset-s", "0.25"]
    assert "--clock-offset-s" not in placed["agent-2"]
    assert placed["agent-2"][:4] == plan.exec_prefix(0)
    assert placed["recorder"][:4] == plan.exec_prefix(1) and placed["target"][:4] == plan.exec_prefix(0)


def test_not_root_is_a_one_line_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import lab.netns as netns

    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)
    with pytest.raises(netns.NetnsError, match=r"^cgvf up --hosts: needs root") as info:
        netns.HostNetwork(2).open()
    assert "\n" not in str(info.value)


def test_routes_between_hosts_are_tuned_and_only_when_asked() -> None:
    from lab.netns import TUNED_RTO_MIN_MS

    plan = HostPlan("a1b2c3", 3)
    flat = [" ".join(argv) for argv in plan.setup_commands()]
    for k in range(3):
        route = [c for c in flat if c.startswith(f"ip -n {plan.host_ns(k)} route replace")]
        assert len(route) == 1, flat
        assert f"127.{plan.octet}.0.0/24 dev {plan.host_veth(k)} " in route[0]
        assert f"src {plan.address(k)} " in route[0]
        assert route[0].endswith(f"rto_min {TUNED_RTO_MIN_MS}ms quickack 1")
        assert f"ip netns exec {plan.host_ns(k)} sysctl -q -w net.ipv4.tcp_thin_linear_timeouts=1" in flat
    # the route is replaced after the address that creates it exists
    assert flat.index(f"ip -n {plan.host_ns(0)} addr add {plan.address(0)}/24 dev {plan.host_veth(0)}") < min(
        i for i, c in enumerate(flat) if " route replace " in c
    )
    untuned = [" ".join(argv) for argv in HostPlan("a1b2c3", 3, tcp_tuned=False).setup_commands()]
    assert not any("rto_min" in c or "thin_linear" in c for c in untuned)


def test_host_transport_is_checked_and_names_the_routers_endpoints() -> None:
    from lab.netns import HostNetwork

    address = HostPlan("a1b2c3", 2).address(1)
    assert HostNetwork(2, run_id="a1b2c3").router_endpoint(1) == f"tls/{address}:7447"
    assert HostNetwork(2, run_id="a1b2c3", transport="quic").router_endpoint(0).startswith("quic/127.")
    with pytest.raises(ValueError, match=r"^host_transport: must be one of tls, quic, got 'udp'$"):
        HostNetwork(2, transport="udp")


def test_up_flags_choose_the_routers_transport_and_tcp_tuning() -> None:
    import argparse

    from lab.launcher import add_up_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_up_arguments(parser)
    default = config_from_args(parser.parse_args(["s.toml", "--out", "o", "--hosts", "3"]))
    assert (default.host_transport, default.host_tcp_tuned) == ("tls", True)
    flags = ["--hosts", "3", "--host-transport", "quic", "--host-tcp-defaults"]
    chosen = config_from_args(parser.parse_args(["s.toml", "--out", "o", *flags]))
    assert (chosen.host_transport, chosen.host_tcp_tuned) == ("quic", False)
