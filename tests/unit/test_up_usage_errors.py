"""`cgvf up`'s usage errors (exit 2) go to stderr, one line, and nothing to stdout: a script that
reads the report from stdout must not take an error for it."""

from __future__ import annotations

from pathlib import Path

from lab.launcher import EXIT_USAGE, UpConfig, up


def test_a_missing_scenario_is_one_line_on_the_error_stream(tmp_path: Path) -> None:
    out: list[str] = []
    err: list[str] = []
    code = up(UpConfig(tmp_path / "nope.toml", tmp_path / "run"), out=out.append, err=err.append)
    assert code == EXIT_USAGE
    assert out == []
    assert len(err) == 1 and err[0].startswith("cgvf up: ") and "no such scenario file" in err[0]
    assert "\n" not in err[0]


def test_a_bad_scenario_field_names_it_on_the_error_stream(tmp_path: Path) -> None:
    scenario = tmp_path / "bad.toml"
    scenario.write_text('name = "bad"\n[law]\nk = -1.0\n')
    out: list[str] = []
    err: list[str] = []
    assert up(UpConfig(scenario, tmp_path / "run"), out=out.append, err=err.append) == EXIT_USAGE
    assert out == [] and len(err) == 1 and "law.k" in err[0]
