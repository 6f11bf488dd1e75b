"""Real Zenoh sessions on a free loopback port, multicast scouting off: router + two clients."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator

import pytest
import support
import zenoh

from lab.router import run_router
from swarm.messages import RejectCounter, RobotState, SequenceGuard, decode_or_count, keys
from swarm.zenoh_session import free_tcp_port, tcp_endpoint, zenoh_config

SWARM = "itest"
DEADLINE_S = 10.0


def wait_for(predicate: Callable[[], bool], timeout_s: float = DEADLINE_S) -> bool:
    return support.wait_for(predicate, timeout_s, 0.01)


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    endpoint = tcp_endpoint(free_tcp_port())
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=run_router, args=([endpoint], stop), kwargs={"on_ready": ready.set},
                              daemon=True)
    thread.start()
    assert ready.wait(DEADLINE_S), "router did not open"
    yield endpoint
    stop.set()
    thread.join(DEADLINE_S)
    assert not thread.is_alive()


def client(endpoint: str) -> zenoh.Session:
    return zenoh.open(zenoh_config(mode="client", connect=[endpoint]))


def test_config_is_loopback_and_multicast_off() -> None:
    config = zenoh_config(mode="router")
    assert '"tcp/127.0.0.1:7447"' in config.get_json("listen/endpoints")
    assert config.get_json("scouting/multicast/enabled") == "false"
    client_config = zenoh_config()
    assert config.get_json("mode") == '"router"' and client_config.get_json("mode") == '"client"'
    assert client_config.get_json("scouting/gossip/enabled") == "false"
    assert '"tcp/127.0.0.1:7447"' in client_config.get_json("connect/endpoints")
    with pytest.raises(ValueError, match="zenoh connect"):
        zenoh_config(connect=["127.0.0.1:7447"])
    with pytest.raises(ValueError, match="zenoh mode"):
        zenoh_config(mode="server")


def test_robot_state_round_trip_and_malformed_payload_counted(router_endpoint: str) -> None:
    received: list[RobotState] = []
    rejects = RejectCounter()
    guard = SequenceGuard()

    def on_sample(sample: zenoh.Sample) -> None:
        msg = decode_or_count(RobotState, sample.payload.to_bytes(), sample.key_expr, rejects, guard)
        if msg is not None:
            received.append(msg)

    with client(router_endpoint) as sender, client(router_endpoint) as receiver:
        subscriber = receiver.declare_subscriber(keys.omega_all(SWARM), on_sample)
        publisher = sender.declare_publisher(keys.omega(SWARM, 3))
        # a subscription propagates asynchronously: publish until the first sample is seen
        seq = 0

        def first_arrives() -> bool:
            nonlocal seq
            seq += 1
            publisher.put(RobotState(3, seq, 0.01 * seq, (0.1, 0.2), (1.0, -1.0)).to_bytes())
            return bool(received)

        assert wait_for(first_arrives)
        assert received[0].robot_id == 3 and received[0].omega_rad == (0.1, 0.2)

        # malformed: junk, a NaN, a lying id on its key, and a replay of an old seq
        publisher.put(b"not a message")
        publisher.put(RobotState(3, seq + 1, 0.0, (float("nan"), 0.0), (0.0, 0.0)).to_bytes())
        sender.put(keys.omega(SWARM, 4), RobotState(3, seq + 2, 0.0, (0.0, 0.0), (0.0, 0.0)).to_bytes())
        publisher.put(RobotState(3, 1, 0.0, (0.0, 0.0), (0.0, 0.0)).to_bytes())
        # ... and the subscriber keeps working afterwards
        count_before = len(received)
        publisher.put(RobotState(3, seq + 10, 1.0, (0.5, 0.5), (0.0, 0.0)).to_bytes())
        assert wait_for(lambda: len(received) > count_before)
        assert received[-1].seq == seq + 10 and received[-1].omega_rad == (0.5, 0.5)
        assert rejects.as_dict() == {"magic": 1, "non_finite": 1, "id_mismatch": 1, "seq_backwards": 1}
        subscriber.undeclare()


def test_liveliness_token_appears_and_disappears(router_endpoint: str) -> None:
    alive: set[str] = set()
    lock = threading.Lock()

    def on_change(sample: zenoh.Sample) -> None:
        with lock:
            if sample.kind == zenoh.SampleKind.PUT:
                alive.add(str(sample.key_expr))
            else:
                alive.discard(str(sample.key_expr))

    token_key = keys.alive(SWARM, "agent", 7)
    with client(router_endpoint) as watcher:
        subscriber = watcher.liveliness().declare_subscriber(keys.alive_all(SWARM), on_change, history=True)
        agent = client(router_endpoint)
        token = agent.liveliness().declare_token(token_key)
        assert wait_for(lambda: token_key in alive), "token never appeared"
        agent.close()  # the process 'dies': its session closes without undeclaring the token
        assert wait_for(lambda: token_key not in alive), "token did not disappear with its session"
        del token
        subscriber.undeclare()


def test_client_fails_clearly_without_router() -> None:
    endpoint = tcp_endpoint(free_tcp_port())
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(mode="client", connect=[endpoint], connect_timeout_s=0.2))


def test_peer_to_peer_without_router() -> None:
    endpoint = tcp_endpoint(free_tcp_port())
    got: list[RobotState] = []
    with zenoh.open(zenoh_config(mode="peer", listen=[endpoint])) as listener, \
            zenoh.open(zenoh_config(mode="peer", connect=[endpoint])) as dialer:
        def on_sample(sample: zenoh.Sample) -> None:
            got.append(RobotState.from_bytes(sample.payload.to_bytes(), sample.key_expr))

        listener.declare_subscriber(keys.omega(SWARM, 2), on_sample)
        seq = 0

        def heard() -> bool:
            nonlocal seq
            seq += 1
            dialer.put(keys.omega(SWARM, 2), RobotState(2, seq, 0.0, (0.3, 0.4), (0.0, 0.0)).to_bytes())
            return bool(got)

        assert wait_for(heard)
        assert got[0].robot_id == 2


def test_config_file_is_a_base_that_flags_override(tmp_path: pytest.TempPathFactory) -> None:
    path = tmp_path / "zenoh.json5"  # type: ignore[operator]
    path.write_text('{ mode: "peer", scouting: { multicast: { enabled: true } } }')
    from_file = zenoh_config(config_file=path, multicast_scouting=None)
    assert from_file.get_json("mode") == '"peer"'
    assert from_file.get_json("scouting/multicast/enabled") == "true"
    overridden = zenoh_config(config_file=path, mode="client", connect=["tcp/127.0.0.1:9"])
    assert overridden.get_json("mode") == '"client"'
    assert overridden.get_json("scouting/multicast/enabled") == "false"
    assert "tcp/127.0.0.1:9" in overridden.get_json("connect/endpoints")
    with pytest.raises(ValueError, match="zenoh config file"):
        zenoh_config(config_file=path.with_name("missing.json5"))


def test_cli_arguments_build_the_config() -> None:
    import argparse

    from swarm.zenoh_session import add_zenoh_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    args = parser.parse_args(["--connect", "tcp/127.0.0.1:7500", "--connect", "tcp/127.0.0.1:7501"])
    config = config_from_args(args)
    assert config.get_json("mode") == '"client"'
    assert "7500" in config.get_json("connect/endpoints") and "7501" in config.get_json("connect/endpoints")
    router_args = parser.parse_args(["--zenoh-mode", "router", "--listen", "tcp/127.0.0.1:7600"])
    assert '"tcp/127.0.0.1:7600"' in config_from_args(router_args).get_json("listen/endpoints")
    with pytest.raises(ValueError, match="zenoh listen"):
        config_from_args(parser.parse_args(["--listen", "nonsense"]))
