"""A publisher or subscriber of stamped probes, run inside a host namespace (by file path, so it
needs nothing of the project installed): ``netns_probe.py pub|sub ENDPOINT KEY ...``.

- ``pub ENDPOINT KEY RATE_HZ COUNT``: waits until a subscriber matches, then publishes COUNT
  probes (``<seq u32><t_send f64>``, ``time.time()``) at RATE_HZ; prints ``sent N``.
- ``sub ENDPOINT KEY SECONDS``: prints ``ready`` once declared, then after SECONDS (or at the
  first probe whose seq is 2**32-1, the end marker) prints one JSON line ``{"rx": [[seq, t_send,
  t_recv], ...]}``. Both ends read the same machine's clock, so ``t_recv - t_send`` is latency.
"""

from __future__ import annotations

import json
import struct
import sys
import threading
import time

import zenoh

_PROBE = struct.Struct("<Id")
END_SEQ = 2**32 - 1


def _session(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("connect/timeout_ms", "10000")
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    return zenoh.open(config)


def pub(endpoint: str, key: str, rate_hz: float, count: int) -> int:
    with _session(endpoint) as session:
        publisher = session.declare_publisher(key)
        deadline = time.monotonic() + 20.0
        while not publisher.matching_status.matching:
            if time.monotonic() > deadline:
                print("no subscriber matched", file=sys.stderr)
                return 1
            time.sleep(0.05)
        time.sleep(0.2)  # the route through both routers settles
        period = 1.0 / rate_hz
        start = time.monotonic()
        for seq in range(count):
            delay = start + seq * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            publisher.put(_PROBE.pack(seq, time.time()))
        for _ in range(20):  # the end marker, repeated: it may itself be delayed
            publisher.put(_PROBE.pack(END_SEQ, time.time()))
            time.sleep(0.05)
        print(f"sent {count}", flush=True)
    return 0


def sub(endpoint: str, key: str, seconds: float) -> int:
    rx: list[tuple[int, float, float]] = []
    done = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        t_recv = time.time()
        data = bytes(sample.payload.to_bytes())
        if len(data) != _PROBE.size:
            return
        seq, t_send = _PROBE.unpack(data)
        if seq == END_SEQ:
            done.set()
            return
        rx.append((seq, t_send, t_recv))

    with _session(endpoint) as session:
        session.declare_subscriber(key, on_sample)
        print("ready", flush=True)
        done.wait(seconds)
        print(json.dumps({"rx": rx}), flush=True)
    return 0


def main(argv: list[str]) -> int:
    if argv[:1] == ["pub"] and len(argv) == 5:
        return pub(argv[1], argv[2], float(argv[3]), int(argv[4]))
    if argv[:1] == ["sub"] and len(argv) == 4:
        return sub(argv[1], argv[2], float(argv[3]))
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
