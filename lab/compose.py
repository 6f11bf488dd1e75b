"""``cgvf compose SCENARIO --out FILE``: the run of ``cgvf up`` as a Docker Compose file.

One service per process, with the argv :func:`lab.launcher.plan` gives the launcher's children
(so the two cannot drift apart): ``router``, ``recorder``, ``target``, ``agent-<i>`` per robot,
in ``mavlink`` mode ``simhost`` and ``bridge`` (with ``--vehicles-at URL`` the bridge talks to
real vehicles and there is no simhost), and ``report``, which runs ``cgvf report`` once the
recorder has exited 0 (``depends_on: condition: service_completed_successfully``). Nothing is set
by hand: the start barrier (``swarm.barrier``) fixes the epoch once every member is ready.

Next to ``FILE`` (its paths are relative to its directory): ``<stem>.d/scenario.toml``, the
resolved scenario every service reads (a compose ``config``); ``<stem>.d/secrets/`` (0700, files
0600, fresh each time): the run's credentials as compose ``secrets``, the MAVLink signing key and
Zenoh's (:func:`zenoh_credentials`: mutual TLS and passwords, each service only its own);
``runs/``, bind-mounted, made here (not by Docker, as root).

Docker Compose bind-mounts a file secret with its owner and mode on the host (it ignores a
secret's ``uid``/``mode``), and ``swarm.keyfile`` refuses a key file not owned by the reader. So
every service runs as ``--user UID:GID``, by default the user running ``cgvf compose``, who owns
the secrets and ``runs/``; the image's own user (non-root) is the fallback without ``user:``.

One image (``--image``) is built once, by the ``router`` service every other service depends on;
the others name it with ``pull_policy: never``. The output is deterministic (sorted keys, no
timestamps, no absolute paths): the same command writes the same text, so the shipped
``docker-compose.yml`` is checked against it (tests/unit/test_compose.py).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import secrets
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from lab.launcher import DEFAULT_START_TIMEOUT_S, ChildSpec, plan
from swarm.cli_common import CASE_HELP, OneLineParser, add_common_arguments, plain_text
from swarm.keyfile import write_signing_key_file

EXIT_OK, EXIT_USAGE = 0, 2
DEFAULT_IMAGE = "cgvf-swarm"
ROUTER_PORT = 7447
ROUTER_LISTEN = f"tls/0.0.0.0:{ROUTER_PORT}"
RUNS_IN_CONTAINER = PurePosixPath("/runs")
SCENARIO_IN_CONTAINER = PurePosixPath("/etc/cgvf/scenario.toml")
SECRETS_IN_CONTAINER = PurePosixPath("/run/secrets")
MAVLINK_KEY_SECRET = "mavlink-signing-key"
IMAGE_USER = "10001:10001"
"""The Dockerfile's non-root user; the services' user when ``cgvf compose`` runs as root."""
CFS_WEIGHT_RATIO = 1.25
"""Linux CFS: each nice level changes a task's CPU weight by this factor; a container has no
niceness of its own, so an agent's ``nice`` becomes ``cpu_shares = 1024 / 1.25**nice``."""


@dataclass(frozen=True)
class ZenohCredentials:
    """The Zenoh credentials of a compose run: files to write as secrets and the flags that use them."""

    files: dict[str, bytes] = field(default_factory=dict)
    """secret name -> file content (written 0600 under ``<stem>.d/secrets/``)."""
    secrets_of: dict[str, list[str]] = field(default_factory=dict)
    """service -> the secret names it is given."""
    argv_of: dict[str, list[str]] = field(default_factory=dict)
    """service -> flags appended to its command (``--zenoh-config /run/secrets/<name>``)."""


def zenoh_credentials(scenario: Any, services: Sequence[str], router_endpoint: str) -> ZenohCredentials:
    """Fresh Zenoh credentials of a compose run (issue 8, part 1), one compose secret per file.

    On a compose network the router is not on loopback, so besides usrpwd and the access rules
    (``swarm.zenoh_security``) every link is mutual TLS with a per-run CA; the router's
    certificate names ``router`` (the members' endpoint) and ``127.0.0.1``/``localhost`` (the
    published port, for tools of this machine with the ``observer`` files, which no service gets).
    Each service that speaks Zenoh gets exactly its own files (``files_of``) and
    ``--zenoh-config /run/secrets/<its config>``; the names inside a config are relative, so they
    resolve in ``/run/secrets/`` too.
    """
    from swarm.zenoh_security import ROUTER_USER, files_of, run_security_files, swarm_members

    members = swarm_members(scenario.swarm.id, scenario.robots.ids, scenario.swarm.vehicles == "mavlink")
    files = run_security_files(scenario.swarm.id, members, [router_endpoint], tls=True,
                               router_hosts=(ROUTER_USER, "127.0.0.1", "localhost"),
                               listen_endpoints=[ROUTER_LISTEN])  # fmt: skip
    speaking = {ROUTER_USER, *(m.name for m in members)}
    secrets_of = {name: files_of(name, tls=True) for name in services if name in speaking}
    argv_of = {
        name: ["--zenoh-config", str(SECRETS_IN_CONTAINER / own[0])] for name, own in secrets_of.items()
    }
    return ZenohCredentials(files, secrets_of, argv_of)


@dataclass(frozen=True)
class ComposeConfig:
    """Everything ``cgvf compose`` was asked for (from the CLI)."""

    scenario_path: Path
    out_file: Path
    case: str | None = None
    image: str = DEFAULT_IMAGE
    context: str | None = None
    """Build context relative to the compose file's directory; None: this source tree's root."""
    user: str | None = None
    """``UID:GID`` every service runs as; None: the user running ``cgvf compose``."""
    vehicles_at: str | None = None
    """The bridge's ``--mavlink-url`` template for real vehicles (then no simhost)."""
    start_timeout_s: float = DEFAULT_START_TIMEOUT_S


@dataclass(frozen=True)
class ComposePlan:
    """The compose document and the files written next to it."""

    document: dict[str, Any]
    scenario_toml: str
    secret_files: dict[str, bytes]
    """secret name -> content; the MAVLink key as its 32 bytes (``swarm.keyfile`` writes the file)."""


def _service_name_safe(text: str) -> str:
    """A Compose project name: lower case letters, digits, ``-`` and ``_``, not starting with a symbol."""
    name = re.sub(r"[^a-z0-9_-]+", "-", text.lower()).strip("-_")
    return name or "cgvf"


def files_dir(out_file: Path) -> Path:
    """``<stem>.d`` beside the compose file: the resolved scenario and the secrets."""
    return out_file.with_name(out_file.stem + ".d")


def run_name(scenario: Any) -> str:
    """The run directory's name under ``runs/``: the scenario's name and its case."""
    return _service_name_safe(f"{scenario.name}-{scenario.case}" if scenario.case else scenario.name)


def _in_container(specs: Sequence[ChildSpec]) -> list[ChildSpec]:
    """The launcher's children with their console scripts by name (on the image's PATH)."""
    return [ChildSpec(s.name, [Path(s.argv[0]).name, *s.argv[1:]], s.finishes, s.nice) for s in specs]


def _with_flag(argv: list[str], flag: str, value: str) -> list[str]:
    """``argv`` with ``flag value`` set (replaced when present, appended otherwise)."""
    if flag in argv:
        i = argv.index(flag)
        return [*argv[: i + 1], value, *argv[i + 2 :]]
    return [*argv, flag, value]


def build_plan(cfg: ComposeConfig, scenario: Any, scenario_toml: str) -> ComposePlan:
    """The compose document of ``scenario`` (pure: no file is written here)."""
    mavlink = scenario.swarm.vehicles == "mavlink"
    endpoint = f"tls/router:{ROUTER_PORT}"
    run_dir = RUNS_IN_CONTAINER / run_name(scenario)
    key_file = SECRETS_IN_CONTAINER / MAVLINK_KEY_SECRET if mavlink and scenario.mavlink.signing else None
    specs = plan(
        scenario, Path(SCENARIO_IN_CONTAINER), Path(run_dir), endpoint, None, scenario.run.duration_s,
        signing_key_file=Path(key_file) if key_file is not None else None,
        mavlink_base_port=scenario.mavlink.base_port if mavlink else None,
        start_timeout_s=cfg.start_timeout_s,
    )  # fmt: skip
    specs = _in_container(specs)
    if cfg.vehicles_at is not None:
        if not mavlink:
            raise ValueError('--vehicles-at: the scenario\'s swarm.vehicles must be "mavlink"')
        specs = [s for s in specs if s.name != "simhost"]
    secret_names_of: dict[str, list[str]] = {}
    secret_files: dict[str, bytes] = {}
    if key_file is not None:
        secret_files[MAVLINK_KEY_SECRET] = secrets.token_bytes(32)  # a fresh key per compose file
        secret_names_of["bridge"] = [MAVLINK_KEY_SECRET]
        if cfg.vehicles_at is None:
            secret_names_of["simhost"] = [MAVLINK_KEY_SECRET]
    names = ["router", *(s.name for s in specs), "report"]
    zenoh = zenoh_credentials(scenario, names, endpoint)
    secret_files.update(zenoh.files)
    for name, extra in zenoh.secrets_of.items():
        secret_names_of.setdefault(name, []).extend(extra)

    user = cfg.user if cfg.user is not None else IMAGE_USER
    runs_mount = {"type": "bind", "source": "./runs", "target": str(RUNS_IN_CONTAINER)}
    scenario_config = {"source": "scenario", "target": str(SCENARIO_IN_CONTAINER)}

    def service(name: str, argv: list[str], needs_runs: bool) -> dict[str, Any]:
        body: dict[str, Any] = {
            "image": cfg.image,
            "pull_policy": "never",
            "command": [*argv, *zenoh.argv_of.get(name, [])],
            "user": user,
            "stop_signal": "SIGINT",
            "cap_drop": ["ALL"],
            "security_opt": ["no-new-privileges:true"],
            "restart": "no",
        }
        if name != "router":
            body["configs"] = [dict(scenario_config)]
            body["depends_on"] = {"router": {"condition": "service_healthy"}}
        if needs_runs:
            body["volumes"] = [dict(runs_mount)]
        if name in secret_names_of:
            body["secrets"] = sorted(secret_names_of[name])
        return body

    services: dict[str, dict[str, Any]] = {}
    router = service("router", ["cgvf", "router", "--listen", ROUTER_LISTEN], needs_runs=False)
    router.update(
        build={"context": cfg.context if cfg.context is not None else ".", "dockerfile": "Dockerfile"},
        pull_policy="build",
        # Tools of this machine (cgvf view, tests) join here; loopback only: the swarm's Zenoh is
        # not offered to the network.
        ports=[f"127.0.0.1:{ROUTER_PORT}:{ROUTER_PORT}"],
        healthcheck={
            "test": ["CMD", "python", "-c",
                     f"import socket; socket.create_connection(('127.0.0.1', {ROUTER_PORT}), 1).close()"],
            "interval": "1s",
            "timeout": "2s",
            "retries": 30,
            "start_period": "10s",
            "start_interval": "200ms",
        },
    )  # fmt: skip
    services["router"] = router
    for spec in specs:
        argv = list(spec.argv)
        if spec.name == "simhost":
            argv = _with_flag(argv, "--bind", "0.0.0.0")  # its own container's interfaces only
        if spec.name == "bridge":
            argv = _with_flag(argv, "--mavlink-url", cfg.vehicles_at or "udpout:simhost:{port}")
        body = service(spec.name, argv, needs_runs=spec.name in ("recorder", "bridge"))
        if spec.nice:
            body["cpu_shares"] = round(1024 / CFS_WEIGHT_RATIO**spec.nice)
        if spec.name == "recorder":
            body["stop_grace_period"] = "30s"  # it writes what it has on SIGINT
        if spec.name == "bridge" and "simhost" in services:
            body["depends_on"]["simhost"] = {"condition": "service_started"}
        services[spec.name] = body
    report = service("report", ["cgvf", "report", str(run_dir)], needs_runs=True)
    report["depends_on"] = {"recorder": {"condition": "service_completed_successfully"}}
    del report["configs"]  # it reads the run directory's own scenario.toml
    services["report"] = report

    document: dict[str, Any] = {
        "name": _service_name_safe(f"cgvf-{run_name(scenario)}"),
        "services": services,
        "configs": {"scenario": {"file": f"./{files_dir(cfg.out_file).name}/scenario.toml"}},
    }
    if secret_files:
        document["secrets"] = {
            name: {"file": f"./{files_dir(cfg.out_file).name}/secrets/{name}"}
            for name in sorted({n for names in secret_names_of.values() for n in names})
        }
    return ComposePlan(document, scenario_toml, secret_files)


# ---------------------------------------------------------------------------------------
# YAML out: the subset a compose file needs, written the same way every time (no PyYAML here).

_PLAIN_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]*$")


def _scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a YAML double-quoted scalar
    raise TypeError(f"compose YAML: cannot write {type(value).__name__} {value!r}")


def _key(key: str) -> str:
    return key if _PLAIN_KEY.match(key) else json.dumps(key)


def _lines(value: Any, indent: int) -> list[str]:
    pad = " " * indent
    out: list[str] = []
    if isinstance(value, dict):
        for key in value:
            item = value[key]
            if isinstance(item, dict | list) and item:
                if isinstance(item, list) and all(not isinstance(v, dict | list) for v in item):
                    out.append(f"{pad}{_key(key)}: [{', '.join(_scalar(v) for v in item)}]")
                else:
                    out.append(f"{pad}{_key(key)}:")
                    out.extend(_lines(item, indent + 2))
            elif isinstance(item, dict | list):
                out.append(f"{pad}{_key(key)}: {'{}' if isinstance(item, dict) else '[]'}")
            else:
                out.append(f"{pad}{_key(key)}: {_scalar(item)}")
    elif isinstance(value, list):
        for item in value:
            if isinstance(item, dict) and item:
                inner = _lines(item, indent + 2)
                out.append(f"{pad}- {inner[0].lstrip()}")
                out.extend(inner[1:])
            else:
                out.append(f"{pad}- {_scalar(item)}")
    else:
        out.append(pad + _scalar(value))
    return out


def _ordered(document: dict[str, Any]) -> dict[str, Any]:
    """Keys sorted at every level, but services in run order (router first, report last)."""

    def sort(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: sort(value[k]) for k in sorted(value)}
        if isinstance(value, list):
            return [sort(v) for v in value]
        return value

    top = {k: sort(v) for k, v in document.items() if k != "services"}
    services = {name: sort(body) for name, body in document["services"].items()}
    return {"name": top.pop("name"), "services": services, **{k: top[k] for k in sorted(top)}}


def to_yaml(document: dict[str, Any], header: str = "") -> str:
    """The compose document as YAML text (deterministic: same document, same text)."""
    comment = "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines())
    return comment + "\n".join(_lines(_ordered(document), 0)) + "\n"


def command_line(cfg: ComposeConfig, out_name: str) -> str:
    """The ``cgvf compose`` command that writes this file (named in its header)."""
    timeout = repr(cfg.start_timeout_s) if cfg.start_timeout_s != DEFAULT_START_TIMEOUT_S else None
    image = cfg.image if cfg.image != DEFAULT_IMAGE else None
    # fmt: off
    flags = [("--case", cfg.case), ("--out", out_name), ("--image", image), ("--context", cfg.context),
             ("--user", cfg.user), ("--vehicles-at", cfg.vehicles_at), ("--start-timeout-s", timeout)]
    # fmt: on
    parts = [part for flag, value in flags if value is not None for part in (flag, value)]
    return shlex.join(["cgvf", "compose", cfg.scenario_path.as_posix(), *parts])


HEADER = """\
Generated by `cgvf compose` (lab/compose.py): do not edit, regenerate:
  {command}
That also writes {files}/ (the resolved scenario; fresh per-run credentials in
{files}/secrets/, 0600) and creates runs/. Then: docker compose up --build
One service per process; the start barrier fixes the epoch (nothing to set by hand); the report
runs when the recorder has finished. Across machines and clocks: README, "Across containers or machines"."""


def _write_private(path: Path, data: bytes) -> None:
    """A fresh 0600 file (a file of an earlier ``cgvf compose`` is replaced, never reused)."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def service_user(requested: str | None) -> str:
    """``UID:GID`` of every service: ``requested``, else whoever runs ``cgvf compose`` (the owner of
    the secrets and ``runs/``), else, for root, the image's own user (the files are given to it)."""
    if requested is not None:
        if not re.fullmatch(r"\d+:\d+", requested):
            raise ValueError(f"--user: must be UID:GID (numbers), got {requested!r}")
        if requested.split(":")[0] == "0":
            raise ValueError("--user: the services never run as root (uid 0)")
        return requested
    return IMAGE_USER if os.getuid() == 0 else f"{os.getuid()}:{os.getgid()}"


def _hand_over(paths: Sequence[Path], user: str, out: Any) -> None:
    """Make ``paths`` belong to the services' user: chown as root, else say when they cannot read them."""
    uid, gid = (int(v) for v in user.split(":"))
    if os.getuid() == 0:
        for path in paths:
            os.chown(path, uid, gid, follow_symlinks=False)
    elif uid != os.getuid():
        out(
            f"cgvf compose: the secrets and runs/ belong to uid {os.getuid()}, not to --user {user}: "
            f"the services cannot read the key or write runs/ unless you chown them"
        )


def write_compose(cfg: ComposeConfig, out: Any = print) -> ComposePlan:
    """Resolve the scenario, write the compose file and the files beside it; the plan written.

    Raises ScenarioError for a bad scenario and ValueError (naming the flag) for bad flags.
    """
    from swarm.scenario import load_scenario, scenario_to_toml, with_explicit_initial

    user = service_user(cfg.user)
    if not cfg.start_timeout_s > 0:
        raise ValueError(f"--start-timeout-s: must be > 0, got {cfg.start_timeout_s!r}")
    # the generated initial states written out, as cgvf up does: no agent draws them (numpy.random)
    scenario = with_explicit_initial(load_scenario(cfg.scenario_path, case=cfg.case))
    text_toml = scenario_to_toml(scenario)
    out_file = cfg.out_file
    context = cfg.context
    if context is None:
        # This source tree, as seen from the compose file's directory.
        root = Path(__file__).resolve().parents[1]
        context = Path(os.path.relpath(root, out_file.resolve().parent)).as_posix()
    resolved = ComposeConfig(**{**cfg.__dict__, "context": context, "user": user})
    compose_plan = build_plan(resolved, scenario, text_toml)
    files = files_dir(out_file)
    files.mkdir(parents=True, exist_ok=True)
    (files / "scenario.toml").write_text(text_toml, encoding="utf-8")
    secrets_dir = files / "secrets"
    if compose_plan.secret_files:
        secrets_dir.mkdir(mode=0o700, exist_ok=True)
        os.chmod(secrets_dir, 0o700)  # mkdir's mode is masked by the umask
        for name, data in compose_plan.secret_files.items():
            if name == MAVLINK_KEY_SECRET:
                (secrets_dir / name).unlink(missing_ok=True)
                write_signing_key_file(secrets_dir / name, data)  # the format the simhost and bridge read
            else:
                _write_private(secrets_dir / name, data)
    runs = out_file.parent / "runs"
    runs.mkdir(exist_ok=True)
    owned = [runs]
    if compose_plan.secret_files:
        owned += [secrets_dir, *(secrets_dir / name for name in sorted(compose_plan.secret_files))]
    _hand_over(owned, user, out)
    header = HEADER.format(command=command_line(cfg, out_file.name), files=files.name)
    out_file.write_text(to_yaml(compose_plan.document, header), encoding="utf-8")
    return compose_plan


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add = parser.add_argument
    add("scenario", type=Path, help="scenario TOML")
    add("--case", default=None, metavar="NAME", help=CASE_HELP)
    add("--out", type=Path, required=True, help="compose file to write")
    add_common_arguments(parser)
    add("--image", default=DEFAULT_IMAGE, help=f"image name (default {DEFAULT_IMAGE})")
    # fmt: off
    add("--context", default=None, help="build context relative to the compose file (default: this tree)")
    add("--user", default=None, metavar="UID:GID", help="every service's user (default: yours; not root)")
    add("--vehicles-at", default=None, metavar="URL",
        help="real vehicles: the bridge's --mavlink-url, e.g. udpout:drone{id}.lan:14550 (no simhost)")
    add("--start-timeout-s", type=float, default=DEFAULT_START_TIMEOUT_S, help="start barrier limit [s]")
    # fmt: on


def config_from_args(args: argparse.Namespace) -> ComposeConfig:
    return ComposeConfig(
        scenario_path=args.scenario, out_file=args.out, case=args.case, image=args.image,
        context=args.context, user=args.user, vehicles_at=args.vehicles_at,
        start_timeout_s=args.start_timeout_s,
    )  # fmt: skip


def _run_from_args(args: argparse.Namespace) -> int:
    from swarm.scenario import ScenarioError

    try:
        compose_plan = write_compose(config_from_args(args), out=lambda text: print(text, file=sys.stderr))
    except (ScenarioError, ValueError) as exc:
        print(f"cgvf compose: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_USAGE
    services = compose_plan.document["services"]
    print(
        f"cgvf compose: {len(services)} services in {args.out}, "
        f"{len(compose_plan.secret_files)} secrets in {files_dir(args.out) / 'secrets'}"
    )
    return EXIT_OK


def register(subparsers: Any) -> None:
    """Add ``cgvf compose`` to the ``cgvf`` command line (lab/cli.py's SUBCOMMANDS table)."""
    description = plain_text(__doc__.split("\n\n")[0])
    parser = subparsers.add_parser(
        "compose", help="write a Docker Compose file for a run", description=description
    )
    add_arguments(parser)
    parser.set_defaults(func=_run_from_args)


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(prog="cgvf compose", description=plain_text(__doc__.split("\n\n")[0]))
    add_arguments(parser)
    return _run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
