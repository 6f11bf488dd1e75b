"""Only the run's members speak: a real ``cgvf router`` process with a run's security files, real
client sessions over loopback TCP (and one over mutual TLS).

- an outsider without credentials, or with a wrong password, is refused;
- a member publishing under another member's key is dropped by the router (a robot-1 credential
  publishing on ``omega/0`` never arrives), while its own key does arrive, through the same router,
  in the same test (so "never arrives" is not "nothing works");
- a member cannot declare another member's liveliness token; the target and the recorder cannot
  publish robot states.
"""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import support
import zenoh

from swarm.messages import RobotState, keys
from swarm.zenoh_security import OBSERVER, RunSecurity, swarm_members, write_run_security
from swarm.zenoh_session import free_tcp_port, read_config_file, tcp_endpoint, zenoh_config

SWARM = "sec"
DEADLINE_S = 15.0
QUIET_S = 1.0
"""How long a forged publication is given to arrive after the real one has (same router, same path)."""


def start_router(security: RunSecurity, endpoint: str) -> subprocess.Popen[str]:
    process = subprocess.Popen(
        [sys.executable, "-m", "lab.router", "--listen", endpoint,
         "--zenoh-config", str(security.router_config)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    assert process.stdout is not None
    line = process.stdout.readline()  # blocks until the ready line or the process exits
    assert line.startswith("router ready"), (line, process.stderr.read() if process.stderr else "")
    return process


def stop(process: subprocess.Popen[str]) -> str:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGINT)
    try:
        process.wait(DEADLINE_S)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    err = process.stderr.read() if process.stderr else ""
    for stream in (process.stdout, process.stderr):
        if stream is not None:
            stream.close()
    return err


@pytest.fixture(scope="module")
def secured(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[tuple[str, RunSecurity, subprocess.Popen[str]]]:
    """One secured router for the module's tests (a process start each saved): every test opens
    its own sessions and closes them, and none changes the router or its files."""
    endpoint = tcp_endpoint(free_tcp_port())
    security = write_run_security(
        tmp_path_factory.mktemp("secured"), SWARM, swarm_members(SWARM, [0, 1], mavlink=False), [endpoint]
    )
    process = start_router(security, endpoint)
    yield endpoint, security, process
    stop(process)


def member(security: RunSecurity, name: str, endpoint: str) -> zenoh.Session:
    return zenoh.open(zenoh_config(connect=[endpoint], config_file=security.config_for(name)))


def test_an_outsider_without_credentials_is_refused(
    secured: tuple[str, RunSecurity, subprocess.Popen[str]],
) -> None:
    endpoint, security, _ = secured
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(mode="client", connect=[endpoint]))
    with member(security, "agent-0", endpoint) as session:  # the router is up and admits members
        assert session.info.routers_zid()


def test_a_wrong_password_is_refused(
    secured: tuple[str, RunSecurity, subprocess.Popen[str]], tmp_path: Path,
) -> None:
    endpoint, security, _ = secured
    text = security.config_for("agent-0").read_text()
    password = json.loads(text)["transport"]["auth"]["usrpwd"]["password"]
    forged = tmp_path / "forged.json5"
    forged.write_text(text.replace(password, "not-" + password))
    forged.chmod(0o600)
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(connect=[endpoint], config_file=forged))


def _heard(session: zenoh.Session, key: str) -> tuple[list[str], threading.Lock]:
    got: list[str] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            got.append(str(sample.key_expr))

    session.declare_subscriber(key, on_sample)
    return got, lock


def test_a_member_publishing_under_another_members_key_is_dropped(
    secured: tuple[str, RunSecurity, subprocess.Popen[str]],
) -> None:
    endpoint, security, _ = secured
    open_ = functools.partial(member, security, endpoint=endpoint)
    with open_("agent-1") as robot_1, open_("agent-0") as robot_0, open_(OBSERVER) as observer, \
            open_("target") as target, open_("recorder") as recorder:
        got_0, lock_0 = _heard(robot_0, keys.omega_all(SWARM))
        got_obs, lock_obs = _heard(observer, f"{keys.prefix(SWARM)}/**")
        got_rec, lock_rec = _heard(recorder, keys.omega_all(SWARM))
        # its own key through a declared publisher, as cgvf-agent does: such a publisher sends only
        # while the router has told it of a subscriber (the rules must let that through)
        own = robot_1.declare_publisher(keys.omega(SWARM, 1))
        seq = 0

        def publish_both() -> bool:
            nonlocal seq
            seq += 1
            # robot 1 forges robot 0's state, then sends its own; the target forges robot 0's too
            robot_1.put(keys.omega(SWARM, 0), RobotState(0, seq, 0.0, (9.0, 9.0), (0.0, 0.0)).to_bytes())
            target.put(keys.omega(SWARM, 0), RobotState(0, seq, 0.0, (9.0, 9.0), (0.0, 0.0)).to_bytes())
            own.put(RobotState(1, seq, 0.0, (1.0, 2.0), (0.0, 0.0)).to_bytes())
            with lock_0, lock_obs, lock_rec:
                return all(keys.omega(SWARM, 1) in got for got in (got_0, got_obs, got_rec))

        assert support.wait_for(publish_both, DEADLINE_S, 0.02)
        deadline = time.monotonic() + QUIET_S
        while time.monotonic() < deadline:
            publish_both()
            time.sleep(0.02)
        with lock_0, lock_obs, lock_rec:
            assert keys.omega(SWARM, 0) not in got_0 + got_obs + got_rec
            assert set(got_0) == set(got_rec) == {keys.omega(SWARM, 1)}
            # every one of robot 1's publications after the first arrived (none lost to the rules)
            assert got_rec.count(keys.omega(SWARM, 1)) >= seq - 1


def test_cell_and_slow_keys_pass_the_rules_for_their_owner_only(
    secured: tuple[str, RunSecurity, subprocess.Popen[str]],
) -> None:
    """The neighbourhood scheme's keys (agent/neighbourhood.py): robot 1's cell and slow states
    reach robot 0's cell and slow subscribers and the recorder's full-rate one (not the slow copy);
    robot 1 forging robot 0's cell key is dropped."""
    endpoint, security, _ = secured
    open_ = functools.partial(member, security, endpoint=endpoint)
    cell = (2, -1)
    with open_("agent-1") as robot_1, open_("agent-0") as robot_0, open_("recorder") as recorder:
        got_cell, lock_cell = _heard(robot_0, keys.omega_cell_all(SWARM, cell))
        got_slow, lock_slow = _heard(robot_0, keys.omega_slow_all(SWARM))
        got_rec, lock_rec = _heard(recorder, keys.omega_cells_all(SWARM))
        own_cell = robot_1.declare_publisher(keys.omega_cell(SWARM, cell, 1))
        own_slow = robot_1.declare_publisher(keys.omega_slow(SWARM, 1))
        seq = 0

        def publish() -> bool:
            nonlocal seq
            seq += 1
            payload = RobotState(1, seq, 0.0, (1.0, 2.0), (0.0, 0.0)).to_bytes()
            own_cell.put(payload)
            own_slow.put(payload)
            forged = RobotState(0, seq, 0.0, (9.0, 9.0), (0.0, 0.0)).to_bytes()
            robot_1.put(keys.omega_cell(SWARM, cell, 0), forged)
            with lock_cell, lock_slow, lock_rec:
                return bool(got_cell and got_slow and got_rec)

        assert support.wait_for(publish, DEADLINE_S, 0.02)
        deadline = time.monotonic() + QUIET_S
        while time.monotonic() < deadline:
            publish()
            time.sleep(0.02)
        with lock_cell, lock_slow, lock_rec:
            assert set(got_cell) == set(got_rec) == {keys.omega_cell(SWARM, cell, 1)}
            assert set(got_slow) == {keys.omega_slow(SWARM, 1)}


def test_a_member_cannot_declare_another_members_token(
    secured: tuple[str, RunSecurity, subprocess.Popen[str]],
) -> None:
    endpoint, security, _ = secured
    seen: list[str] = []
    lock = threading.Lock()

    def on_token(sample: zenoh.Sample) -> None:
        with lock:
            seen.append(str(sample.key_expr))

    with member(security, "agent-0", endpoint) as robot_0, member(security, "agent-1", endpoint) as robot_1:
        robot_0.liveliness().declare_subscriber(keys.alive_all(SWARM, "agent"), on_token, history=True)
        forged = robot_1.liveliness().declare_token(keys.alive(SWARM, "agent", 0))
        own = robot_1.liveliness().declare_token(keys.alive(SWARM, "agent", 1))
        assert support.wait_for(lambda: keys.alive(SWARM, "agent", 1) in seen, DEADLINE_S)
        time.sleep(QUIET_S)
        with lock:
            assert keys.alive(SWARM, "agent", 0) not in seen
        forged.undeclare()
        own.undeclare()


def test_security_files_are_private_and_credentials_stay_out_of_the_router_output(
    tmp_path: Path,
) -> None:
    endpoint = tcp_endpoint(free_tcp_port())
    security = write_run_security(tmp_path, SWARM, swarm_members(SWARM, [0], mavlink=False), [endpoint])
    assert security.directory.stat().st_mode & 0o777 == 0o700
    for path in security.directory.iterdir():
        assert path.stat().st_mode & 0o777 == 0o600, path
    process = start_router(security, endpoint)
    with member(security, "agent-0", endpoint):
        pass
    os.killpg(process.pid, signal.SIGINT)
    process.wait(DEADLINE_S)
    output = (process.stdout.read() if process.stdout else "") + stop(process)
    for line in security.dictionary.read_text().splitlines():
        assert line.split(":", 1)[1] not in output
    with pytest.raises(FileExistsError):  # an earlier run's credentials are never rewritten in place
        write_run_security(tmp_path, SWARM, swarm_members(SWARM, [0], mavlink=False), [endpoint])


def test_a_readable_config_with_credentials_is_refused(tmp_path: Path) -> None:
    members = swarm_members(SWARM, [0], mavlink=False)
    security = write_run_security(tmp_path, SWARM, members, ["tcp/127.0.0.1:1"])
    path = security.config_for("agent-0")
    path.chmod(0o644)
    with pytest.raises(ValueError, match=r"--zenoh-config.* mode 0644.*chmod 600"):
        read_config_file(path)
    plain = tmp_path / "plain.json5"
    plain.write_text('{mode: "client"}')
    plain.chmod(0o644)
    read_config_file(plain)  # no credential in it: world-readable is fine


def test_the_security_directory_works_after_being_moved(tmp_path: Path) -> None:
    """Files named in the configs are relative to them: the directory can be copied elsewhere."""
    endpoint = tcp_endpoint(free_tcp_port())
    security = write_run_security(tmp_path, SWARM, swarm_members(SWARM, [0], mavlink=False), [endpoint])
    moved = tmp_path / "elsewhere"
    security.directory.rename(moved)
    config = read_config_file(moved / "router.json5")
    assert json.loads(config.get_json("transport/auth/usrpwd/dictionary_file")) == str(moved / "users.txt")


@pytest.mark.slow
def test_mutual_tls_admits_a_member_and_refuses_a_client_without_a_certificate(tmp_path: Path) -> None:
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    security = write_run_security(tmp_path, SWARM, swarm_members(SWARM, [0], mavlink=False)[:1], [endpoint],
                                  tls=True)
    assert not (security.directory / "ca.key").exists()  # nobody can sign another member
    for path in security.directory.iterdir():
        assert path.stat().st_mode & 0o777 == 0o600, path
    process = start_router(security, endpoint)
    try:
        with member(security, "agent-0", endpoint) as session:
            assert session.info.routers_zid()
        # the right password, the CA to trust the router, but no client certificate
        config = json.loads(security.config_for("agent-0").read_text())
        del config["transport"]["link"]["tls"]["connect_certificate"]
        del config["transport"]["link"]["tls"]["connect_private_key"]
        no_cert = security.directory / "no-cert.json5"
        no_cert.write_text(json.dumps(config))
        no_cert.chmod(0o600)
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(connect=[endpoint], config_file=no_cert))
    finally:
        stop(process)


def _cgvf_router(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lab.router", *argv], capture_output=True, text=True,
                          timeout=60)


def test_a_secured_router_refuses_a_plaintext_endpoint_off_loopback(tmp_path: Path) -> None:
    security = write_run_security(tmp_path, SWARM, swarm_members(SWARM, [0], mavlink=False),
                                  [tcp_endpoint(free_tcp_port())])
    result = _cgvf_router("--listen", "tcp/0.0.0.0:7447", "--zenoh-config", str(security.router_config))
    assert result.returncode == 2
    assert "tcp/0.0.0.0:7447 is plaintext off loopback" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_two_routers_with_written_security_files_join_one_swarm_over_tls(tmp_path: Path) -> None:
    """The multi-machine set-up on one machine: ``cgvf router --write-security``, the directory
    copied (moved) elsewhere, two routers joined over mutual TLS, one member on each."""
    port_a, port_b = free_tcp_port(), free_tcp_port()
    written = _cgvf_router("--write-security", str(tmp_path / "made"), "--swarm", SWARM, "--ids", "0-1",
                           "--host", "127.0.0.1", "--listen", f"tls/127.0.0.1:{port_a}")
    assert written.returncode == 0, written.stderr
    copied = tmp_path / "copy"  # "the other machine"
    (tmp_path / "made" / "zenoh").rename(copied)
    router_config = str(copied / "router.json5")
    a = subprocess.Popen([sys.executable, "-m", "lab.router", "--listen", f"tls/127.0.0.1:{port_a}",
                          "--zenoh-config", router_config], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    b = subprocess.Popen([sys.executable, "-m", "lab.router", "--listen", f"tls/127.0.0.1:{port_b}",
                          "--connect", f"tls/127.0.0.1:{port_a}", "--zenoh-config", router_config],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        for process in (a, b):
            assert process.stdout is not None and process.stdout.readline().startswith("router ready")
        got: list[str] = []
        on_a = zenoh_config(connect=[f"tls/127.0.0.1:{port_a}"], config_file=copied / "agent-0.json5")
        on_b = zenoh_config(connect=[f"tls/127.0.0.1:{port_b}"], config_file=copied / "agent-1.json5")
        with zenoh.open(on_a) as robot_0, zenoh.open(on_b) as robot_1:
            robot_1.declare_subscriber(keys.omega_all(SWARM), lambda s: got.append(str(s.key_expr)))
            publisher = robot_0.declare_publisher(keys.omega(SWARM, 0))
            seq = 0

            def heard() -> bool:
                nonlocal seq
                seq += 1
                publisher.put(RobotState(0, seq, 0.0, (1.0, 2.0), (0.0, 0.0)).to_bytes())
                return bool(got)

            assert support.wait_for(heard, DEADLINE_S, 0.05)
    finally:
        stop(b)
        stop(a)
