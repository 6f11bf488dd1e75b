"""Host namespaces for real (root, as CI runs): created and torn down with nothing left, TCP
across hosts, kernel loss near P, cleanup after kill -9 of the owner, Zenoh through peered
routers, and the paper's case over 3 hosts with kernel loss (slow).

Every address used is in 127.0.0.0/8, inside the run's own namespaces.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest
from support import wait_for

from lab import netns
from lab.netns import HostNetwork, cleanup_leftovers, list_namespaces, run_namespaces
from swarm.procs import pids_with_tag

pytestmark = pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root (CI runs as root)")

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
PAPER = ROOT / "scenarios" / "paper-torus.toml"
R_SAFE = 0.4


def _leftovers(run_id: str) -> list[str]:
    """Anything of ``run_id`` still on the machine: namespaces, root-namespace links, nft tables,
    its state file."""
    found = [ns for ns in list_namespaces() if run_id in ns]
    links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True, check=True).stdout
    found += [line for line in links.splitlines() if f"cv{run_id}" in line]
    tables = subprocess.run(["nft", "list", "tables"], capture_output=True, text=True, check=True).stdout
    found += [line for line in tables.splitlines() if "cgvf" in line]
    found += [str(p) for p in netns.STATE_DIR.glob(f"{run_id}*")]
    return found


def _in_host(
    net: HostNetwork, k: int, code: str, timeout_s: float = 30.0
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*net.exec_prefix(k), sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def test_namespaces_are_created_and_nothing_is_left_after(tmp_path: Path) -> None:
    with HostNetwork(3, loss=0.1) as net:
        run_id = net.run_id
        assert sorted(run_namespaces(run_id)[run_id]) == sorted(net.plan.namespaces)
        for k in range(3):
            addrs = subprocess.run(
                ["ip", "-n", net.plan.host_ns(k), "-o", "addr"], capture_output=True, text=True, check=True
            ).stdout
            assert f"inet {net.address(k)}/24" in addrs
            assert "inet6" not in addrs.replace("::1/128", "")  # no link-local address on the veth
            sysctl = _in_host(
                net,
                k,
                f"print(open('/proc/sys/net/ipv4/conf/{net.plan.host_veth(k)}/route_localnet').read())",
            )
            assert sysctl.stdout.strip() == "1"
        ruleset = subprocess.run(
            [*net.exec_prefix(0)[:3], net.plan.bridge_ns, "nft", "list", "ruleset"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert "numgen random mod 1000 < 100" in ruleset
        # nothing of the run in the machine's own namespace, even while it runs
        root_links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True, check=True).stdout
        assert f"cv{run_id}" not in root_links
    assert _leftovers(run_id) == []
    assert net.reaper is not None and net.reaper.returncode == 0


def test_teardown_on_an_exception() -> None:
    with pytest.raises(RuntimeError, match="boom"), HostNetwork(2) as net:
        run_id = net.run_id
        raise RuntimeError("boom")
    assert _leftovers(run_id) == []


def test_tcp_across_hosts() -> None:
    with HostNetwork(2) as net:
        server = subprocess.Popen(
            [*net.exec_prefix(1), sys.executable, "-c", textwrap.dedent(f"""
                import socket
                s = socket.create_server(("{net.address(1)}", 5000)); print("ready", flush=True)
                c, peer = s.accept(); c.sendall(("from " + peer[0]).encode()); c.close()
            """)], stdout=subprocess.PIPE, text=True)  # fmt: skip
        try:
            assert server.stdout is not None and server.stdout.readline().strip() == "ready"
            client = _in_host(
                net,
                0,
                f"""
                import socket
                c = socket.create_connection(("{net.address(1)}", 5000), timeout=5)
                print(c.recv(100).decode())
            """,
            )
            assert client.returncode == 0, client.stderr
            assert client.stdout.strip() == f"from {net.address(0)}"
            # host 1's server is not reachable from host 0 through 127.0.0.1: they are separate hosts
            local = _in_host(
                net,
                0,
                """
                import socket
                try:
                    socket.create_connection(("127.0.0.1", 5000), timeout=2); print("connected")
                except OSError:
                    print("refused")
            """,
            )
            assert local.stdout.strip() == "refused"
        finally:
            server.kill()
            server.communicate()


@pytest.mark.parametrize("loss", [0.05, 0.2])
def test_kernel_loss_is_near_p(loss: float) -> None:
    count = 4000
    with HostNetwork(2, loss=loss) as net:
        receiver = subprocess.Popen(
            [*net.exec_prefix(1), sys.executable, "-c", textwrap.dedent(f"""
                import socket
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                # FORCE (root): SO_RCVBUF is capped at net.core.rmem_max (~200 kB), a few hundred
                # datagrams, and a receiver that loses the CPU for a moment must not drop any
                s.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), 1 << 24)  # Linux: 33
                s.bind(("{net.address(1)}", 5001)); print("ready", flush=True)
                seen = set()
                # the sender's interpreter may take seconds to start on a busy machine: wait long
                # for the first datagram, then 3 s of silence ends the count
                s.settimeout(30.0)
                try:
                    while True:
                        data, peer = s.recvfrom(64)
                        if data == b"warm":  # the sender's handshake: answered, not counted
                            s.sendto(b"ok", peer)
                            continue
                        s.settimeout(3.0)
                        if data == b"end":
                            break
                        seen.add(int(data))
                except TimeoutError:
                    pass
                print(len(seen), flush=True)
            """)], stdout=subprocess.PIPE, text=True)  # fmt: skip
        try:
            assert receiver.stdout is not None and receiver.stdout.readline().strip() == "ready"
            before = net.loss_counter()
            sender = _in_host(
                net,
                0,
                f"""
                import socket, time
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                # The rule drops ARP frames too: until the receiver's address is resolved the
                # kernel holds only a few datagrams and drops the rest of a burst, a loss that is
                # not the rule's. A handshake first (answered only once both ways resolve).
                s.settimeout(0.1)
                for _ in range(300):
                    s.sendto(b"warm", ("{net.address(1)}", 5001))
                    try:
                        if s.recv(16) == b"ok":
                            break
                    except TimeoutError:
                        pass
                else:
                    raise SystemExit("no answer to the handshake in 30 s")
                for i in range({count}):
                    s.sendto(str(i).encode(), ("{net.address(1)}", 5001))
                    if i % 50 == 0:
                        time.sleep(0.005)  # never fill the receiver's buffer: only the kernel rule drops
                for _ in range(50):
                    s.sendto(b"end", ("{net.address(1)}", 5001)); time.sleep(0.002)
            """,
            )
            assert sender.returncode == 0, sender.stderr
            received = int(receiver.communicate(timeout=30)[0].strip().splitlines()[-1])
        finally:
            receiver.kill()
            receiver.communicate()
        dropped_by_rule = net.loss_counter() - before
    measured = 1.0 - received / count
    sigma = math.sqrt(loss * (1 - loss) / count)
    assert abs(measured - loss) < 5 * sigma, (measured, loss)
    assert dropped_by_rule >= count - received  # every loss is the rule's (plus some of the end markers)


def test_zenoh_through_two_peered_routers_under_loss(tmp_path: Path) -> None:
    from bench.bench_netns_tcp import peered_routers, probe_across

    with HostNetwork(2, loss=0.05) as net, peered_routers(net, tmp_path / "logs") as endpoints:
        rx = probe_across(net, endpoints, count=150)
    # TCP between the routers retransmits: kernel loss delays probes, it does not lose them
    assert sorted(seq for seq, _, _ in rx) == list(range(150))


_OWNER = """
import sys, time, subprocess
sys.path.insert(0, {root!r})
from lab.netns import HostNetwork
net = HostNetwork(2, reaper={reaper})
net.open()
sleeper = subprocess.Popen([*net.exec_prefix(1), "sleep", "300"], stdout=subprocess.DEVNULL)
print(net.run_id, sleeper.pid, flush=True)
time.sleep(300)
"""


def _start_owner(reaper: bool) -> tuple[subprocess.Popen[str], str, int]:
    owner = subprocess.Popen(
        [sys.executable, "-c", _OWNER.format(root=str(ROOT), reaper=reaper)],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    assert owner.stdout is not None
    run_id, sleeper = owner.stdout.readline().split()
    assert run_namespaces(run_id)
    return owner, run_id, int(sleeper)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] not in ("Z", "X")
    except OSError:
        return False


def test_kill_9_of_the_owner_leaves_nothing_for_long() -> None:
    owner, run_id, sleeper = _start_owner(reaper=True)
    os.kill(owner.pid, signal.SIGKILL)
    owner.communicate()
    # the reaper notices at once (its pipe closes with the owner); no later run is needed
    assert wait_for(lambda: _leftovers(run_id) == [], 10.0), _leftovers(run_id)
    assert wait_for(lambda: not _alive(sleeper), 5.0), "a process of the dead run still runs"


def test_cleanup_leftovers_removes_a_crashed_run_without_its_reaper() -> None:
    owner, run_id, sleeper = _start_owner(reaper=False)
    try:
        assert run_id not in cleanup_leftovers()  # its owner lives: not a leftover
        assert run_namespaces(run_id)
    finally:
        os.kill(owner.pid, signal.SIGKILL)
        owner.communicate()
    assert run_namespaces(run_id), "without a reaper the namespaces stay until a cleanup"
    assert run_id in cleanup_leftovers()
    assert _leftovers(run_id) == []
    assert wait_for(lambda: not _alive(sleeper), 5.0)


def _up(out: Path, *flags: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [str(BIN / "cgvf"), "up", str(PAPER), "--out", str(out), "--no-progress", "--no-figures", *flags],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


@pytest.mark.slow
def test_paper_case_over_three_hosts_with_kernel_loss(tmp_path: Path) -> None:
    out = tmp_path / "hosts"
    proc = _up(out, "--hosts", "3", "--host-loss", "0.05")
    output, _ = proc.communicate(timeout=500)
    assert proc.returncode in (0, 1), output  # 1: an objective failed, judged below
    launch = json.loads((out / "launch.json").read_text())
    run_id = launch["hosts"]["run_id"]
    assert sorted(set(launch["hosts"]["agents"].values())) == [0, 1, 2]
    metrics = json.loads((out / "metrics.json").read_text())
    print(output)
    assert metrics["recorder"]["robots_heard"] == list(range(22))
    # safety and cleanup, whatever the machine's load
    assert metrics["ordering_flexible"]["min_pair_distance_all_time"] > R_SAFE
    assert _leftovers(run_id) == []
    assert wait_for(lambda: pids_with_tag(str(out)) == [], 10.0), pids_with_tag(str(out))
    assert launch["hosts"]["transport"] == "tls" and launch["hosts"]["tcp_tuned"]
    judged = ("surface_convergence", "surface_maneuvering", "ordering_flexible")
    missed = {name: metrics[name] for name in judged if not metrics[name]["ok"]}
    health = metrics["run_health"]["warnings"]
    # Every objective must hold in a healthy run. A miss is an expected failure only when the
    # run's health names what the machine did to it (missed deadlines, a stalled agent, a late
    # start): the one miss since the clocks were disciplined followed an agent stalled for 1 s by
    # the shared CPU (docs/NETWORKED.md, "Across hosts", lists the runs). Safety and cleanup,
    # asserted above, hold in every run either way.
    assert not missed or health, f"objectives missed over 3 hosts at 5 % loss in a healthy run: {missed}"
    if missed:
        pytest.xfail(f"objectives over 3 hosts at 5 % loss: {missed}, run health {health}")
    assert proc.returncode == 0, output


@pytest.mark.slow
def test_kill_9_of_the_launcher_with_hosts_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    proc = _up(out, "--hosts", "2", "--host-loss", "0.05", "--duration", "60")
    try:
        assert wait_for(
            lambda: (out / "launch.json").exists() and len(pids_with_tag(str(out))) >= 22 + 5, 90.0, 0.2
        ), pids_with_tag(str(out))
        run_id = json.loads((out / "launch.json").read_text())["hosts"]["run_id"]
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        assert wait_for(lambda: pids_with_tag(str(out)) == [], 20.0), (
            f"left behind: {pids_with_tag(str(out))}"
        )
        assert wait_for(lambda: _leftovers(run_id) == [], 20.0), _leftovers(run_id)
    finally:
        for pid in pids_with_tag(str(out)):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
@pytest.mark.parametrize("offset_s", [0.2, -0.2], ids=["ahead", "behind"])
def test_one_host_with_a_wrong_clock_keeps_every_pair_apart(tmp_path: Path, offset_s: float) -> None:
    """Every agent of host 1 runs on a machine clock ``offset_s`` off (a machine without time
    sync): each disciplines its swarm clock to the target's before the epoch, so it starts on
    time and stamps on the target's clock, and the recorder, reading the stamps as they are,
    judges every pair apart from t = 0 on."""
    out = tmp_path / "clocks"
    odd = [f"--agent-clock-offset={i}={offset_s}" for i in range(1, 22, 2)]  # host 1 of 2: the odd ids
    # --exit-zero: the objectives are reported, not judged (a 20 s run cannot converge); safety is
    proc = _up(out, "--hosts", "2", "--duration-s", "20", "--exit-zero", *odd)
    output, _ = proc.communicate(timeout=400)
    assert proc.returncode == 0, output
    print(output)
    launch = json.loads((out / "launch.json").read_text())
    assert {launch["hosts"]["agents"][str(i)] for i in range(1, 22, 2)} == {1}
    agent_log = (out / "logs" / "agent-1.log").read_text()
    assert "Traceback" not in agent_log
    assert f"clock offset by {offset_s:+g} s" in agent_log
    assert "clock offset" not in (out / "logs" / "agent-0.log").read_text()
    # the first correction, to within its error (the line rounds to 0.1 ms)
    disciplined = re.search(r"swarm clock disciplined to the target's: ([-+][0-9.]+) s \(\+- ([0-9.]+) s\)",
                            agent_log)  # fmt: skip
    assert disciplined is not None, agent_log[-2000:]
    assert abs(float(disciplined[1]) + offset_s) <= float(disciplined[2]) + 1e-4
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["recorder"]["robots_heard"] == list(range(22))
    # judged on the recorded stamps, as a user's run is: no knowledge of the offset
    assert metrics["ordering_flexible"]["min_pair_distance_all_time"] > R_SAFE
    distances = _recorded_pair_distances(out)
    assert distances[0].min() > R_SAFE, distances[0].min()  # Assumption 2 holds at the start
    assert distances.min() > R_SAFE, distances.min()
    assert _leftovers(launch["hosts"]["run_id"]) == []


def _recorded_pair_distances(out: Path) -> Any:
    """Every pair's Omega distance at every recorded instant (rows: instants, columns: pairs),
    dated by the robots' own stamps as the recorder wrote them."""
    import numpy as np

    run = np.load(out / "trajectory.npz")
    omega = run["omega"]
    pairs = np.triu_indices(omega.shape[1], 1)
    gaps = np.linalg.norm(omega[:, pairs[0]] - omega[:, pairs[1]], axis=2)
    rows = np.isfinite(gaps).all(axis=1)  # instants before every robot's first record are NaN
    assert rows.any()
    return gaps[rows]


_JOIN = """
import json, sys, zenoh
endpoint, ca, cert, key = sys.argv[1:5]
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("connect/endpoints", json.dumps([endpoint]))
c.insert_json5("scouting/multicast/enabled", "false")
tls = {"root_ca_certificate": ca}
if cert:
    tls.update(connect_certificate=cert, connect_private_key=key, enable_mtls=True)
c.insert_json5("transport/link/tls", json.dumps(tls))
try:
    zenoh.open(c).close()
    print("joined")
except Exception as exc:  # zenoh raises ZError: the refusal is the outcome under test
    print("refused", str(exc).splitlines()[0][:80])
"""


@pytest.mark.parametrize("transport", ["tls", "quic"])
def test_routers_peer_over_mutual_tls_and_an_outsider_cannot_join(tmp_path: Path, transport: str) -> None:
    from lab.launcher import _start_host_routers
    from swarm.procs import ProcessGroup

    group = ProcessGroup(tmp_path / "logs", run_tag=str(tmp_path))
    with HostNetwork(2, transport=transport) as net:
        try:
            local, clients = _start_host_routers(group, net, print)
            assert local and clients[1].startswith("unixsock-stream/")
            for path in net.tls_dir.iterdir():
                assert path.stat().st_mode & 0o077 == 0, f"{path} readable by others"
            assert not (net.tls_dir / "ca.key").exists()
            # members: a client of host 0 reaches a client of host 1 through the two TLS-peered routers
            from bench.bench_netns_tcp import probe_across

            assert len(probe_across(net, clients, count=20)) == 20
            # an outsider: its own namespace, plugged into the run's bridge, with an address of the run's /24
            outsider, veth, peer = f"cgvf-{net.run_id}-h9", f"cv{net.run_id}o", f"cv{net.run_id}p"
            for argv in (
                ["ip", "netns", "add", outsider],
                ["ip", "link", "add", veth, "netns", outsider, "type", "veth", "peer", "name", peer, "netns",
                 net.plan.bridge_ns],
                ["ip", "-n", net.plan.bridge_ns, "link", "set", peer, "master", "br0", "up"],
                ["ip", "netns", "exec", outsider, "sysctl", "-q", "-w", "net.ipv4.conf.all.route_localnet=1",
                 f"net.ipv4.conf.{veth}.route_localnet=1"],
                ["ip", "-n", outsider, "addr", "add", f"127.{net.plan.octet}.0.200/24", "dev", veth],
                ["ip", "-n", outsider, "link", "set", veth, "up"],
            ):  # fmt: skip
                subprocess.run(argv, check=True, capture_output=True)
            # it can reach the router's port (the network is open to it) ...
            if transport == "tls":
                address = net.address(0)
                connect = f"import socket; socket.create_connection(('{address}', 7447), 3); print('ok')"
                reach = subprocess.run(["ip", "netns", "exec", outsider, sys.executable, "-c", connect],
                                       capture_output=True, text=True, timeout=30)  # fmt: skip
                assert reach.stdout.strip() == "ok", reach.stderr
            # ... but without a certificate of the run's CA it is refused, with TLS or plain TCP
            other = tmp_path / "other"
            other.mkdir()
            subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
                            "-nodes", "-keyout", str(other / "k.pem"), "-out", str(other / "c.pem"),
                            "-days", "1", "-subj", "/CN=outsider"],
                           check=True, capture_output=True)  # fmt: skip
            ca = str(net.tls_dir / "ca.pem")
            attempts = {
                "no certificate": [net.router_endpoint(0), ca, "", ""],
                "a foreign certificate": [
                    net.router_endpoint(0),
                    ca,
                    str(other / "c.pem"),
                    str(other / "k.pem"),
                ],
                "plain tcp": [f"tcp/{net.address(0)}:7447", ca, "", ""],
            }
            for what, args in attempts.items():
                joined = subprocess.run(["ip", "netns", "exec", outsider, sys.executable, "-c", _JOIN, *args],
                                        capture_output=True, text=True, timeout=60)  # fmt: skip
                assert joined.stdout.startswith("refused"), (what, joined.stdout, joined.stderr)
            # the same attempt from host 1 with host 1's certificate joins: the test can tell the two apart
            member = [
                net.router_endpoint(0),
                ca,
                str(net.tls_dir / "router-1.pem"),
                str(net.tls_dir / "router-1.key"),
            ]
            joined = subprocess.run([*net.exec_prefix(1), sys.executable, "-c", _JOIN, *member],
                                    capture_output=True, text=True, timeout=60)  # fmt: skip
            assert joined.stdout.startswith("joined"), (joined.stdout, joined.stderr)
            if transport == "quic":
                # ... and over UDP (no port to probe with a connect): the outsider's namespace holding a
                # member's certificate joins, so the refusals above were the certificates', not the network's
                stolen = subprocess.run(
                    ["ip", "netns", "exec", outsider, sys.executable, "-c", _JOIN, *member],
                    capture_output=True, text=True, timeout=60,
                )  # fmt: skip
                assert stolen.stdout.startswith("joined"), (stolen.stdout, stolen.stderr)
        finally:
            group.stop()
    assert _leftovers(net.run_id) == []
