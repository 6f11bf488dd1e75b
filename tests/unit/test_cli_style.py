"""One command-line style for every entry point (swarm.cli_common; issue 12, part 5).

Walks every parser (``cgvf`` and each of its subcommands, and each process's own console script)
and holds the rules: help on every flag, no RST markup in help, a time in seconds ends in ``-s``,
a rate ends in ``-rate-hz``, ``--version`` and ``--log-level`` everywhere, Zenoh's short forms on
every process that opens a session, and old spellings accepted but hidden.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from lab import cli as cgvf_cli
from swarm.cli_common import OneLineParser, add_flag, package_version

ROOT = Path(__file__).resolve().parents[2]

SUBCOMMANDS = ["sim", "report", *cgvf_cli.SUBCOMMANDS]


def _cgvf_subparser(name: str) -> argparse.ArgumentParser:
    parser = cgvf_cli.build_parser(name if name in cgvf_cli.SUBCOMMANDS else None)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def _standalone() -> dict[str, argparse.ArgumentParser]:
    from agent.cli import build_parser as agent
    from bridge.cli import build_parser as bridge
    from recorder.cli import build_parser as recorder
    from simhost.cli import build_parser as simhost
    from target.cli import build_parser as target

    view = OneLineParser(prog="cgvf-view")
    from lab.view import add_arguments

    add_arguments(view)
    return {"cgvf-agent": agent(), "cgvf-target": target(), "cgvf-recorder": recorder(),
            "cgvf-bridge": bridge(), "cgvf-simhost": simhost(), "cgvf-view": view}


def _all_parsers() -> Iterator[tuple[str, argparse.ArgumentParser]]:
    yield "cgvf", cgvf_cli.build_parser()
    for name in SUBCOMMANDS:
        yield f"cgvf {name}", _cgvf_subparser(name)
    yield from _standalone().items()


PARSERS = dict(_all_parsers())
SECONDS_EXEMPT = {"--epoch", "--follow", "--prearm-delay-for", "--agent-clock-offset"}
"""Flags whose value is not one time in seconds: a Unix time, a period of a mode, ID=SECONDS pairs."""


def _visible(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions
            if a.help is not argparse.SUPPRESS and not isinstance(a, argparse._SubParsersAction)]


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_every_flag_has_plain_help(name: str) -> None:
    for action in _visible(PARSERS[name]):
        label = "/".join(action.option_strings) or action.dest
        assert action.help, f"{name}: {label} has no help text"
        assert "`" not in action.help, f"{name}: {label}: RST markup in help: {action.help!r}"
    assert "`" not in (PARSERS[name].description or "")


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_times_end_in_s_and_rates_in_rate_hz(name: str) -> None:
    for action in _visible(PARSERS[name]):
        long_flags = [o for o in action.option_strings if o.startswith("--")]
        if not long_flags or long_flags[0] in SECONDS_EXEMPT:
            continue
        flag, text = long_flags[-1], action.help or ""
        if re.search(r"\[s\]", text):
            assert flag.endswith("-s"), f"{name}: {flag} takes seconds but does not end in -s"
        if "[Hz]" in text:
            assert flag.endswith("-rate-hz"), f"{name}: {flag} is a rate but does not end in -rate-hz"


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_version_and_log_level_everywhere(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    parser = PARSERS[name]
    flags = {o for a in parser._actions for o in a.option_strings}
    assert "--version" in flags
    if name != "cgvf":  # the top level only dispatches
        assert "--log-level" in flags
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip().endswith(package_version())


ZENOH_PROCESSES = {
    "cgvf-agent": ["--scenario", "s.toml", "--id", "0"],
    "cgvf-target": ["--scenario", "s.toml"],
    "cgvf-recorder": ["--scenario", "s.toml", "--out", "o"],
    "cgvf-bridge": [],
    "cgvf router": [],
}
"""Every process that opens a Zenoh session, with the arguments it requires."""


@pytest.mark.parametrize("name", sorted(ZENOH_PROCESSES))
def test_zenoh_short_forms(name: str) -> None:
    parser, required = PARSERS[name], ZENOH_PROCESSES[name]
    flags = {o for a in parser._actions for o in a.option_strings}
    assert {"-e", "--connect", "-l", "--listen", "-c", "--config", "--zenoh-config"} <= flags
    args = parser.parse_args([*required, "-e", "tcp/127.0.0.1:1", "-l", "tcp/127.0.0.1:2", "-c", "f.json5"])
    assert args.connect == ["tcp/127.0.0.1:1"]
    assert (args.listen, args.zenoh_config) == (["tcp/127.0.0.1:2"], "f.json5")
    old = parser.parse_args([*required, "--zenoh-config", "g.json5"])
    assert old.zenoh_config == "g.json5"
    assert "--zenoh-config" not in parser.format_help()


def test_old_spellings_still_parse_and_are_hidden() -> None:
    from agent.cli import build_parser

    parser = build_parser()
    base = ["--scenario", "s.toml", "--id", "0"]
    old = parser.parse_args([*base, "--duration", "5", "--control-rate", "20", "--neighbour-timeout", "0.3",
                             "--start-timeout", "9", "--zenoh-mode", "peer"])
    new = parser.parse_args([*base, "--duration-s", "5", "--control-rate-hz", "20",
                             "--neighbour-timeout-s", "0.3", "--start-timeout-s", "9", "-m", "peer"])
    assert vars(old) == vars(new)
    text = parser.format_help()
    hidden = ("--duration ", "--control-rate ", "--neighbour-timeout ", "--start-timeout ", "--zenoh-mode")
    for spelling in hidden:
        assert spelling not in text


def test_an_alias_keeps_the_flag_default_when_neither_is_given() -> None:
    parser = argparse.ArgumentParser()
    add_flag(parser, "--linger-s", aliases=("--linger",), type=float, default=1.0, help="x")
    assert parser.parse_args([]).linger_s == 1.0
    assert parser.parse_args(["--linger", "2"]).linger_s == 2.0


def test_a_usage_error_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        PARSERS["cgvf-target"].parse_args(["--scenario", "s.toml", "--rate-hz", "fast"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--rate-hz" in err and "usage" not in err


def test_the_launcher_starts_its_children_with_the_new_names() -> None:
    from lab.launcher import plan
    from swarm.scenario import load_scenario

    path = ROOT / "scenarios/paper-torus-mavlink.toml"
    old = {"--duration", "--start-timeout", "--rate", "--linger", "--control-rate", "--publish-rate",
           "--neighbour-timeout", "--zenoh-mode"}
    for epoch in (None, 0.0):
        for spec in plan(load_scenario(path), path, Path("/tmp/out"), "tcp/127.0.0.1:1", epoch, 10.0):
            assert not old & set(spec.argv), f"{spec.name}: {spec.argv}"
            if spec.name == "target":
                assert "--duration-s" in spec.argv


@pytest.mark.parametrize("flag", ["--epoch", "--start-timeout-s", "--case", "--swarm", "--log-level"])
def test_a_shared_flag_means_the_same_everywhere(flag: str) -> None:
    # cgvf up's and cgvf compose's --start-timeout-s is the launcher's own (its children get a
    # margin more); cgvf router's --swarm names the swarm to write security files for, with no
    # scenario to default to
    differs = {"cgvf up", "cgvf compose", "cgvf router"}
    seen = {
        name: (action.help, action.default, action.type)
        for name, parser in PARSERS.items()
        for action in parser._actions
        if flag in action.option_strings and name not in differs
    }
    assert len(seen) >= 2, seen
    assert len(set(seen.values())) == 1, seen
