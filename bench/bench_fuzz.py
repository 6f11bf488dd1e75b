"""Fuzz a live swarm: bad Zenoh payloads on every key kind and bad MAVLink datagrams into every UDP port.

Starts ``cgvf up`` with a small swarm (4 robots, ideal vehicles; ``--mavlink``: the MAVLink scenario
cut to 4 signed simhost vehicles, copied into a temp dir), waits for the start barrier, then sends up
to ``--count`` bad inputs per key kind (omega, target, estimate, cmd, pose, diag, stats, epoch) from
an outsider Zenoh session on the run's router, and up to ``--count`` bad datagrams into every simhost
port and into the bridge's source port from a foreign UDP socket, each stream cut at ``--seconds``.

Zenoh payloads: random bytes, valid messages truncated or bit-flipped, oversized (1 MB, every
``OVERSIZED_EVERY``-th so the 1 MB ones do not fill the run), NaN/inf in a field, wrong
version/type/robot id, replays of the run's own samples heard on the same key, and the lock-out
forgery of issue 8 (seq 2^32-1, t_send 1e9). MAVLink: random bytes, real frames of a foreign
ground station (unsigned, signed with a wrong key, bit-flipped, cut, bad CRC), the force-disarm
and LAND commands unsigned, and the signature-poisoning frame (timestamp 2^48-1, bad signature).

Zenoh authentication is being added (``swarm/zenoh_security.py``): with it the router refuses an
outsider, which this bench reports as "refused at the router". ``--member NAME`` opens the session
with that member's credentials (``DIR/zenoh/NAME.json5``, e.g. ``agent-0``) instead, so the fuzz
reaches the receivers; a member publishing under another member's key is then dropped by the router,
which shows as sent inputs that no receiver counted.

Prints: crashes (processes that died, from the launcher's output and exit code), rejects by reason
(the recorder's, from metrics.json; the agents' totals from their Diagnostics; the bridge's and
simhost's counters from their logs) and the objectives (``cgvf report``).

Run: ``.venv/bin/python -m bench.bench_fuzz [--mavlink] [--count 100000] [--seconds 20] [--member agent-0]``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CGVF = Path(sys.executable).with_name("cgvf")
ROBOTS = 4
SWARM = "fuzz"
OVERSIZED_EVERY = 2000
ONE_MEGABYTE = 1 << 20
SIGNING_EPOCH_UNIX_S = 1_420_070_400
START_TIMEOUT_S = 120.0


# --------------------------------------------------------------------------- the swarm


def scenario_file(directory: Path, mavlink: bool, duration_s: float) -> Path:
    """paper-torus(-mavlink).toml cut to ROBOTS robots (the Omega spread scaled to keep the density)."""
    source = ROOT / "scenarios" / ("paper-torus-mavlink.toml" if mavlink else "paper-torus.toml")
    text = source.read_text().split("[cases.")[0]
    text = re.sub(r"(?m)^count = \d+", f"count = {ROBOTS}", text)
    text = re.sub(
        r"(?m)^omega_spread_rad = [0-9.]+", f"omega_spread_rad = {2.0 * (ROBOTS / 22) ** 0.5:.3f}", text
    )
    text = re.sub(r"(?m)^duration_s = [0-9.]+", f"duration_s = {duration_s}", text)
    if mavlink:
        text = text.replace("[swarm]\n", f'[swarm]\nid = "{SWARM}"\n', 1)
    else:
        text += f'\n[swarm]\nid = "{SWARM}"\n'
    path = directory / f"fuzz-{'mavlink' if mavlink else 'ideal'}.toml"
    path.write_text(text)
    return path


def wait_for_epoch(out_dir: Path, proc: subprocess.Popen[str]) -> dict[str, Any]:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"cgvf up exited {proc.returncode} before the start barrier")
        try:
            launch = json.loads((out_dir / "launch.json").read_text())
        except (OSError, ValueError):
            launch = {}
        if launch.get("epoch_s") is not None:
            return launch
        time.sleep(0.2)
    raise RuntimeError("no epoch in launch.json within the start timeout")


def alive(pids: dict[str, int]) -> dict[str, bool]:
    out = {}
    for name, pid in pids.items():
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            out[name] = stat[stat.rfind(")") + 2] != "Z"
        except OSError:
            out[name] = False
    return out


def udp_ports_of(pid: int) -> list[int]:
    """Local UDP ports of the sockets process ``pid`` holds (from /proc/PID/fd and /proc/net/udp)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = []
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            ports.append(int(fields[1].split(":")[1], 16))
    return sorted(ports)


# --------------------------------------------------------------------------- Zenoh payloads


def zenoh_inputs(
    kind: str, robot_id: int | None, rng: random.Random, heard: list[bytes]
) -> Iterator[tuple[str, bytes]]:
    """Bad payloads for one key kind, forever: (mutation name, payload)."""
    from swarm import messages as m

    cls = {
        "omega": m.RobotState,
        "target": m.TargetState,
        "estimate": m.EstimateState,
        "cmd": m.VelocityCommand,
        "pose": m.VehiclePose,
        "diag": m.Diagnostics,
        "stats": m.ProcessStats,
        "epoch": m.EpochAnnouncement,
    }[kind]
    rid = 0 if robot_id is None else robot_id
    samples = {
        m.RobotState: lambda seq, t: m.RobotState(rid, seq, t, (0.1, 0.2), (0.0, 0.0), 1.0),
        m.TargetState: lambda seq, t: m.TargetState(seq, t, (0.1, 0.2), (0.0, 0.0)),
        m.EstimateState: lambda seq, t: m.EstimateState(rid, seq, t, (0.1, 0.2)),
        m.VelocityCommand: lambda seq, t: m.VelocityCommand(rid, seq, t, (0.0, 0.0, 0.0)),
        m.VehiclePose: lambda seq, t: m.VehiclePose(rid, seq, t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        m.Diagnostics: lambda seq, t: m.Diagnostics(
            rid,
            seq,
            t,
            (1.0, 2.0, 3.0),
            (0.1, 0.2),
            (0.1, 0.2),
            (0.0, 0.0),
            (0.0, 0.0, 0.0),
            (0.0, 0.0),
            (0.0, 0.0, 0.0),
            1.0,
            (1, 2),
        ),
        m.ProcessStats: lambda seq, t: m.ProcessStats(rid, seq, t),
        m.EpochAnnouncement: lambda seq, t: m.EpochAnnouncement(seq, t, t),
    }[cls]
    valid = samples(1, 0.0).to_bytes()
    # Bit flips leave the sequence number alone: a flipped seq can land just ahead of the real
    # sender's, and such a message is a well-formed forgery, not a bad input (only authentication
    # at the router keeps those out; see bench/README.md, "Fuzz").
    seq_at = 8 if robot_id is not None or kind == "stats" else 4
    seq_bytes = range(seq_at, seq_at + 4)
    i = 0
    while True:
        i += 1
        how = rng.randrange(9)
        if i % OVERSIZED_EVERY == 0:
            yield "oversized", valid + bytes(ONE_MEGABYTE - len(valid))
        elif how == 0:
            yield "random", rng.randbytes(rng.randrange(0, 200))
        elif how == 1:
            yield "truncated", valid[: rng.randrange(len(valid))]
        elif how == 2:
            buf = bytearray(valid)
            for _ in range(rng.randrange(1, 5)):
                at = rng.randrange(len(buf))
                if at not in seq_bytes:
                    buf[at] ^= 1 << rng.randrange(8)
            yield "bit_flip", bytes(buf)
        elif how == 3:
            buf = bytearray(valid)
            at = rng.randrange(4, len(buf) - 7)
            buf[at : at + 8] = struct.pack("<d", rng.choice((float("nan"), float("inf"), float("-inf"))))
            yield "non_finite", bytes(buf)
        elif how == 4:
            buf = bytearray(valid)
            buf[2] = rng.choice([v for v in range(256) if v != m.VERSION])
            yield "wrong_version", bytes(buf)
        elif how == 5:
            buf = bytearray(valid)
            buf[3] = rng.choice([v for v in range(256) if v != cls.TYPE])
            yield "wrong_type", bytes(buf)
        elif how == 6 and robot_id is not None:
            yield (
                "wrong_id",
                samples(rng.randrange(2**32), 0.0).to_bytes()[:4]
                + struct.pack("<I", (robot_id + 1 + rng.randrange(100)) % 2**31)
                + valid[8:],
            )
        elif how == 7 and heard:
            yield "replay", rng.choice(heard)
        else:
            yield "lockout_forgery", samples(2**32 - 1, 1e9).to_bytes()


def fuzz_zenoh(session: Any, count: int, seconds: float, mavlink: bool, rng: random.Random) -> dict[str, Any]:
    """Publish up to ``count`` bad payloads on each key kind; returns what was sent, by kind and mutation."""
    from swarm.messages import keys

    heard: dict[str, list[bytes]] = defaultdict(list)
    lock = threading.Lock()

    def listen(sample: Any) -> None:
        key = str(sample.key_expr)
        with lock:
            if len(heard[key]) < 200:
                heard[key].append(bytes(sample.payload.to_bytes()))

    sub = session.declare_subscriber(f"cgvf/{SWARM}/**", listen)
    time.sleep(2.0)  # hear some real samples to replay
    kinds: list[tuple[str, str, int | None]] = [
        ("target", keys.target(SWARM), None),
        ("epoch", keys.epoch(SWARM), None),
    ]
    for i in range(ROBOTS):
        kinds += [
            ("omega", keys.omega(SWARM, i), i),
            ("estimate", keys.estimate(SWARM, i), i),
            ("diag", keys.diag(SWARM, i), i),
            ("stats", keys.stats(SWARM, "agent", i), i),
        ]
        if mavlink:
            kinds += [("cmd", keys.cmd(SWARM, i), i), ("pose", keys.pose(SWARM, i), i)]
    sent: dict[str, Counter[str]] = defaultdict(Counter)
    by_kind: dict[str, list[tuple[str, int | None]]] = defaultdict(list)
    for kind, key, rid in kinds:
        by_kind[kind].append((key, rid))
    timings = {}
    for kind, targets in by_kind.items():
        streams = [(key, zenoh_inputs(kind, rid, rng, heard.get(key, []))) for key, rid in targets]
        start = time.monotonic()
        n = 0
        while n < count and time.monotonic() - start < seconds:
            key, stream = streams[n % len(streams)]
            how, payload = next(stream)
            session.put(key, payload)
            sent[kind][how] += 1
            n += 1
        timings[kind] = time.monotonic() - start
    sub.undeclare()
    return {"sent": {k: dict(v) for k, v in sent.items()}, "seconds": timings}


# --------------------------------------------------------------------------- MAVLink datagrams


def mavlink_inputs(rng: random.Random, system: int) -> Iterator[tuple[str, bytes]]:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    unsigned = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    wrong = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    wrong.signing.secret_key = os.urandom(32)
    wrong.signing.sign_outgoing = True
    wrong.signing.timestamp = int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)
    # the vehicle's and the bridge's own streams (system 1.., component 1; the bridge's 255/190)
    as_vehicle = mavlink.MAVLink(None, srcSystem=system, srcComponent=1)
    as_vehicle.signing.secret_key = os.urandom(32)
    as_vehicle.signing.sign_outgoing = True
    as_vehicle.signing.timestamp = 2**48 - 2
    messages = [
        lambda: mavlink.MAVLink_command_long_message(
            system, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0
        ),  # force disarm
        lambda: mavlink.MAVLink_command_long_message(
            system, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        lambda: mavlink.MAVLink_set_mode_message(system, 1, 9),  # LAND
        lambda: mavlink.MAVLink_set_position_target_local_ned_message(
            0, system, 1, 1, 0x0DC7, 0, 0, 0, 50.0, 50.0, -50.0, 0, 0, 0, 0, 0
        ),
        lambda: mavlink.MAVLink_param_set_message(system, 1, b"SYSID_THISMAV", 99.0, 9),
        lambda: mavlink.MAVLink_radio_status_message(200, 190, 100, 50, 40, 0, 0),
        lambda: mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        lambda: mavlink.MAVLink_local_position_ned_message(0, 99.0, 99.0, -99.0, 9.0, 9.0, 9.0),
    ]

    def pack(mav: Any) -> bytes:
        frame = bytes(rng.choice(messages)().pack(mav))
        mav.seq = (mav.seq + 1) % 256
        return frame

    while True:
        how = rng.randrange(7)
        if how == 0:
            yield "random", rng.randbytes(rng.randrange(1, 300))
        elif how == 1:
            yield "unsigned_command", pack(unsigned)
        elif how == 2:
            yield "wrong_key", pack(wrong)
        elif how == 3:
            buf = bytearray(pack(rng.choice((unsigned, wrong))))
            for _ in range(rng.randrange(1, 5)):
                buf[rng.randrange(len(buf))] ^= 1 << rng.randrange(8)
            yield "bit_flip", bytes(buf)
        elif how == 4:
            buf = pack(unsigned)
            yield "truncated", buf[: rng.randrange(1, len(buf))]
        elif how == 5:
            buf = bytearray(pack(unsigned))
            buf[-1] ^= 0xFF
            yield "bad_crc", bytes(buf)
        else:
            frame = pack(as_vehicle)
            yield "signature_poison", frame[:-13] + b"\0" + (2**48 - 1).to_bytes(6, "little") + bytes(6)


def fuzz_udp(ports: dict[str, int], count: int, seconds: float, rng: random.Random) -> dict[str, Any]:
    sent: dict[str, Counter[str]] = {}
    timings = {}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        for name, port in ports.items():
            system = int(name.split("-")[-1]) + 1 if name.startswith("vehicle") else 1
            stream = mavlink_inputs(rng, system)
            sent[name] = Counter()
            start = time.monotonic()
            n = 0
            while n < count and time.monotonic() - start < seconds:
                how, payload = next(stream)
                try:
                    sock.sendto(payload, ("127.0.0.1", port))
                except OSError as exc:  # ECONNREFUSED of an earlier datagram: the port went away
                    sent[name][f"send_error:{type(exc).__name__}"] += 1
                sent[name][how] += 1
                n += 1
                if n % 256 == 0:
                    time.sleep(0)  # let the receiver's thread run now and then
            timings[name] = time.monotonic() - start
    return {"sent": {k: dict(v) for k, v in sent.items()}, "seconds": timings}


# --------------------------------------------------------------------------- main


def open_session(endpoint: str, config_file: Path | None) -> tuple[Any, str]:
    import zenoh

    from swarm.zenoh_session import zenoh_config

    try:
        config = zenoh_config(mode="client", connect=[endpoint], config_file=config_file)
        return zenoh.open(config), "connected"
    except Exception as exc:  # zenoh raises its own ZError: the router refused or was unreachable
        return None, f"refused at the router ({type(exc).__name__}: {str(exc).splitlines()[0][:120]})"


def log_lines(out_dir: Path, name: str, pattern: str) -> list[str]:
    path = out_dir / "logs" / f"{name}.log"
    if not path.exists():
        return []
    return [
        line.strip() for line in path.read_text(errors="replace").splitlines() if re.search(pattern, line)
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_fuzz", description=__doc__.split("\n\n")[0])
    parser.add_argument("--mavlink", action="store_true", help="4 signed simhost vehicles and the bridge")
    parser.add_argument("--count", type=int, default=100_000, help="bad inputs per key kind and per UDP port")
    parser.add_argument("--seconds", type=float, default=20.0, help="time cap per key kind / port [s]")
    parser.add_argument("--member", default=None, help="publish with this member's Zenoh credentials")
    parser.add_argument("--duration", type=float, default=None, help="swarm run time [s] (default: enough)")
    parser.add_argument("--seed", type=int, default=8)
    parser.add_argument("--out", type=Path, default=None, help="run directory (default: a temp dir)")
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error("--count: must be >= 1")
    if not args.seconds > 0:
        parser.error("--seconds: must be > 0")
    rng = random.Random(args.seed)
    kinds = 6 + (2 if args.mavlink else 0)
    ports = ROBOTS + 1 if args.mavlink else 0
    duration_s = args.duration or 20.0 + 1.2 * args.seconds * (kinds + ports)
    work = Path(tempfile.mkdtemp(prefix="bench-fuzz-"))
    out_dir = args.out or work / "run"
    scenario = scenario_file(work, args.mavlink, duration_s)
    print(
        f"bench_fuzz: {scenario.name}, {duration_s:.0f} s run, up to {args.count} inputs per kind/port "
        f"({args.seconds:g} s cap), run directory {out_dir}",
        flush=True,
    )
    up = subprocess.Popen(
        [str(CGVF), "up", str(scenario), "--out", str(out_dir), "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    output: list[str] = []
    reader = threading.Thread(target=lambda: output.extend(up.stdout), daemon=True)  # type: ignore[arg-type]
    reader.start()
    try:
        launch = wait_for_epoch(out_dir, up)
        pids = {k: v for k, v in launch["pids"].items() if not k.startswith("router")} | {
            k: v for k, v in launch["pids"].items() if k.startswith("router")
        }
        member_file = out_dir / "zenoh" / f"{args.member}.json5" if args.member else None
        if member_file is not None and not member_file.exists():
            print(f"bench_fuzz: --member: no {member_file} (this build has no Zenoh credentials)")
            return 2
        session, outcome = open_session(launch["connect"], member_file)
        print(f"zenoh session as {args.member or 'outsider'}: {outcome}", flush=True)
        results: dict[str, Any] = {"zenoh_session": outcome}
        if session is not None:
            results["zenoh"] = fuzz_zenoh(session, args.count, args.seconds, args.mavlink, rng)
            session.close()
        if args.mavlink:
            ports_map: dict[str, int] = {}
            ready = log_lines(out_dir, "simhost", r"simhost ready")
            for i, port in re.findall(r"(\d+):sys\d+:\w+:udp/[0-9.]+:(\d+)", ready[-1] if ready else ""):
                ports_map[f"vehicle-{i}"] = int(port)
            bridge_ports = udp_ports_of(pids["bridge"]) if "bridge" in pids else []
            for j, port in enumerate(bridge_ports):
                ports_map[f"bridge-{j}"] = port
            results["udp"] = fuzz_udp(ports_map, args.count, args.seconds, rng)
        during = alive(pids)
        remaining = max(0.0, launch["epoch_s"] + duration_s + 180.0 - time.time())
        try:
            code = up.wait(timeout=remaining)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGINT)
            code = up.wait(timeout=60)
        reader.join(timeout=5)
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGINT)
            up.wait(timeout=60)
    report(results, during, code, output, out_dir)
    return 0


def report(
    results: dict[str, Any], during: dict[str, bool], code: int, output: list[str], out_dir: Path
) -> None:
    print("\n== sent ==")
    total = 0
    for section in ("zenoh", "udp"):
        for name, counts in results.get(section, {}).get("sent", {}).items():
            n = sum(v for k, v in counts.items() if not k.startswith("send_error"))
            total += n
            secs = results[section]["seconds"][name]
            print(
                f"{section} {name}: {n} in {secs:.1f} s  "
                + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
            )
    print(f"total {total}")
    print("\n== crashes ==")
    dead = [name for name, ok in during.items() if not ok]
    died = [line.strip() for line in output if "died" in line or "unexpectedly" in line]
    print(f"processes dead right after the fuzz: {dead or 'none'}; cgvf up exit {code}")
    for line in died:
        print(line)
    print("\n== rejects by reason ==")
    print(f"zenoh session: {results['zenoh_session']}")
    metrics_path = out_dir / "metrics.json"
    metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else {}
    recorder = metrics.get("recorder", {})
    print(f"recorder: {recorder.get('rejected', 'n/a')}")
    links = metrics.get("links", {})
    per_robot = links.get("per_robot", {})
    print(
        "agents' rx_rejected (all reasons, from Diagnostics): "
        + (", ".join(f"robot {i}: {v.get('rx_rejected')}" for i, v in per_robot.items()) or "n/a")
    )
    for name, pattern in (("bridge", r"dropped|Counter"), ("simhost", r"stopped:")):
        for line in log_lines(out_dir, name, pattern)[-ROBOTS:]:
            print(f"{name}: {line[:400]}")
    print("\n== objectives ==")
    table = [
        line.rstrip() for line in output if re.search(r"PASS|FAIL|objective|centroid|min pair|surface", line)
    ]
    print("\n".join(table) or "(no report table in cgvf up's output)")
    print("\n== cgvf up output (last lines) ==")
    print("".join(output[-12:]).rstrip())


if __name__ == "__main__":
    sys.exit(main())
