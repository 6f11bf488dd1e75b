"""The signing key by a 0600 file: the reader's refusals, and the simhost's and bridge's flags."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from bridge import cli as bridge_cli
from simhost import cli as simhost_cli
from swarm.keyfile import read_signing_key_file, write_signing_key_file


def test_written_file_is_0600_and_reads_back(tmp_path: Path) -> None:
    key = os.urandom(32)
    path = write_signing_key_file(tmp_path / "k", key)
    assert path.stat().st_mode & 0o777 == 0o600
    assert read_signing_key_file(path) == key
    with pytest.raises(FileExistsError):
        write_signing_key_file(path, key)  # never into a file that already exists


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644, 0o660, 0o610])
def test_a_group_or_world_accessible_file_is_refused_in_one_line(tmp_path: Path, mode: int) -> None:
    path = write_signing_key_file(tmp_path / "k", os.urandom(32))
    path.chmod(mode)
    expected = rf"^--signing-key-file: .* has mode {mode:04o}; .*chmod 600"
    with pytest.raises(ValueError, match=expected) as info:
        read_signing_key_file(path)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("content", "why"), [("zz" * 32, "hex digits"), ("ab" * 31, "got 62"), ("", "got 0")]
)
def test_malformed_contents_are_refused(tmp_path: Path, content: str, why: str) -> None:
    path = tmp_path / "k"
    path.write_text(content)
    path.chmod(0o600)
    with pytest.raises(ValueError, match=why):
        read_signing_key_file(path)


def test_a_symlink_or_a_missing_file_is_refused(tmp_path: Path) -> None:
    target = write_signing_key_file(tmp_path / "k", os.urandom(32))
    (tmp_path / "link").symlink_to(target)
    with pytest.raises(ValueError, match="--signing-key-file: cannot open"):
        read_signing_key_file(tmp_path / "link")
    with pytest.raises(ValueError, match="--signing-key-file: cannot open"):
        read_signing_key_file(tmp_path / "absent")


@pytest.mark.parametrize("cli", [simhost_cli, bridge_cli], ids=["simhost", "bridge"])
def test_the_processes_take_the_file_and_no_longer_take_a_key_on_the_command_line(
    cli: object, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key = os.urandom(32)
    path = write_signing_key_file(tmp_path / "k", key)
    parser = cli.build_parser()  # type: ignore[attr-defined]
    args = parser.parse_args(["--signing-key-file", str(path)])
    cfg = cli.config_from_args(args)  # type: ignore[attr-defined]
    keys = [cfg.signing_key] if cli is simhost_cli else [link.signing_key for link in cfg.links]
    assert keys and all(k == key for k in keys)
    path.chmod(0o644)
    assert cli.run_from_args(args) == 2  # type: ignore[attr-defined]
    err = capsys.readouterr().err.strip()
    assert "--signing-key-file" in err and "mode 0644" in err and len(err.splitlines()) == 1
    with pytest.raises(SystemExit):
        parser.parse_args(["--signing-key-hex", key.hex()])
