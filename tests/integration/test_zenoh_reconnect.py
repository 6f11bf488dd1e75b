"""A client session outlives its router: ``kill -9`` of ``cgvf router`` and a new router on the same
endpoint, and the clients' subscribers, publishers and liveliness tokens work again (what ``cgvf up``
relies on when it restarts a dead router, lab/launcher.py)."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import zenoh
from test_router import start_router, stop, wait_for

from swarm.zenoh_session import free_tcp_port, tcp_endpoint, zenoh_config


def _ready(process: object) -> None:
    line = process.stdout.readline()  # type: ignore[attr-defined]
    assert line.startswith("router ready"), line


def test_clients_reconnect_to_a_router_restarted_on_the_same_endpoint() -> None:
    endpoint = tcp_endpoint(free_tcp_port())
    router = start_router(endpoint)
    _ready(router)
    lock = threading.Lock()
    samples: list[float] = []
    tokens: list[tuple[float, str]] = []

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            samples.append(time.monotonic())

    def on_token(sample: zenoh.Sample) -> None:
        with lock:
            tokens.append((time.monotonic(), "put" if sample.kind == zenoh.SampleKind.PUT else "delete"))

    try:
        with (
            zenoh.open(zenoh_config(connect=[endpoint])) as publisher_session,
            zenoh.open(zenoh_config(connect=[endpoint])) as subscriber_session,
        ):
            subscriber_session.declare_subscriber("reconnect/**", on_sample)
            subscriber_session.liveliness().declare_subscriber("alive/**", on_token, history=True)
            # kept in a name: a token dropped is undeclared
            token = publisher_session.liveliness().declare_token("alive/publisher")
            publisher = publisher_session.declare_publisher("reconnect/data")

            def heard_since(t: float) -> bool:
                publisher.put(b"x")
                time.sleep(0.02)
                with lock:
                    return any(s > t for s in samples)

            assert wait_for(lambda: heard_since(0.0))
            os.kill(router.pid, signal.SIGKILL)
            router.wait()
            t_dead = time.monotonic()
            assert wait_for(lambda: any(k == "delete" and t > t_dead - 1 for t, k in list(tokens)))
            stop(router)
            router = start_router(endpoint)  # the same port: a client knows no other
            _ready(router)
            assert wait_for(lambda: heard_since(t_dead)), "no sample after the router came back"
            # the token is declared again (possibly before the ready line is read: the client retries)
            assert wait_for(lambda: list(tokens)[-1][1] == "put" and len(tokens) >= 3), tokens
            token.undeclare()
    finally:
        stop(router)


def test_a_client_retries_its_router_within_a_second() -> None:
    """Zenoh's own back-off reaches 4 s between attempts; the swarm's clients cap it at 1 s."""
    config = zenoh_config(connect=["tcp/127.0.0.1:7447"])
    retry = json.loads(config.get_json("connect/retry"))
    assert retry["period_max_ms"] <= 1000
