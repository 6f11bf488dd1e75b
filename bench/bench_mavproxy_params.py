"""How long MAVProxy's parameter download takes against one simhost vehicle.

Starts ``cgvf-simhost`` (one vehicle, ephemeral port) and ``mavproxy.py`` with the param module,
then times from MAVProxy's "online system" line until it prints "Received N parameters" (its
automatic download, which tries MAVLink FTP first and falls back to PARAM_REQUEST_LIST), and a
second time for an explicit ``param fetch``. Prints both times and the count MAVProxy reports.

    .venv/bin/python bench/bench_mavproxy_params.py [--profile ardupilot|px4] [--timeout-s 120]
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

BIN = Path(sys.executable).parent


def _spawn(args: list[str], cwd: str, lines: list[tuple[float, str]]) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        bufsize=1, start_new_session=True, cwd=cwd,
    )  # fmt: skip

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append((time.monotonic(), line))

    threading.Thread(target=read, daemon=True).start()
    return proc


def _wait(lines: list[tuple[float, str]], pattern: str, after: float, timeout_s: float) -> tuple[float, str]:
    regex = re.compile(pattern)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for stamp, line in list(lines):
            if stamp >= after and regex.search(line):
                return stamp, line
        time.sleep(0.02)
    raise TimeoutError(f"{pattern!r} not seen within {timeout_s} s")


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--profile", default="ardupilot", choices=["ardupilot", "px4"])
    parser.add_argument("--timeout-s", type=float, default=120.0)
    args = parser.parse_args()
    sim_lines: list[tuple[float, str]] = []
    mp_lines: list[tuple[float, str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        sim = _spawn(
            [str(BIN / "cgvf-simhost"), "--ids", "0", "--base-port", "0", "--profile", args.profile],
            tmp, sim_lines,
        )  # fmt: skip
        try:
            _, ready = _wait(sim_lines, r"simhost ready", 0.0, 30.0)
            port = re.search(r"udp/127\.0\.0\.1:(\d+)", ready).group(1)  # type: ignore[union-attr]
            mp = _spawn(
                [str(BIN / "mavproxy.py"), f"--master=udpout:127.0.0.1:{port}", "--default-modules=param,ftp",
                 "--logfile", str(Path(tmp) / "mav.tlog")],
                tmp, mp_lines,
            )  # fmt: skip
            try:
                t_online, _ = _wait(mp_lines, r"online system 1", 0.0, 30.0)
                t_done, line = _wait(mp_lines, r"Received \d+ parameters", t_online, args.timeout_s)
                print(f"automatic download: {t_done - t_online:.2f} s after 'online' ({line.strip()})")
                assert mp.stdin is not None
                t_cmd = time.monotonic()
                mp.stdin.write("param fetch\n")
                mp.stdin.flush()
                t_done, line = _wait(mp_lines, r"Received \d+ parameters", t_cmd, args.timeout_s)
                print(f"param fetch: {t_done - t_cmd:.2f} s ({line.strip()})")
            finally:
                _stop(mp)
        finally:
            _stop(sim)
    return 0


if __name__ == "__main__":
    sys.exit(main())
