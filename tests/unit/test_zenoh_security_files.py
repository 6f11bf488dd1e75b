"""``run_security_files`` and ``files_of``: a run's Zenoh files by name, and which ones a process
needs (what ``cgvf compose`` hands each container), checked against what each config names."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import pytest

from swarm.zenoh_security import ROUTER_USER, files_of, run_security_files, swarm_members

SWARM = "unit"
FILE_KEYS = ("root_ca_certificate", "listen_private_key", "listen_certificate", "connect_private_key",
             "connect_certificate")  # fmt: skip


def _named_files(config: dict) -> set[str]:
    """The files a config names (its dictionary and TLS files)."""
    transport = config["transport"]
    names = {transport["auth"]["usrpwd"].get("dictionary_file")}
    tls = transport.get("link", {}).get("tls", {})
    names |= {tls.get(key) for key in FILE_KEYS}
    return {n for n in names if n}


@pytest.mark.parametrize("tls", [False, True])
def test_each_process_needs_exactly_its_own_files_and_every_one_exists(tls: bool) -> None:
    members = swarm_members(SWARM, [0, 1], mavlink=True)
    before = set(Path(tempfile.gettempdir()).glob("cgvf-zenoh-*"))
    files = run_security_files(SWARM, members, ["tls/router:7447"], tls=tls,
                               listen_endpoints=["tls/0.0.0.0:7447"])  # fmt: skip
    assert set(Path(tempfile.gettempdir()).glob("cgvf-zenoh-*")) == before  # nothing left on disk
    needed: set[str] = set()
    for name in [ROUTER_USER, *(m.name for m in members)]:
        own = files_of(name, tls)
        assert set(own) <= set(files), name
        config = json.loads(files[own[0]])
        assert _named_files(config) == set(own[1:]), name
        needed |= set(own)
    assert needed == set(files)  # every file written belongs to someone
    router = json.loads(files["router.json5"])
    assert router["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]
    assert json.loads(files["agent-1.json5"])["connect"]["endpoints"] == ["tls/router:7447"]
    assert b"agent-0" not in files["agent-1.json5"]  # a robot's config names only itself
