"""Every entry point, given bad input, says so in one line on stderr and exits 2 (issue 12, part 5).

An unknown flag, a bad number, a missing file, and for the simhost a UDP port that another socket
holds. No traceback, ever; ``--version`` prints the package version and ``--help`` succeeds.

Real processes through the venv's console scripts wherever the error comes after parsing (a
missing file, a port in use, a bad value checked by the program), so every console script is
started for real; a rejection by the argument parser itself (argparse's ``error()`` exits with
``SystemExit(2)`` before anything else runs) is checked by calling the same console-script
function in this process, with its file descriptors captured: a process start per case (an
interpreter and the package's imports) would prove nothing more about the parser.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator
from importlib import metadata
from pathlib import Path

import pytest

from swarm.cli_common import package_version

pytestmark = pytest.mark.untimed  # every case is a parse or an early exit: nothing here is timed

# the real process starts (each case after parsing, --version/--help of every script) run with the
# long system tests; the parser's own rejections run in this process, in the fast ring
slow = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SCENARIO = "scenarios/paper-torus.toml"
NOTHERE = "no/such/file.toml"

PROCESS_REQUIRED = {
    "cgvf-agent": ["--scenario", SCENARIO, "--id", "0"],
    "cgvf-target": ["--scenario", SCENARIO],
    "cgvf-recorder": ["--scenario", SCENARIO, "--out", "{tmp}/rec"],
    "cgvf-bridge": ["--scenario", SCENARIO],
    "cgvf-simhost": ["--scenario", SCENARIO],
}
"""Each process's console script with what it requires, given a valid scenario."""

SUBCOMMAND_REQUIRED = {
    "sim": [SCENARIO, "--out", "{tmp}/sim"],
    "up": [SCENARIO, "--out", "{tmp}/up"],
    "sweep": [SCENARIO, "--out", "{tmp}/sweep", "--engine", "sim"],
    "report": ["{tmp}"],
    "router": [],
    "inspect": ["{tmp}"],
    "view": ["{tmp}"],
    **{name.removeprefix("cgvf-"): argv for name, argv in PROCESS_REQUIRED.items()},
}


def _cases() -> Iterator[tuple[str, list[str]]]:
    for script, required in PROCESS_REQUIRED.items():
        yield f"{script} unknown flag", [script, *required, "--no-such-flag"]
        yield f"{script} bad number", [script, *required, "--log-level", "LOUD"]
        missing = [NOTHERE if arg == SCENARIO else arg for arg in required]
        yield f"{script} missing scenario", [script, *missing]
    yield "cgvf-agent bad duration", ["cgvf-agent", *PROCESS_REQUIRED["cgvf-agent"], "--duration-s", "soon"]
    yield "cgvf-target bad rate", ["cgvf-target", *PROCESS_REQUIRED["cgvf-target"], "--rate-hz", "fast"]
    yield "cgvf-bridge bad origin", ["cgvf-bridge", "--no-zenoh", "--origin-enu-m", "1,2"]
    yield "cgvf-bridge missing key file", ["cgvf-bridge", "--no-zenoh", "--signing-key-file", NOTHERE]
    yield "cgvf-simhost bad port", ["cgvf-simhost", "--base-port", "many"]
    yield "cgvf-view unknown flag", ["cgvf-view", "{tmp}", "--no-such-flag"]
    yield "cgvf-view missing run", ["cgvf-view", "{tmp}/nothere"]
    yield "cgvf unknown command", ["cgvf", "nosuch"]
    yield "cgvf unknown flag", ["cgvf", "--no-such-flag", "sim"]
    for name, required in SUBCOMMAND_REQUIRED.items():
        yield f"cgvf {name} unknown flag", ["cgvf", name, *required, "--no-such-flag"]
    yield "cgvf sim bad number", ["cgvf", "sim", *SUBCOMMAND_REQUIRED["sim"], "--duration-s", "-3"]
    yield "cgvf sim missing scenario", ["cgvf", "sim", NOTHERE, "--out", "{tmp}/sim"]
    yield "cgvf sim unwritable out", ["cgvf", "sim", SCENARIO, "--out", "/proc/no/run"]
    yield "cgvf sweep bad number", ["cgvf", "sweep", *SUBCOMMAND_REQUIRED["sweep"], "--seeds", "some"]
    yield "cgvf sweep missing scenario", ["cgvf", "sweep", NOTHERE, "--out", "{tmp}/sweep"]
    yield "cgvf up bad number", ["cgvf", "up", *SUBCOMMAND_REQUIRED["up"], "--link-delay-s", "x"]
    yield "cgvf report missing run", ["cgvf", "report", "{tmp}/nothere"]
    yield "cgvf router bad endpoint", ["cgvf", "router", "-l", "nowhere"]
    yield "cgvf inspect missing run", ["cgvf", "inspect", "{tmp}/nothere"]
    yield "cgvf inspect no tlogs", ["cgvf", "inspect", "{tmp}"]
    yield "cgvf view missing run", ["cgvf", "view", "{tmp}/nothere"]
    yield "cgvf agent missing scenario", ["cgvf", "agent", "--scenario", NOTHERE, "--id", "0"]


CASES = dict(_cases())

PARSER_CASES = {
    name for name in CASES
    if any(kind in name for kind in ("unknown flag", "unknown command", "bad number", "bad duration",
                                     "bad rate", "bad port"))
}  # fmt: skip
"""Cases the argument parser rejects (checked in process: it must exit with SystemExit(2));
the others get past parsing and run as real processes."""


def _run(argv: list[str], tmp_path: Path, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    command = [str(BIN / argv[0]), *(arg.replace("{tmp}", str(tmp_path)) for arg in argv[1:])]
    return subprocess.run(
        command, capture_output=True, text=True, timeout=timeout, cwd=REPO,
        env={**os.environ, "MPLBACKEND": "Agg"}, start_new_session=True,
    )  # fmt: skip


def _console_script(name: str) -> Callable[[list[str]], int]:
    """The function the venv's console script ``name`` calls (its [project.scripts] entry)."""
    (entry,) = metadata.entry_points(group="console_scripts", name=name)
    main: Callable[[list[str]], int] = entry.load()
    return main


Parse = Callable[[list[str]], subprocess.CompletedProcess[str]]


@pytest.fixture
def parse(tmp_path: Path, capfd: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> Parse:
    """``argv`` through its console script's function in this process, for what ends in argparse
    (``SystemExit``, asserted: an argv that gets past parsing belongs in a real process);
    stdout/stderr captured at the file descriptors, as a process's would be."""
    monkeypatch.chdir(REPO)
    monkeypatch.setenv("MPLBACKEND", "Agg")

    def call(argv: list[str]) -> subprocess.CompletedProcess[str]:
        main = _console_script(argv[0])
        capfd.readouterr()
        with pytest.raises(SystemExit) as exited:
            main([arg.replace("{tmp}", str(tmp_path)) for arg in argv[1:]])
        out, err = capfd.readouterr()
        code = exited.value.code
        return subprocess.CompletedProcess(argv, code if isinstance(code, int) else 1, out, err)

    return call


def _assert_one_line_exit_2(result: subprocess.CompletedProcess[str], stream: str = "stderr") -> None:
    text = getattr(result, stream)
    assert "Traceback" not in result.stderr + result.stdout, result.stderr
    assert result.returncode == 2, (result.returncode, result.stderr)
    lines = text.splitlines()
    assert len(lines) == 1 and lines[0].strip(), f"{stream} is not one line: {text!r}"


@pytest.mark.parametrize(
    "case", [c if c in PARSER_CASES else pytest.param(c, marks=slow) for c in sorted(CASES)]
)
def test_bad_input_is_one_line_and_exit_2(case: str, tmp_path: Path, parse: Parse) -> None:
    argv = CASES[case]
    _assert_one_line_exit_2(parse(argv) if case in PARSER_CASES else _run(argv, tmp_path))


@slow
def test_cgvf_up_names_a_missing_scenario_in_one_line(tmp_path: Path) -> None:
    # The launcher reports its own errors on stdout, in the order of its progress (lab.launcher.up).
    result = _run(["cgvf", "up", NOTHERE, "--out", "{tmp}/up"], tmp_path)
    _assert_one_line_exit_2(result, "stdout" if not result.stderr else "stderr")
    assert NOTHERE in result.stdout + result.stderr


@slow
@pytest.mark.parametrize("argv", [["cgvf-simhost", "--ids", "0"], ["cgvf", "simhost", "--ids", "0"]])
def test_the_simhost_on_a_port_in_use_is_one_line_and_exit_2(argv: list[str], tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", 0))
        port = holder.getsockname()[1]
        result = _run([*argv, "--bind", "127.0.0.1", "--base-port", str(port)], tmp_path, timeout=60)
    _assert_one_line_exit_2(result)
    assert str(port) in result.stderr and "--base-port" in result.stderr


ENTRY_POINTS = [["cgvf"], *(["cgvf", name] for name in SUBCOMMAND_REQUIRED), *([s] for s in PROCESS_REQUIRED),
                ["cgvf-view"]]


SCRIPTS = [argv for argv in ENTRY_POINTS if len(argv) == 1]
"""Each console script once: its ``--version`` and ``--help`` as a real process."""


@pytest.mark.parametrize(
    "argv", [argv if argv not in SCRIPTS else pytest.param(argv, marks=slow) for argv in ENTRY_POINTS],
    ids=" ".join,
)  # fmt: skip
def test_version_and_help(argv: list[str], tmp_path: Path, parse: Parse) -> None:
    run = (lambda args: _run(args, tmp_path)) if argv in SCRIPTS else parse
    version = run([*argv, "--version"])
    assert version.returncode == 0, version.stderr
    assert version.stdout.strip() == f"{' '.join(argv)} {package_version()}"
    helped = run([*argv, "--help"])
    assert helped.returncode == 0 and "Traceback" not in helped.stderr, helped.stderr
    assert "--version" in helped.stdout and "`" not in helped.stdout
