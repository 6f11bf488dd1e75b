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


SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "paper-torus.toml"


def test_an_out_directory_holding_a_run_is_refused_and_kept(tmp_path: Path) -> None:
    """A second `cgvf up` into the same --out would resume the recorder's segment log and mix
    two runs into one trajectory: it is refused, one line naming --overwrite, and nothing is
    touched."""
    run = tmp_path / "run"
    (run / "segments").mkdir(parents=True)
    (run / "segments" / "record.seg").write_bytes(b"old run")
    (run / "metrics.json").write_text("{}")
    out: list[str] = []
    err: list[str] = []
    assert up(UpConfig(SCENARIO, run), out=out.append, err=err.append) == EXIT_USAGE
    assert out == [] and len(err) == 1 and "--overwrite" in err[0] and "already holds a run" in err[0]
    assert (run / "segments" / "record.seg").read_bytes() == b"old run"
    assert (run / "metrics.json").read_text() == "{}"


def test_overwrite_removes_the_previous_run_and_only_it(tmp_path: Path) -> None:
    from lab.launcher import clear_previous_run, previous_run_entries

    run = tmp_path / "run"
    (run / "segments").mkdir(parents=True)
    (run / "segments" / "record.seg").write_bytes(b"old run")
    (run / "logs").mkdir()
    (run / "trajectory.npz").write_bytes(b"x")
    (run / "notes.txt").write_text("mine")
    assert previous_run_entries(run) == ["trajectory.npz", "segments", "logs"]
    clear_previous_run(run)
    assert previous_run_entries(run) == []
    assert sorted(p.name for p in run.iterdir()) == ["notes.txt"]


def test_an_empty_or_foreign_out_directory_is_accepted(tmp_path: Path) -> None:
    from lab.launcher import previous_run_entries

    (tmp_path / "notes.txt").write_text("mine")
    assert previous_run_entries(tmp_path) == []
