"""The flags every entry point shares, one ``add_*_arguments`` / ``*_from_args`` pair per concern.

zenoh-python's ``examples/common/common.py`` is the model: each process's ``cli.py`` calls these
instead of copying flags, so the same thing has the same name, default and help everywhere:

- :func:`add_common_arguments`: ``--version`` and ``--log-level`` (:func:`setup_logging`);
- :func:`add_scenario_arguments`: ``--scenario`` (or a positional SCENARIO for the commands a
  user types: ``cgvf sim``, ``cgvf up``, ``cgvf sweep``), ``--case`` and ``--swarm``;
- :func:`add_epoch_arguments`: ``--epoch`` and ``--start-timeout-s``, the start barrier's pair;
- the Zenoh pair lives beside the session it configures: ``swarm.zenoh_session.add_zenoh_arguments``
  / ``zenoh_config_from_args``.

Names follow one rule: a rate ends in ``-rate-hz``, a time in ``-s``. An older spelling stays
accepted as a hidden alias (:func:`add_flag`), so scripts and saved command lines keep working.
:class:`OneLineParser` reports a usage error in one line with exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any, NoReturn

DISTRIBUTION = "cgvf-swarm"
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
DEFAULT_START_TIMEOUT_S = 300.0
"""How long a process waits at the start barrier for the epoch before it gives up [s]."""

EPOCH_HELP = (
    "Unix time (time.time()) of swarm time 0 [s]; skips the start barrier "
    "(default: the target fixes the epoch when the barrier is met and announces it)"
)
CASE_HELP = "[cases.NAME] variant of the scenario (default: the file's case key, else its first case)"
SWARM_HELP = "swarm id (default: the scenario's swarm.id)"


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line naming the argument, with exit status 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def plain_text(docstring: str | None) -> str:
    """A module docstring's text for ``--help``: RST's double backticks dropped, lines joined."""
    return " ".join((docstring or "").replace("``", "").split())


def package_version() -> str:
    """The installed version of the cgvf-swarm distribution ("unknown" when it is not installed)."""
    # imported here: importlib.metadata (and the email package under it) costs every process a
    # few MiB of memory and tens of ms of start-up, for a flag that is almost never given
    from importlib import metadata

    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return "unknown"


def add_flag(
    container: Any, *names: str, aliases: tuple[str, ...] = (), **kwargs: Any
) -> argparse.Action:
    """``container.add_argument(*names, **kwargs)``, plus ``aliases`` as hidden older spellings.

    An alias stores into the same destination and is left out of ``--help``; it has no default
    of its own, so the flag's default is the one that applies when neither is given.
    """
    action: argparse.Action = container.add_argument(*names, **kwargs)
    if aliases:
        if kwargs.get("required"):
            raise ValueError(f"{names[0]}: a required flag cannot have aliases")
        alias_kwargs = {k: v for k, v in kwargs.items() if k not in ("help", "default", "metavar", "dest")}
        container.add_argument(
            *aliases, dest=action.dest, help=argparse.SUPPRESS, default=argparse.SUPPRESS, **alias_kwargs
        )
    return action


def add_version_argument(parser: argparse.ArgumentParser) -> None:
    """``--version``: print the program name and the package version, then exit 0."""
    parser.add_argument(
        "--version", action=_VersionAction, help="print the version of cgvf-swarm and exit",
    )  # fmt: skip


class _VersionAction(argparse.Action):
    """argparse's "version" action, looking the version up only when the flag is given."""

    def __init__(
        self, option_strings: list[str], dest: str = argparse.SUPPRESS, help: str | None = None
    ) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser: argparse.ArgumentParser, *_: Any) -> NoReturn:
        print(f"{parser.prog} {package_version()}")  # stdout, as argparse's own version action
        parser.exit()


def _log_level(text: str) -> str:
    level = text.upper()
    if level not in LOG_LEVELS:
        raise argparse.ArgumentTypeError(f"must be one of {', '.join(LOG_LEVELS)}, got {text!r}")
    return level


def add_logging_arguments(parser: argparse.ArgumentParser, default: str = "INFO") -> None:
    """``--log-level``: the threshold of the process's log on stderr."""
    parser.add_argument(
        "--log-level", type=_log_level, default=default, metavar="LEVEL",
        help=f"log threshold on stderr: {', '.join(LOG_LEVELS)} (default {default})",
    )  # fmt: skip


def setup_logging(args: argparse.Namespace, name: str) -> None:
    """Configure the root logger from ``--log-level``; ``name`` tags every line (``agent-%(process)d``)."""
    logging.basicConfig(
        level=getattr(args, "log_level", "INFO"), format=f"%(asctime)s {name} %(levelname)s %(message)s"
    )


def add_common_arguments(parser: argparse.ArgumentParser, log_level: str = "INFO") -> None:
    """``--version`` and ``--log-level``, which every entry point has."""
    add_version_argument(parser)
    add_logging_arguments(parser, log_level)


def add_scenario_arguments(
    parser: argparse.ArgumentParser,
    *,
    positional: bool = False,
    required: bool = True,
    swarm: bool = True,
    scenario_help: str = "scenario TOML (docs/SCENARIO.md)",
) -> None:
    """The scenario, its case and (``swarm``) the swarm id.

    Parameters
    ----------
    positional : bool
        A positional SCENARIO (the commands a user types) instead of ``--scenario FILE`` (the
        processes the launcher starts, whose argv name every value).
    required : bool
        Whether the scenario must be given.
    """
    if positional:
        parser.add_argument("scenario", type=_path, nargs=None if required else "?", help=scenario_help)
    else:
        parser.add_argument("--scenario", type=_path, required=required, metavar="FILE", help=scenario_help)
    parser.add_argument("--case", default=None, metavar="NAME", help=CASE_HELP)
    if swarm:
        parser.add_argument("--swarm", default=None, metavar="ID", help=SWARM_HELP)


def _path(text: str) -> Any:
    from pathlib import Path

    return Path(text)


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds > 0, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number of seconds > 0, got {text!r}")
    return value


def add_epoch_arguments(parser: argparse.ArgumentParser) -> None:
    """``--epoch`` and ``--start-timeout-s``: when swarm time 0 is, or how long to wait to learn it."""
    parser.add_argument("--epoch", type=float, default=None, metavar="UNIX_S", help=EPOCH_HELP)
    add_flag(
        parser, "--start-timeout-s", aliases=("--start-timeout",), type=_positive_seconds,
        default=DEFAULT_START_TIMEOUT_S, metavar="S",
        help=f"give up when the start barrier is not met within this long [s] "
        f"(default {DEFAULT_START_TIMEOUT_S:g})",
    )  # fmt: skip
