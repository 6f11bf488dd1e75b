"""The Zenoh secrets ``cgvf compose`` writes work, without a Docker engine: a real ``cgvf router``
process started with the generated router config admits a member with its generated config and
refuses an outsider, over real mutual TLS on loopback.

Only the endpoints are rewritten (the router listens on ``tls/127.0.0.1:PORT`` instead of
``tls/0.0.0.0:7447``, the member connects there instead of ``tls/router:7447``): the router's
certificate names ``127.0.0.1`` as well as ``router``, for the published port.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from lab import compose
from swarm.zenoh_session import free_tcp_port, zenoh_config

ROOT = Path(__file__).resolve().parents[2]
DEADLINE_S = 15.0
pytestmark = pytest.mark.slow  # a cgvf compose call makes ~80 certificates with openssl


def _write_compose(directory: Path) -> Path:
    directory.mkdir()
    out = directory / "docker-compose.yml"
    user = f"{os.getuid()}:{os.getgid()}" if os.getuid() != 0 else "1000:1000"
    args = [str(ROOT / "scenarios/paper-torus.toml"), "--out", str(out), "--context", ".", "--user", user]
    assert compose.main(args) == 0
    return compose.files_dir(out) / "secrets"


def _rewritten(secrets_dir: Path, name: str, section: str, endpoint: str) -> Path:
    """``name`` with only its ``section`` endpoints changed, beside it (0600, so the relative
    names of its dictionary and certificates resolve as in ``/run/secrets/``)."""
    config = json.loads((secrets_dir / name).read_text())
    config[section]["endpoints"] = [endpoint]
    path = secrets_dir / f"local-{name}"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump(config, f)
    return path


def test_the_generated_router_config_admits_a_member_and_refuses_outsiders(tmp_path: Path) -> None:
    secrets_dir = _write_compose(tmp_path / "run")
    other_run = _write_compose(tmp_path / "other")  # an earlier compose call: its credentials are retired
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    router_config = _rewritten(secrets_dir, "router.json5", "listen", endpoint)
    router = subprocess.Popen(
        [sys.executable, "-m", "lab.router", "--listen", endpoint, "--zenoh-config", str(router_config)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        assert router.stdout is not None
        line = router.stdout.readline()
        assert line.startswith("router ready"), (line, router.stderr.read() if router.stderr else "")
        member = _rewritten(secrets_dir, "agent-0.json5", "connect", endpoint)
        with zenoh.open(zenoh_config(connect=[endpoint], config_file=member)) as session:
            assert session.info.routers_zid()
        # by a DNS name, as members reach tls/router:7447: the certificate's name is verified
        by_name = endpoint.replace("127.0.0.1", "localhost")
        with zenoh.open(zenoh_config(connect=[by_name], config_file=member)) as session:
            assert session.info.routers_zid()
        with pytest.raises(zenoh.ZError):  # no credentials at all
            zenoh.open(zenoh_config(mode="client", connect=[endpoint]))
        stale = _rewritten(other_run, "agent-0.json5", "connect", endpoint)
        with pytest.raises(zenoh.ZError):  # a well-formed member of another compose call
            zenoh.open(zenoh_config(connect=[endpoint], config_file=stale))
    finally:
        if router.poll() is None:
            os.killpg(router.pid, signal.SIGINT)
        try:
            router.wait(DEADLINE_S)
        except subprocess.TimeoutExpired:
            os.killpg(router.pid, signal.SIGKILL)
            router.wait()
        for stream in (router.stdout, router.stderr):
            if stream is not None:
                stream.close()
