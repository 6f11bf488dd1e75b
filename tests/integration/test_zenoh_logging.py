"""Zenoh's own log reaches a process's output when RUST_LOG asks for it, and only then.

zenoh-python prints nothing of the Rust library's unless the process asks
(``swarm.zenoh_session.init_zenoh_logging``, called by every process before its first session).
A real ``cgvf router`` run with ``RUST_LOG=info`` must print Zenoh's info lines (the endpoint it
can be reached at) with no colour escapes in a file, ``RUST_LOG=error`` none of them, and without
``RUST_LOG`` its stdout must stay its own (``router ready`` first, which scripts wait for).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import stop_process_group

from swarm.zenoh_session import free_tcp_port, tcp_endpoint

REPO = Path(__file__).resolve().parents[2]


def _router_output(tmp_path: Path, rust_log: str | None) -> str:
    """What a ``cgvf router`` printed (stdout and stderr, one file) from its start to its stop."""
    env = {k: v for k, v in os.environ.items() if k not in ("RUST_LOG", "NO_COLOR")}
    if rust_log is not None:
        env["RUST_LOG"] = rust_log
    path = tmp_path / f"router-{rust_log}.log"
    with path.open("w") as out:
        router = subprocess.Popen(
            [sys.executable, "-m", "lab.router", "--listen", tcp_endpoint(free_tcp_port())],
            cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 20.0
            while "router ready" not in path.read_text() and time.monotonic() < deadline:
                assert router.poll() is None, path.read_text()
                time.sleep(0.05)
            assert "router ready" in path.read_text(), path.read_text()
        finally:
            stop_process_group(router)
    return path.read_text()


@pytest.mark.parametrize("rust_log", [None, "error", "info"])
def test_zenoh_log_is_printed_at_rust_logs_level(tmp_path: Path, rust_log: str | None) -> None:
    text = _router_output(tmp_path, rust_log)
    zenoh_lines = [line for line in text.splitlines() if " zenoh" in line and ("INFO" in line or "WARN" in line)]
    if rust_log == "info":
        assert any("can be reached at" in line for line in zenoh_lines), text
        assert "\x1b[" not in text, "colour escapes in a file"
    else:
        assert not zenoh_lines, text
    if rust_log is None:
        # the router's own lines only: its notice on stderr, then "router ready" on stdout
        assert all(line.startswith(("cgvf router:", "router ready")) for line in text.splitlines()), text
