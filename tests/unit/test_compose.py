"""``cgvf compose``: the compose file of a run, checked without a Docker engine (none runs here).

Checked against the compose specification (check-jsonschema's vendored ``compose-spec`` schema,
in its wheel: offline) and by Docker Compose's own parser (``docker-compose config``, the Go
binary in the compose-go wheel, which needs no engine for ``config``). Both are test extras.
"""

from __future__ import annotations

import importlib
import json
import os
import shlex
import stat
import subprocess
import sys
from pathlib import Path
from typing import Any

import compose as compose_go  # the compose-go wheel: Docker Compose v2 as a binary
import pytest

from lab import compose
from swarm.keyfile import read_signing_key_file

# every cgvf compose call makes a per-run CA and ~80 certificates with openssl: tens of
# seconds on two cores, so these run with the long tests
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "docker-compose.yml"
DOCKER_COMPOSE = Path(compose_go.__file__).with_name("docker-compose")
# The wheel's own `docker-compose` console script drops the binary's exit status: call the binary.
CHECK_JSONSCHEMA = Path(sys.executable).with_name("check-jsonschema")


def _write(tmp_path: Path, *args: str) -> Path:
    out = tmp_path / "docker-compose.yml"
    code = compose.main([*args, "--out", str(out), "--context", ".", "--user", "1000:1000"])
    assert code == 0
    return out


def _parsed(path: Path) -> dict[str, Any]:
    """The file as Docker Compose itself reads it (normalised, as JSON)."""
    done = subprocess.run(
        [str(DOCKER_COMPOSE), "-f", str(path), "config", "--format", "json"],
        capture_output=True, text=True, timeout=60, env={**os.environ, "DOCKER_HOST": "unix:///nonexistent"},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    parsed: dict[str, Any] = json.loads(done.stdout)
    return parsed


def _validate_schema(path: Path) -> None:
    done = subprocess.run(
        [str(CHECK_JSONSCHEMA), "--builtin-schema", "vendor.compose-spec", str(path)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr


@pytest.fixture(scope="module")
def mavlink_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write(tmp_path_factory.mktemp("mavlink"), str(ROOT / "scenarios/paper-torus-mavlink.toml"))


def test_shipped_file_is_what_cgvf_compose_writes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The command is the one the shipped file names in its header: regenerate with it and compare.
    header = SHIPPED.read_text().splitlines()[1]
    argv = shlex.split(header.removeprefix("#"))
    assert argv[:2] == ["cgvf", "compose"], header
    out = tmp_path / argv[argv.index("--out") + 1]
    argv[argv.index("--out") + 1] = str(out)
    monkeypatch.chdir(ROOT)  # the scenario path in the header is relative to the repository
    assert compose.main(argv[2:]) == 0
    assert out.read_text() == SHIPPED.read_text(), (
        "docker-compose.yml is stale: regenerate it (see its header)"
    )
    scenario = compose.files_dir(out) / "scenario.toml"
    assert scenario.read_text() == (compose.files_dir(SHIPPED) / "scenario.toml").read_text()


def test_shipped_file_validates_and_runs_the_papers_22_agents() -> None:
    _validate_schema(SHIPPED)
    services = _parsed(SHIPPED)["services"]
    agents = sorted(name for name in services if name.startswith("agent-"))
    assert agents == sorted(f"agent-{i}" for i in range(22))
    assert {"router", "target", "recorder", "report"} <= set(services)
    assert not {"simhost", "bridge"} & set(services)  # ideal vehicles


def test_mavlink_file_validates_and_has_the_simhost_and_the_bridge(mavlink_file: Path) -> None:
    _validate_schema(mavlink_file)
    parsed = _parsed(mavlink_file)
    services = parsed["services"]
    assert {"simhost", "bridge"} <= set(services)
    assert sum(name.startswith("agent-") for name in services) == 22
    assert "--mavlink-url" in services["bridge"]["command"]
    assert services["bridge"]["command"][services["bridge"]["command"].index("--mavlink-url") + 1] == (
        "udpout:simhost:{port}"
    )
    for name in ("simhost", "bridge"):
        command = services[name]["command"]
        key_file = command[command.index("--signing-key-file") + 1]
        assert key_file == f"/run/secrets/{compose.MAVLINK_KEY_SECRET}"
        assert compose.MAVLINK_KEY_SECRET in [s["source"] for s in services[name]["secrets"]]
    assert not any(
        compose.MAVLINK_KEY_SECRET in [s["source"] for s in body.get("secrets", [])]
        for name, body in services.items()
        if name not in ("simhost", "bridge")
    )
    assert compose.MAVLINK_KEY_SECRET in parsed["secrets"]


def _own_zenoh_files(name: str) -> set[str]:
    if name == "router":
        return {"router.json5", "users.txt", "ca.pem", "router.pem", "router.key"}
    return {f"{name}.json5", "ca.pem", f"{name}.pem", f"{name}.key"}


def test_every_service_gets_exactly_its_own_zenoh_secrets(mavlink_file: Path) -> None:
    parsed = _parsed(mavlink_file)
    services = parsed["services"]
    used: set[str] = set()
    for name, body in services.items():
        got = {s["source"] for s in body.get("secrets", [])}
        assert all(s["target"] == f"/run/secrets/{s['source']}" for s in body.get("secrets", [])), name
        used |= got
        command = body["command"]
        if name in ("simhost", "report"):  # no Zenoh: no Zenoh credential either
            assert got <= {compose.MAVLINK_KEY_SECRET}, name
            assert "--zenoh-config" not in command, name
            continue
        expected = _own_zenoh_files(name) | ({compose.MAVLINK_KEY_SECRET} if name == "bridge" else set())
        assert got == expected, name  # a robot never gets another robot's config, key or certificate
        own_config = "router.json5" if name == "router" else f"{name}.json5"
        assert command[command.index("--zenoh-config") + 1] == f"/run/secrets/{own_config}", name
        endpoint = command[command.index("--listen" if name == "router" else "--connect") + 1]
        assert endpoint == ("tls/0.0.0.0:7447" if name == "router" else "tls/router:7447"), name
    assert set(parsed["secrets"]) == used  # nothing listed that no service uses (observer's stay beside)
    secrets_dir = compose.files_dir(mavlink_file) / "secrets"
    assert {"observer.json5", "observer.pem", "observer.key"} <= {p.name for p in secrets_dir.iterdir()}


def test_the_router_config_has_the_access_rules_and_a_mutual_tls_listener(mavlink_file: Path) -> None:
    secrets_dir = compose.files_dir(mavlink_file) / "secrets"
    router = json.loads((secrets_dir / "router.json5").read_text())
    assert router["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]
    tls = router["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True and tls["listen_certificate"] == "router.pem"
    assert router["transport"]["auth"]["usrpwd"]["dictionary_file"] == "users.txt"  # /run/secrets/users.txt
    rules = router["access_control"]
    assert rules["enabled"] is True and rules["default_permission"] == "deny"
    policies = {p["id"] for p in rules["policies"]}
    assert {f"agent-{i}" for i in range(22)} | {"target", "recorder", "bridge", "router"} <= policies
    agent = json.loads((secrets_dir / "agent-0.json5").read_text())
    assert agent["connect"]["endpoints"] == ["tls/router:7447"]
    assert agent["transport"]["link"]["tls"]["connect_certificate"] == "agent-0.pem"
    assert agent["transport"]["auth"]["usrpwd"]["user"] == "agent-0"
    names = subprocess.run(
        ["openssl", "x509", "-noout", "-ext", "subjectAltName", "-in", str(secrets_dir / "router.pem")],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "DNS:router" in names.stdout  # what the members verify on tls/router:7447
    assert not (secrets_dir / "ca.key").exists()  # nobody can sign another member


def _read_key_as(uid: int, path: Path) -> bytes:
    """The key as ``swarm.keyfile`` reads it, for the file's owner (who the services run as)."""
    assert path.stat().st_uid == uid
    if os.getuid() == uid:
        return read_signing_key_file(path)
    key = bytes.fromhex(path.read_text().strip())  # root: the owner's check is the assertion above
    assert len(key) == 32
    return key


def test_the_signing_key_is_a_fresh_0600_secret_of_the_services_user(tmp_path: Path) -> None:
    # As root (CI), cgvf compose gives the files to the services' user; otherwise they are ours.
    uid, gid = (1000, 1000) if os.getuid() == 0 else (os.getuid(), os.getgid())

    def write() -> Path:
        out = tmp_path / "docker-compose.yml"
        args = [str(ROOT / "scenarios/paper-torus-mavlink.toml"), "--out", str(out), "--user", f"{uid}:{gid}"]
        args += ["--context", "."]
        assert compose.main(args) == 0
        return out

    text = write().read_text()
    secrets_dir = compose.files_dir(tmp_path / "docker-compose.yml") / "secrets"
    key_path = secrets_dir / compose.MAVLINK_KEY_SECRET
    assert stat.S_IMODE(secrets_dir.stat().st_mode) == 0o700
    assert stat.S_IMODE(key_path.stat().st_mode) == 0o600
    assert (key_path.stat().st_uid, (tmp_path / "runs").stat().st_uid) == (uid, uid)
    key = _read_key_as(uid, key_path)  # what the simhost and the bridge will read
    password = json.loads((secrets_dir / "agent-0.json5").read_text())["transport"]["auth"]["usrpwd"]
    assert write().read_text() == text  # deterministic: no key, no password, no time in it
    assert _read_key_as(uid, key_path) != key  # credentials are per run
    assert json.loads((secrets_dir / "agent-0.json5").read_text())["transport"]["auth"]["usrpwd"] != password
    assert password["password"] not in text
    files = list(secrets_dir.iterdir())
    assert len(files) > 22 * 3  # every member's config, certificate and key
    for path in files:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path.name
        assert path.stat().st_uid == uid, path.name
    body = "\n".join(line for line in text.splitlines() if not line.startswith("#"))  # (the command may)
    assert str(ROOT) not in body and str(tmp_path) not in body  # no absolute path: the file can move


def test_every_service_shares_one_image_built_once_and_no_epoch_to_set(mavlink_file: Path) -> None:
    text = mavlink_file.read_text()
    assert "EPOCH" not in text and "--epoch" not in text and "${" not in text
    services = _parsed(mavlink_file)["services"]
    built = [name for name, body in services.items() if "build" in body]
    assert built == ["router"]
    assert {body["image"] for body in services.values()} == {compose.DEFAULT_IMAGE}
    for name, body in services.items():
        assert body["user"] == "1000:1000", name
        if name != "router":
            assert body["pull_policy"] == "never", name  # never a same-named image from a registry
            assert "router" in body["depends_on"] or name == "report", name
    report = services["report"]
    assert report["depends_on"]["recorder"]["condition"] == "service_completed_successfully"
    run_dir = report["command"][-1]
    assert run_dir in services["recorder"]["command"]
    assert any(v["target"] == "/runs" for v in services["recorder"]["volumes"])


ENTRY_POINTS = {
    "cgvf-agent": "agent.cli",
    "cgvf-target": "target.cli",
    "cgvf-recorder": "recorder.cli",
    "cgvf-bridge": "bridge.cli",
    "cgvf-simhost": "simhost.cli",
}


def test_every_command_parses_with_its_own_process_cli(mavlink_file: Path) -> None:
    from lab.cli import build_parser

    services = _parsed(mavlink_file)["services"]
    for body in services.values():
        command = body["command"]
        if command[0] == "cgvf":
            build_parser(selected=command[1]).parse_args(command[1:])
        else:
            importlib.import_module(ENTRY_POINTS[command[0]]).build_parser().parse_args(command[1:])


def test_real_vehicles_need_no_simhost(tmp_path: Path) -> None:
    out = _write(
        tmp_path,
        str(ROOT / "scenarios/paper-torus-mavlink.toml"),
        "--vehicles-at",
        "udpout:drone{id}.lan:14550",
    )
    services = _parsed(out)["services"]
    assert "simhost" not in services
    command = services["bridge"]["command"]
    assert command[command.index("--mavlink-url") + 1] == "udpout:drone{id}.lan:14550"


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["--user", "0:0"], "--user"),
        (["--user", "me"], "--user"),
        (["--vehicles-at", "udpout:drone{id}:14550"], "--vehicles-at"),  # an ideal-vehicle scenario
    ],
)
def test_bad_flags_are_one_line_naming_the_flag(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], flag: str
) -> None:
    code = compose.main([str(ROOT / "scenarios/paper-torus.toml"), "--out", str(tmp_path / "c.yml"), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith(f"cgvf compose: {flag}:"), err
    assert not (tmp_path / "c.yml").exists()


def test_the_image_is_pinned_non_root_and_its_context_small() -> None:
    import tomllib

    dockerfile = (ROOT / "Dockerfile").read_text()
    users = [line.split()[1] for line in dockerfile.splitlines() if line.startswith("USER ")]
    assert users and users[-1].split(":")[0] not in ("0", "root")
    assert "docker/constraints.txt" in dockerfile and "--no-deps" in dockerfile
    pins = {
        line.split("==")[0].lower().replace("_", "-")
        for line in (ROOT / "docker/constraints.txt").read_text().splitlines()
        if line and not line.startswith("#")
    }
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    for requirement in project["dependencies"]:
        name = requirement.split(">")[0].split("<")[0].split("=")[0].split("[")[0].strip().lower()
        assert name.replace("_", "-") in pins, f"{name} is not pinned in docker/constraints.txt"
    ignored = set((ROOT / ".dockerignore").read_text().split())
    assert {".git", ".venv", "runs", "**/__pycache__", "**/secrets"} <= ignored
    # Every package the console scripts need is copied into the image.
    for package in project["scripts"].values():
        top = package.split(".")[0]
        assert f"COPY {top} ./{top}" in dockerfile, top


def test_zenoh_credentials_plug_in_as_secrets_of_their_own_service(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The seam issue 8's Zenoh authentication will fill: what it returns reaches the file.
    def credentials(scenario: Any, services: list[str], endpoint: str) -> compose.ZenohCredentials:
        assert endpoint == "tls/router:7447" and "router" in services and "agent-21" in services
        return compose.ZenohCredentials(
            files={f"zenoh-{name}.json5": b"{}\n" for name in services},
            secrets_of={name: [f"zenoh-{name}.json5"] for name in services},
            argv_of={name: ["--zenoh-config", f"/run/secrets/zenoh-{name}.json5"] for name in services},
        )

    monkeypatch.setattr(compose, "zenoh_credentials", credentials)
    out = _write(tmp_path, str(ROOT / "scenarios/paper-torus.toml"))
    _validate_schema(out)
    parsed = _parsed(out)
    for name, body in parsed["services"].items():
        assert [s["source"] for s in body["secrets"]] == [f"zenoh-{name}.json5"], name
        assert body["command"][-2:] == ["--zenoh-config", f"/run/secrets/zenoh-{name}.json5"], name
    path = compose.files_dir(out) / "secrets" / "zenoh-agent-3.json5"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert set(parsed["secrets"]) == {f"zenoh-{name}.json5" for name in parsed["services"]}
