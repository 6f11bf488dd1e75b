"""Per-run Zenoh credentials and access control, with Zenoh's own mechanisms (no crypto of ours).

``cgvf up`` calls :func:`write_run_security` once per run. It writes, under ``DIR/zenoh/``
(mode 0700, every file 0600, created fresh):

- ``users.txt``: the router's user/password dictionary (``transport.auth.usrpwd.dictionary_file``),
  one random password per process of the run;
- ``router.json5``: the router's config: that dictionary and an ``access_control`` block with
  ``default_permission: "deny"`` and one policy per member (subject = its username): what it may
  publish (``put``/``delete`` ingress), which liveliness tokens it may declare, what it may
  subscribe to (``declare_subscriber`` ingress, ``put``/``delete`` egress) and which tokens it may
  watch;
- ``<member>.json5``: one client config per process with its own username and password;
- with ``tls=True``, a per-run CA (``ca.pem``; its key is deleted once the certificates are
  signed), the router's certificate and one client certificate per member (common name = the
  member's name) made with the ``openssl`` command line, and the configs set for mutual TLS
  (``transport.link.tls``; used on ``tls/`` endpoints).

Files named inside a config are relative to its directory, so the directory can be copied to
another machine as it is. A child gets only the path of its own config (``--zenoh-config``): no
credential is ever on a command line, in ``launch.json`` or in a log. Whoever can read the run
directory as its owner is trusted (docs/SECURITY.md, "Zenoh").
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from swarm.messages import keys

ROUTER_USER = "router"
OBSERVER = "observer"
"""A member that may hear everything of the swarm and publish nothing (the launcher's progress
line, tools and tests joining a running swarm through ``launch.json``)."""

_PUBLISH = ["put", "delete"]


@dataclass(frozen=True)
class Member:
    """One process's rights: key expressions it may publish, declare tokens on, hear, watch, query
    (``get``) and answer (a queryable)."""

    name: str
    publishes: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()
    watches: tuple[str, ...] = ()
    queries: tuple[str, ...] = ()
    answers: tuple[str, ...] = ()


@dataclass(frozen=True)
class RunSecurity:
    """The files of one run's Zenoh security, all under ``directory``."""

    directory: Path
    router_config: Path
    dictionary: Path
    member_configs: dict[str, Path] = field(default_factory=dict)
    tls: bool = False

    def config_for(self, name: str) -> Path:
        """The client config of member ``name`` (``agent-3``, ``target``, ...)."""
        try:
            return self.member_configs[name]
        except KeyError:
            raise ValueError(f"zenoh security: no credentials for {name!r} in {self.directory}") from None


def swarm_members(swarm: str, robot_ids: Iterable[int], mavlink: bool) -> list[Member]:
    """Every process of a ``cgvf up`` run with what it may publish and hear (the launcher's plan).

    The start barrier (swarm/barrier.py): agents, the recorder and the bridge (per vehicle)
    declare ``ready/<role>/<id>`` tokens and follow the epoch (subscribe to and query
    ``epoch``); only the target watches the ready tokens and announces the epoch.
    """
    ids = list(robot_ids)
    epoch = keys.epoch(swarm)
    members = []
    for i in ids:
        publishes = [keys.omega(swarm, i), keys.omega_cell_any(swarm, i),
                     keys.omega_slow(swarm, i), keys.estimate(swarm, i), keys.diag(swarm, i),
                     keys.stats(swarm, "agent", i)]
        subscribes = [keys.omega_any(swarm), keys.target(swarm), keys.estimate_all(swarm), epoch]
        if mavlink:
            publishes.append(keys.cmd(swarm, i))
            subscribes.append(keys.pose(swarm, i))
        members.append(Member(f"agent-{i}", tuple(publishes),
                              (keys.alive(swarm, "agent", i), keys.ready(swarm, "agent", i)),
                              tuple(subscribes), (keys.alive_all(swarm, "agent"),), queries=(epoch,)))
    members.append(Member("target", (keys.target(swarm), epoch), (keys.alive(swarm, "target", 0),),
                          watches=(keys.ready_all(swarm), keys.startup_all(swarm)), answers=(epoch,)))
    members.append(Member(
        "recorder", (), (keys.alive(swarm, "recorder", 0), keys.ready(swarm, "recorder", 0)),
        (keys.diag_all(swarm), keys.target(swarm), keys.omega_all(swarm), keys.omega_cells_all(swarm),
         keys.stats_all(swarm), epoch),
        queries=(epoch,)))
    if mavlink:
        tokens = [k for i in ids for k in (keys.alive(swarm, "bridge", i), keys.ready(swarm, "vehicle", i),
                                           f"{keys.prefix(swarm)}/startup/vehicle/{i}/*")]
        members.append(Member(
            "bridge", tuple(keys.pose(swarm, i) for i in ids), tuple(tokens),
            # the bridge declares one subscriber on cmd/*; egress filtering still limits it to its ids
            (keys.cmd_all(swarm), *(keys.cmd(swarm, i) for i in ids), epoch), queries=(epoch,)))
    everything = f"{keys.prefix(swarm)}/**"
    members.append(Member(OBSERVER, (), (), (everything,), (everything,), queries=(epoch,)))
    return members


def _rule(rule_id: str, messages: list[str], flow: str, key_exprs: Sequence[str]) -> dict[str, object]:
    return {"id": rule_id, "messages": messages, "flows": [flow], "permission": "allow",
            "key_exprs": list(key_exprs)}


def access_control(swarm: str, members: Sequence[Member]) -> dict[str, object]:
    """The router's ``access_control`` block: deny by default, one policy per member.

    The router is where every message passes, so it is where the rules are enforced: ``ingress``
    is what a member sends to the router, ``egress`` what the router delivers to it.
    """
    rules: list[dict[str, object]] = []
    subjects: list[dict[str, object]] = []
    policies: list[dict[str, object]] = []
    for m in members:
        mine: list[dict[str, object]] = []
        if m.publishes:
            mine.append(_rule(f"{m.name}/publish", _PUBLISH, "ingress", m.publishes))
            # A declared publisher sends only while the router has told it of a matching subscriber,
            # and the router checks that declaration's own key expression (omega/*, stats/**,
            # cgvf/<swarm>/**) against the rule, so the rule must cover them all: a member learns
            # which key expressions are subscribed to, nothing more.
            mine.append(_rule(f"{m.name}/publish-interest", ["declare_subscriber"], "egress",
                              [f"{keys.prefix(swarm)}/**"]))
        if m.tokens:
            mine.append(_rule(f"{m.name}/token", ["liveliness_token"], "ingress", m.tokens))
        if m.subscribes:
            mine.append(_rule(f"{m.name}/subscribe", ["declare_subscriber"], "ingress", m.subscribes))
            mine.append(_rule(f"{m.name}/hear", _PUBLISH, "egress", m.subscribes))
        if m.watches:
            mine.append(_rule(f"{m.name}/watch", ["declare_liveliness_subscriber", "liveliness_query"],
                              "ingress", m.watches))
            mine.append(_rule(f"{m.name}/seen", ["liveliness_token", "reply"], "egress", m.watches))
        if m.queries:
            mine.append(_rule(f"{m.name}/query", ["query"], "ingress", m.queries))
            mine.append(_rule(f"{m.name}/replies", ["reply"], "egress", m.queries))
        if m.answers:
            mine.append(_rule(f"{m.name}/answer", ["declare_queryable", "reply"], "ingress", m.answers))
            mine.append(_rule(f"{m.name}/asked", ["query"], "egress", m.answers))
        if not mine:
            continue
        rules += mine
        subjects.append({"id": m.name, "usernames": [m.name]})
        policies.append({"id": m.name, "rules": [r["id"] for r in mine], "subjects": [m.name]})
    # Other routers of the same run (several machines) forward everything of the swarm.
    everything = [f"{keys.prefix(swarm)}/**"]
    every_message = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                     "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
    router_rules = [_rule(f"{ROUTER_USER}/{flow}", every_message, flow, everything)
                    for flow in ("ingress", "egress")]
    rules += router_rules
    # The router that connects presents its username; the one it connects to presents only its
    # certificate (usrpwd authenticates the connecting side), hence a subject for each.
    subjects.append({"id": ROUTER_USER, "usernames": [ROUTER_USER]})
    subjects.append({"id": f"{ROUTER_USER}-certificate", "cert_common_names": [ROUTER_USER]})
    policies.append({"id": ROUTER_USER, "rules": [r["id"] for r in router_rules],
                     "subjects": [ROUTER_USER, f"{ROUTER_USER}-certificate"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _write_private(path: Path, text: str) -> Path:
    """Create ``path`` (it must not exist) with mode 0600; never into a file someone else prepared."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    return path


def _tls_block(cert_name: str, listen: bool) -> dict[str, object]:
    # Names relative to the config's directory (swarm.zenoh_session.read_config_file resolves them).
    block: dict[str, object] = {
        "root_ca_certificate": "ca.pem",
        "enable_mtls": True,
        "connect_private_key": f"{cert_name}.key",
        "connect_certificate": f"{cert_name}.pem",
        "verify_name_on_connect": True,
    }
    if listen:
        block["listen_private_key"] = f"{cert_name}.key"
        block["listen_certificate"] = f"{cert_name}.pem"
    return block


def _openssl(args: Sequence[str], directory: Path) -> None:
    # umask 077: every key and certificate openssl writes is born 0600
    result = subprocess.run(["openssl", *args], cwd=directory, capture_output=True, text=True,
                            preexec_fn=lambda: os.umask(0o077), timeout=60)
    if result.returncode != 0:
        raise RuntimeError(f"zenoh security: openssl {args[0]} failed: {result.stderr.strip()[-300:]}")


def make_certificates(directory: Path, names: Sequence[str], router_hosts: Sequence[str]) -> None:
    """A per-run CA and one EC P-256 certificate per name, signed by it, with the ``openssl`` CLI.

    The router's certificate (``router.pem``) names ``router_hosts`` (IP addresses or DNS names) so
    clients can verify it; a client certificate's common name is the member's name. The CA's key
    is deleted at the end: nobody can sign another member for this run.
    """
    if shutil.which("openssl") is None:
        raise RuntimeError("zenoh security: TLS needs the openssl command line, which is not installed")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
    _openssl(["req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "7",
              "-subj", "/CN=cgvf-run-ca", "-addext", "basicConstraints=critical,CA:TRUE"], directory)
    for name in names:
        _openssl(["req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}"],
                 directory)
        sans = [f"IP:{h}" if h.replace(".", "").isdigit() or ":" in h else f"DNS:{h}" for h in router_hosts]
        ext = (f"subjectAltName={','.join(sans)}\n" if name == ROUTER_USER else "") + \
            "basicConstraints=CA:FALSE\n"
        (directory / f"{name}.ext").unlink(missing_ok=True)
        _write_private(directory / f"{name}.ext", ext)
        _openssl(["x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
                  "-CAcreateserial", "-out", f"{name}.pem", "-days", "7", "-extfile", f"{name}.ext"],
                 directory)
        (directory / f"{name}.csr").unlink()
        (directory / f"{name}.ext").unlink()
    (directory / "ca.key").unlink()
    (directory / "ca.srl").unlink(missing_ok=True)


def write_run_security(
    run_dir: Path,
    swarm: str,
    members: Sequence[Member],
    router_endpoints: Sequence[str],
    tls: bool = False,
    router_hosts: Sequence[str] = ("127.0.0.1", "localhost"),
    listen_endpoints: Sequence[str] | None = None,
) -> RunSecurity:
    """Write a run's router config, dictionary and member configs under ``run_dir/zenoh``.

    ``router_endpoints`` is where the router listens and where members connect (``tcp/...`` on one
    machine; ``tls/...`` with ``tls=True``); ``listen_endpoints``, when given, is where the router
    listens instead (``tls/0.0.0.0:7447`` in a container that members reach as ``router``).
    Raises FileExistsError if ``run_dir/zenoh`` exists: credentials of an earlier run are never
    reused or overwritten in place.
    """
    directory = run_dir / "zenoh"
    directory.mkdir(mode=0o700)
    os.chmod(directory, 0o700)  # mkdir's mode is masked by the umask
    names = [m.name for m in members]
    if len(set(names)) != len(names) or ROUTER_USER in names:
        raise ValueError(f"zenoh security: member names must be unique and not {ROUTER_USER!r}")
    passwords = {name: secrets.token_urlsafe(24) for name in [ROUTER_USER, *names]}
    dictionary = _write_private(directory / "users.txt",
                                "".join(f"{name}:{password}\n" for name, password in passwords.items()))
    if tls:
        make_certificates(directory, [ROUTER_USER, *names], router_hosts)
    scouting = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
    router: dict[str, object] = {
        "mode": "router",
        "listen": {"endpoints": list(router_endpoints if listen_endpoints is None else listen_endpoints)},
        "scouting": scouting,
        "transport": {"auth": {"usrpwd": {"user": ROUTER_USER, "password": passwords[ROUTER_USER],
                                          "dictionary_file": dictionary.name}}},
        "access_control": access_control(swarm, members),
    }
    if tls:
        router["transport"]["link"] = {"tls": _tls_block(ROUTER_USER, listen=True)}  # type: ignore[index]
    router_config = _write_private(directory / "router.json5", json.dumps(router, indent=2) + "\n")
    configs = {}
    for name in names:
        client: dict[str, object] = {
            "mode": "client",
            "connect": {"endpoints": list(router_endpoints)},
            "scouting": scouting,
            "transport": {"auth": {"usrpwd": {"user": name, "password": passwords[name]}}},
        }
        if tls:
            client["transport"]["link"] = {"tls": _tls_block(name, listen=False)}  # type: ignore[index]
        configs[name] = _write_private(directory / f"{name}.json5", json.dumps(client, indent=2) + "\n")
    return RunSecurity(directory, router_config, dictionary, configs, tls)


def files_of(name: str, tls: bool) -> list[str]:
    """The files of a run's security that process ``name`` needs, by name: its own config (the
    router's also its dictionary) and, with TLS, the CA and its own certificate and key."""
    own = ["router.json5", "users.txt"] if name == ROUTER_USER else [f"{name}.json5"]
    return own + (["ca.pem", f"{name}.pem", f"{name}.key"] if tls else [])


def run_security_files(
    swarm: str,
    members: Sequence[Member],
    router_endpoints: Sequence[str],
    tls: bool = False,
    router_hosts: Sequence[str] = ("127.0.0.1", "localhost"),
    listen_endpoints: Sequence[str] | None = None,
) -> dict[str, bytes]:
    """What :func:`write_run_security` writes, as file name -> content, with no run directory left.

    For a deployment that places the files itself (``cgvf compose``: one compose secret per file).
    The names inside the configs stay relative, so the files work from any one directory. They are
    made in a private temporary directory (0700, files 0600), removed before this returns.
    """
    with tempfile.TemporaryDirectory(prefix="cgvf-zenoh-") as tmp:
        security = write_run_security(Path(tmp), swarm, members, router_endpoints, tls, router_hosts,
                                      listen_endpoints)
        return {path.name: path.read_bytes() for path in sorted(security.directory.iterdir())}
