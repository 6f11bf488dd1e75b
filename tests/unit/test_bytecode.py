"""The launcher's bytecode (swarm.bytecode): written for stale sources even where
PYTHONDONTWRITEBYTECODE is set, skipped without error where the package cannot be written."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest


def _package(root: Path) -> Path:
    package = root / "cgvf"
    package.mkdir()
    (package / "__init__.py").write_text("VALUE = 1\n")
    (package / "law.py").write_text("def f():\n    return 2\n")
    return package


def _ensure(root: Path) -> subprocess.CompletedProcess[str]:
    code = (
        "from pathlib import Path; from swarm.bytecode import ensure_bytecode; "
        f"print(ensure_bytecode(Path({str(root)!r})))"
    )
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    env.pop("PYTHONPYCACHEPREFIX", None)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)


def test_stale_sources_are_compiled_despite_dont_write_bytecode(tmp_path: Path) -> None:
    package = _package(tmp_path)
    done = _ensure(tmp_path)
    assert done.returncode == 0 and done.stdout.strip() == "True", done.stdout + done.stderr
    cached = sorted(p.name.split(".")[0] for p in (package / "__pycache__").glob("*.pyc"))
    assert cached == ["__init__", "law"]
    # an edited source is compiled again; the others are left as they are
    before = {p.name: p.stat().st_mtime_ns for p in (package / "__pycache__").glob("*.pyc")}
    (package / "law.py").write_text("def f():\n    return 3\n")
    os.utime(package / "law.py", ns=(before[next(iter(before))] + 10**9,) * 2)
    assert _ensure(tmp_path).stdout.strip() == "True"
    after = {p.name: p.stat().st_mtime_ns for p in (package / "__pycache__").glob("*.pyc")}
    changed = sorted(name.split(".")[0] for name in after if after[name] != before[name])
    assert changed == ["law"]


def test_a_package_this_user_cannot_write_is_skipped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from swarm import bytecode

    package = _package(tmp_path)
    monkeypatch.setattr(bytecode.os, "access", lambda path, mode: False)  # root may write anywhere
    assert bytecode.ensure_bytecode(tmp_path) is False
    assert not (package / "__pycache__").exists()
