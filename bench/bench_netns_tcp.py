"""Kernel loss between two peered routers, per transport, against the in-app link model's loss.

Two host namespaces (lab/netns.py), a ``cgvf router`` in each, peered as ``cgvf up --hosts``
peers them (``lab.launcher._start_host_routers``: mutual TLS with the run's certificates,
clients on each host's Unix socket); a publisher client in host 0 sends stamped probes at 50 Hz
to its router, a subscriber client in host 1 receives them from its router. The bridge namespace
drops a fraction P of the frames between the hosts (nftables). Transports between the routers:

- ``tls`` with Linux's TCP defaults (``tcp_tuned=False``: ``rto_min`` 200 ms, delayed ACKs);
- ``tls`` on the tuned route (``rto_min`` 5 ms, ``quickack``, linear thin-stream timeouts), the default;
- ``quic`` (TLS 1.3 over UDP, QUIC's own loss recovery).

For the in-app link model the same P is applied on receive (``swarm.link.LinkModel``) to the
probes of the first loss-0 run, which is what an agent does.

Printed per row: delivered fraction, latency p50/p90/p99/max, the fraction later than 100 ms,
the longest gap between consecutive arrivals (what bounds the age of the freshest state a
receiver holds) and the gaps longer than 0.2 s and 0.5 s (the neighbour timeout). Needs root;
numbers go in bench/README.md and docs/NETWORKED.md.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PROBE = ROOT / "bench" / "netns_probe.py"
ROUTER_PORT = 7447
RATE_HZ = 50.0


def _load_netns():  # noqa: ANN202 (module)
    sys.path.insert(0, str(ROOT))
    from lab import netns

    return netns


@contextlib.contextmanager
def peered_routers(net, log_dir: Path) -> Iterator[list[str]]:  # noqa: ANN001
    """A ``cgvf router`` in every host of ``net``, router k connected to routers 0..k-1; yields
    each host's endpoint. The routers are killed at the end."""
    cgvf = str(Path(sys.executable).with_name("cgvf"))
    endpoints = [f"tcp/{net.address(k)}:{ROUTER_PORT}" for k in range(net.hosts)]
    procs: list[subprocess.Popen[bytes]] = []
    logs = []
    log_dir.mkdir(parents=True, exist_ok=True)
    try:
        for k in range(net.hosts):
            argv = [*net.exec_prefix(k), cgvf, "router", "--listen", endpoints[k]]
            for j in range(k):
                argv += ["--connect", endpoints[j]]
            log = open(log_dir / f"router-{k}.log", "wb")  # noqa: SIM115 (closed in the finally below)
            logs.append(log)
            procs.append(subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
            deadline = time.monotonic() + 20.0
            while b"router ready" not in (log_dir / f"router-{k}.log").read_bytes():
                if time.monotonic() > deadline or procs[-1].poll() is not None:
                    raise RuntimeError(
                        f"router {k} did not come up: {(log_dir / f'router-{k}.log').read_text()}"
                    )
                time.sleep(0.05)
        yield endpoints
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()
        for log in logs:
            log.close()


def probe_across(
    net,
    endpoints: Sequence[str],
    count: int,
    rate_hz: float = RATE_HZ,  # noqa: ANN001
    src: int = 0,
    dst: int = 1,
) -> list[tuple[int, float, float]]:
    """Publish ``count`` probes from host ``src`` to host ``dst``; the (seq, t_send, t_recv) received."""
    key = f"cgvf/probe/{os.getpid()}"
    sub = subprocess.Popen(
        [*net.exec_prefix(dst), sys.executable, str(PROBE), "sub", endpoints[dst], key,
         str(count / rate_hz + 30.0)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        assert sub.stdout is not None
        if sub.stdout.readline().strip() != "ready":
            raise RuntimeError(f"subscriber failed: {sub.stderr.read() if sub.stderr else ''}")
        pub = subprocess.run(
            [*net.exec_prefix(src), sys.executable, str(PROBE), "pub", endpoints[src], key, str(rate_hz),
             str(count)],
            capture_output=True, text=True, timeout=count / rate_hz + 60.0,
        )  # fmt: skip
        if pub.returncode != 0:
            raise RuntimeError(f"publisher failed: {pub.stderr.strip()}")
        out, err = sub.communicate(timeout=60.0)
    finally:
        if sub.poll() is None:
            sub.kill()
            sub.wait()
    line = out.strip().splitlines()[-1] if out.strip() else ""
    if not line.startswith("{"):
        raise RuntimeError(f"subscriber printed nothing: {err.strip()}")
    return [tuple(r) for r in json.loads(line)["rx"]]  # type: ignore[misc]


def summary(rx: Sequence[tuple[int, float, float]], count: int) -> dict[str, float]:
    """Delivered fraction, latency percentiles [ms], late fraction, longest arrival gap [ms]."""
    if not rx:
        return {"delivered": 0.0}
    lat_ms = np.array([(t_recv - t_send) * 1e3 for _, t_send, t_recv in rx])
    arrivals = np.sort(np.array([t_recv for _, _, t_recv in rx]))
    gap_ms = float(np.max(np.diff(arrivals)) * 1e3) if len(arrivals) > 1 else float("nan")
    return {
        "delivered": len({seq for seq, _, _ in rx}) / count,
        "p50_ms": float(np.percentile(lat_ms, 50)),
        "p90_ms": float(np.percentile(lat_ms, 90)),
        "p99_ms": float(np.percentile(lat_ms, 99)),
        "max_ms": float(np.max(lat_ms)),
        "late_100ms": float(np.mean(lat_ms > 100.0)),
        "max_gap_ms": gap_ms,
        "gaps_200ms": int(np.sum(np.diff(arrivals) > 0.2)),
        "gaps_500ms": int(np.sum(np.diff(arrivals) > 0.5)),
    }


def in_app(
    rx: Sequence[tuple[int, float, float]], loss: float, seed: int = 0
) -> list[tuple[int, float, float]]:
    """The probes an agent's link model with loss ``loss`` (no delay) lets through, in order."""
    from swarm.link import LinkConfig, LinkModel

    model = LinkModel(LinkConfig(loss=loss, seed=seed), receiver_id=1)
    kept = []
    for seq, t_send, t_recv in sorted(rx, key=lambda r: r[2]):
        deliver_at = model.decide(0, t_recv, t_send)
        if deliver_at is not None:
            kept.append((seq, t_send, max(t_recv, deliver_at)))
    return kept


@contextlib.contextmanager
def run_routers(net, log_dir: Path) -> Iterator[list[str]]:  # noqa: ANN001
    """The routers ``cgvf up --hosts`` starts (over ``net.transport``, mutual TLS); yields each
    host's client endpoint (its Unix socket). Stopped at the end."""
    sys.path.insert(0, str(ROOT))
    from lab.launcher import _start_host_routers
    from swarm.procs import ProcessGroup

    group = ProcessGroup(log_dir, run_tag=str(log_dir))
    try:
        local, clients = _start_host_routers(group, net, print)
        if not local:
            raise RuntimeError("a router did not come up")
        yield clients
    finally:
        group.stop()


VARIANTS = (("tls, Linux defaults", "tls", False), ("tls, tuned route", "tls", True), ("quic", "quic", True))
"""(row label, transport between the routers, tcp_tuned)."""


def main(losses: Sequence[float] = (0.0, 0.05, 0.2), seconds: float = 60.0,
         variants: Sequence[tuple[str, str, bool]] = VARIANTS) -> None:
    if os.geteuid() != 0:
        print("bench_netns_tcp: needs root (network namespaces); skipped")
        return
    netns = _load_netns()
    count = int(seconds * RATE_HZ)
    rows: list[tuple[str, float, dict[str, float]]] = []
    base: list[tuple[int, float, float]] = []
    for label, transport, tuned in variants:
        with (
            netns.HostNetwork(2, tcp_tuned=tuned, transport=transport) as net,
            run_routers(net, Path(f"/tmp/cgvf-bench-netns-{os.getpid()}-{transport}-{tuned}")) as eps,
        ):
            for loss in losses:
                net.set_loss(loss)
                rx = probe_across(net, eps, count)
                rows.append((label, loss, summary(rx, count)))
                print(label, loss, rows[-1][2], flush=True)
                if loss == 0.0 and not base:
                    base = rx
    for loss in losses:
        rows.append(("in-app model", loss, summary(in_app(base, loss), count)))
    print(f"{count} probes at {RATE_HZ:g} Hz, host 0 -> host 1 through two peered routers")
    header = ("path", "P", "delivered", "p50 ms", "p90 ms", "p99 ms", "max ms", ">100 ms", "max gap ms",
              "gaps > 0.2 s", "gaps > 0.5 s")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for path, loss, s in rows:
        print(
            f"| {path} | {loss:g} | {s['delivered']:.3f} | {s['p50_ms']:.2f} | {s['p90_ms']:.2f} | "
            f"{s['p99_ms']:.1f} | {s['max_ms']:.0f} | {100 * s['late_100ms']:.1f} % | "
            f"{s['max_gap_ms']:.0f} | {s['gaps_200ms']} | {s['gaps_500ms']} |"
        )


if __name__ == "__main__":
    main(seconds=float(sys.argv[1]) if len(sys.argv) > 1 else 60.0,
         losses=[float(x) for x in sys.argv[2].split(",")] if len(sys.argv) > 2 else (0.0, 0.05, 0.2))
