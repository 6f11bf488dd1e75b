"""Interop with tools nobody here wrote: MAVProxy flies a simhost vehicle; mavlogdump.py reads the tlogs.

Real processes through their console scripts, each in its own session, stopped by SIGINT to the
group (SIGKILL only if that fails).
"""

from __future__ import annotations

import csv
import io
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from swarm.keyfile import write_signing_key_file

BIN = Path(sys.executable).parent
DEADLINE_S = 60.0


def script(name: str) -> str:
    """Path of a console script of the venv; missing, the test skips -- except under CI (the
    environment variable CI set), where a missing tool is a broken environment and fails."""
    path = BIN / name
    if not path.exists():
        if os.environ.get("CI"):
            pytest.fail(f"{name} not installed, and CI is set: CI must not skip the MAVProxy tests")
        pytest.skip(f"{name} not installed (make venv installs it)")
    return str(path)


def test_a_missing_tool_skips_but_fails_under_ci(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception):
        script("no-such-tool.py")
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI must not skip"):
        script("no-such-tool.py")


class Child:
    """A child process whose merged output a thread collects line by line (no select on a buffered pipe)."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    def send(self, text: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(text)
        self.proc.stdin.flush()

    def read_until(self, pattern: str, timeout_s: float = DEADLINE_S) -> str:
        """Wait until an output line matches ``pattern`` (searching from the start); returns it."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        seen = 0
        while time.monotonic() < deadline:
            lines = self.lines[:]
            for line in lines[seen:]:
                if regex.search(line):
                    return line
            seen = len(lines)
            time.sleep(0.05)
        raise AssertionError(f"{pattern!r} not seen; output:\n{''.join(self.lines[-40:])}")


@contextmanager
def process(args: list[str], **kwargs: object) -> Iterator[Child]:
    proc = subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
        start_new_session=True,
        **kwargs,
    )  # type: ignore[call-overload]
    child = Child(proc)
    try:
        yield child
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        child._reader.join(10)
        for pipe in (proc.stdin, proc.stdout):
            if pipe is not None:
                pipe.close()


@contextmanager
def simhost(profile: str = "ardupilot", extra: tuple[str, ...] = ()) -> Iterator[int]:
    """A one-vehicle simhost on an ephemeral UDP port; yields the port."""
    with process(
        [
            script("cgvf-simhost"),
            "--ids",
            "0",
            "--base-port",
            "0",
            "--profile",
            profile,
            "--prearm-delay-s",
            "0.5",
            "--dynamics",
            "ideal-lag",  # the ground station's conversation, not the flight: the fast model
            *extra,
        ]
    ) as sim:
        ready = sim.read_until(r"simhost ready")
        port = int(re.search(r"udp/127\.0\.0\.1:(\d+)", ready).group(1))  # type: ignore[union-attr]
        yield port
        assert sim.proc.poll() is None, "simhost died"


def mavlogdump(*args: str) -> str:
    result = subprocess.run(
        [sys.executable, script("mavlogdump.py"), *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return result.stdout


@pytest.mark.slow
def test_mavproxy_sees_heartbeat_mode_and_position(tmp_path: Path) -> None:
    with (
        simhost() as port,
        process(
            [
                script("mavproxy.py"),
                f"--master=udpout:127.0.0.1:{port}",
                f"--logfile={tmp_path / 'mav.tlog'}",
                "--default-modules=mode,arm,cmdlong,param,log",
            ],
            stdin=subprocess.PIPE,
            cwd=tmp_path,
        ) as mp,
    ):
        mp.read_until(r"online system 1")
        mp.read_until(r"Mode STABILIZE")  # decoded from HEARTBEAT as ArduCopter's mode 0
        mp.send("mode GUIDED\n")
        mp.read_until(r"DO_SET_MODE: ACCEPTED")
        mp.read_until(r"Mode GUIDED")
        mp.send("arm throttle\n")
        mp.read_until(r"COMPONENT_ARM_DISARM: ACCEPTED")
        mp.send("status LOCAL_POSITION_NED\n")
        mp.read_until(r"LOCAL_POSITION_NED \{time_boot_ms")
        mp.send("status GLOBAL_POSITION_INT\n")
        mp.read_until(r"GLOBAL_POSITION_INT \{time_boot_ms : \d+, lat : 4739774\d\d")  # around home


@pytest.mark.slow
def test_mavproxy_downloads_and_sets_parameters(tmp_path: Path) -> None:
    """MAVProxy's parameter download (MAVLink FTP first, NAKed, then PARAM_REQUEST_LIST) gets the
    whole table; a ``param set`` of DISARM_DELAY is echoed and changes when the vehicle disarms."""
    from simhost.params import ARDUPILOT_PARAMS

    with (
        simhost() as port,
        process(
            [
                script("mavproxy.py"),
                f"--master=udpout:127.0.0.1:{port}",
                f"--logfile={tmp_path / 'mav.tlog'}",
                "--default-modules=mode,arm,param,ftp",
            ],
            stdin=subprocess.PIPE,
            cwd=tmp_path,
        ) as mp,
    ):
        mp.read_until(r"online system 1")
        mp.read_until(rf"Received {len(ARDUPILOT_PARAMS)} parameters")
        mp.send("param show GUID_TIMEOUT\n")
        mp.read_until(r"GUID_TIMEOUT\s+3(\.0+)?\b")
        mp.send("param set DISARM_DELAY 2\n")
        # MAVProxy sends the PARAM_SET from its idle loop: read back from the vehicle until it took.
        for _ in range(10):
            mp.send("param fetch DISARM_DELAY\n")
            try:
                mp.read_until(r"DISARM_DELAY = 2(\.0+)?\b", timeout_s=1.0)
                break
            except AssertionError:
                continue
        else:
            raise AssertionError("DISARM_DELAY never read back as 2:\n" + "".join(mp.lines[-20:]))
        mp.send("mode GUIDED\n")
        mp.read_until(r"Mode GUIDED")
        mp.send("arm throttle\n")
        mp.read_until(r"COMPONENT_ARM_DISARM: ACCEPTED")
        armed_at = time.monotonic()
        mp.read_until(r"Auto disarm: not taken off", timeout_s=8.0)  # the default 10 s would not be
        assert time.monotonic() - armed_at < 8.0


@pytest.mark.slow
def test_mavproxy_waits_on_udpin_and_the_vehicle_comes_to_it(tmp_path: Path) -> None:
    """``--udpout``: MAVProxy listens (``udpin``) as it does for SITL, and meets the vehicle there."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        gcs_port = probe.getsockname()[1]
    with (
        process(
            [
                script("mavproxy.py"),
                f"--master=udpin:127.0.0.1:{gcs_port}",
                f"--logfile={tmp_path / 'mav.tlog'}",
                "--default-modules=mode,arm",
            ],
            stdin=subprocess.PIPE,
            cwd=tmp_path,
        ) as mp,
        simhost(extra=("--udpout", f"127.0.0.1:{gcs_port}")),
    ):
        mp.read_until(r"online system 1")
        mp.send("mode GUIDED\n")  # and the link works both ways
        mp.read_until(r"Mode GUIDED")


@pytest.mark.slow
def test_bridge_tlog_read_by_mavlogdump_and_inspect(tmp_path: Path) -> None:
    tlogs = tmp_path / "tlogs"
    with (
        simhost("px4") as port,
        process(
            [
                script("cgvf-bridge"),
                "--id",
                "0",
                "--base-port",
                str(port),
                "--no-zenoh",
                "--tlog-dir",
                str(tlogs),
                "--takeoff-alt-m",
                "3",
            ]
        ) as bridge,
    ):
        bridge.read_until(r"\[stream\] -> stream")
        time.sleep(1.0)  # let a second of setpoints stream into the tlog
    tlog = tlogs / "vehicle_0.tlog"
    table = mavlogdump("--format", "csv", "--types", "SET_POSITION_TARGET_LOCAL_NED", str(tlog))
    rows = list(csv.DictReader(io.StringIO(table)))
    assert len(rows) >= 20
    assert {r["SET_POSITION_TARGET_LOCAL_NED.type_mask"] for r in rows} == {"3527"}
    assert {r["SET_POSITION_TARGET_LOCAL_NED.coordinate_frame"] for r in rows} == {"1"}
    acks = mavlogdump("--types", "COMMAND_ACK", str(tlog))
    assert (
        "command : 176, result : 0" in acks and "command : 400, result : 0" in acks
    )  # both directions logged
    out = subprocess.run(
        [script("cgvf"), "inspect", str(tmp_path), "--csv", "--rate-hz", "20"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    (row,) = list(csv.DictReader(io.StringIO(out)))
    assert row["vehicle"] == "0" and row["autopilot"] == "px4" and row["mode"] == "OFFBOARD"
    assert row["frame"] == "MAV_FRAME_LOCAL_NED" and row["type_mask"] == "0x0DC7"  # velocity-only
    assert 15.0 <= float(row["rate_hz"]) <= 25.0
    assert "DO_SET_MODE:ACCEPTED" in row["acks"] and "COMPONENT_ARM_DISARM:ACCEPTED" in row["acks"]


def free_udp_base(count: int) -> int:
    """A base port with ``count`` consecutive free UDP ports (probed now; the run binds them next)."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            base = probe.getsockname()[1]
        if base + count > 65535:
            continue
        socks = []
        try:
            for port in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise AssertionError("no run of free UDP ports")


@pytest.mark.slow
def test_paper_swarm_processes_as_the_launcher_starts_them(tmp_path: Path) -> None:
    """22 vehicles of the paper's MAVLink scenario, signed, one simhost and one bridge process; inspect
    the tlogs. That scenario's fast vehicle model arms after 1 s (the stock ArduCopter model waits
    SITL's 40 s: tests/system/test_launcher_arducopter.py)."""
    scenario = Path(__file__).resolve().parents[2] / "scenarios" / "paper-torus-mavlink.toml"
    ids = ",".join(str(i) for i in range(22))
    key_file = write_signing_key_file(tmp_path / "signing.key", os.urandom(32))
    base = free_udp_base(22)
    common = [
        "--scenario", str(scenario), "--ids", ids, "--signing-key-file", str(key_file),
        "--base-port", str(base),
    ]  # fmt: skip
    with process([script("cgvf-simhost"), *common]) as sim:
        sim.read_until(r"simhost ready: 22 vehicles")
        with process(
            [script("cgvf-bridge"), *common, "--no-zenoh", "--tlog-dir", str(tmp_path / "tlogs")]
        ) as br:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and sum("[stream] -> stream" in line for line in br.lines) < 22:
                time.sleep(0.2)
            assert sum("[stream] -> stream" in line for line in br.lines) == 22, "".join(br.lines[-30:])
            time.sleep(2.0)  # two seconds of streaming for the rate
        (tmp_path / "bridge.log").write_text("".join(br.lines))  # kept by pytest for a post-mortem
        assert br.proc.returncode == 0  # SIGINT: clean exit
    assert sim.proc.returncode == 0
    assert not any("bad_signature" in line for line in sim.lines)
    out = subprocess.run(
        [script("cgvf"), "inspect", str(tmp_path), "--csv", "--rate-hz", "20"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    rows = list(csv.DictReader(io.StringIO(out)))
    assert [r["vehicle"] for r in rows] == [str(i) for i in range(22)]
    for r in rows:
        assert r["mode"] == "GUIDED" and r["armed"] == "true", r
        assert 15.0 <= float(r["rate_hz"]) <= 22.0, r  # the scenario's setpoint_rate_hz = 20
        # An ack can only be missing when a reconnect moved the bridge to a new socket in between.
        reconnected = any(f"vehicle {r['vehicle']}: silent" in line for line in br.lines)
        assert "NAV_TAKEOFF:ACCEPTED" in r["acks"] or reconnected, r
