"""What one wake-up costs a thread here: the thread CPU time of waiting 20 ms, by the way of waiting.

Every control loop in this project sleeps until its next tick and wakes 20-50 times a second (the
agent, the floor's skeleton, the target); ``bench_scale``'s per-part line counts that wake-up in
the loop's "wake-up and rest". This bench waits ``--count`` times for ``--period`` seconds each way
a Python process can wait, in alternating rounds, and prints the thread CPU time
(``time.thread_time``) each wait cost and its wall time: what the kernel and the hypervisor bill
the thread for going to sleep and coming back, since the wait itself does no work. With
``--beside K`` every round runs twice, on the machine as it is and beside K CPU-bound processes
(started for that half of the round), so that the two stand side by side: on a virtual machine a
CPU with nothing to run halts, and coming back from the halt is billed to the thread it wakes.

Run: ``.venv/bin/python -m bench.bench_wake [--count 100] [--period 0.02] [--rounds 2] [--beside 2]``.
"""

from __future__ import annotations

import argparse
import os
import select
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence


def waits(period: float) -> dict[str, Callable[[], object]]:
    """Each way of waiting ``period`` seconds, by name."""
    epoll = select.epoll()
    poll = select.poll()
    event = threading.Event()
    lock = threading.Lock()
    lock.acquire()
    read_end, _ = os.pipe()
    return {
        "time.sleep (the agent's tick)": lambda: time.sleep(period),
        "select.select, no fd": lambda: select.select([], [], [], period),
        "select.select, a pipe": lambda: select.select([read_end], [], [], period),
        "select.poll": lambda: poll.poll(period * 1e3),
        "select.epoll": lambda: epoll.poll(period),
        "threading.Event.wait": lambda: event.wait(period),
        "threading.Lock.acquire(timeout)": lambda: lock.acquire(timeout=period),
    }


def measure(wait: Callable[[], object], count: int) -> tuple[float, float]:
    """(thread CPU [us], wall [ms]) per wait, after one wait not counted."""
    wait()
    cpu0, wall0 = time.thread_time(), time.perf_counter()
    for _ in range(count):
        wait()
    cpu1, wall1 = time.thread_time(), time.perf_counter()
    return (cpu1 - cpu0) / count * 1e6, (wall1 - wall0) / count * 1e3


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench_wake", description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100, help="waits per way and round")
    parser.add_argument("--period", type=float, default=0.02, help="each wait [s] (0.02: a 50 Hz tick)")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--beside", type=int, default=0, metavar="K",
                        help="also run each round beside K CPU-bound processes")
    args = parser.parse_args([] if argv is None else argv)
    if args.count < 1 or not args.period > 0 or args.rounds < 1 or args.beside < 0:
        parser.error("--count and --rounds must be >= 1, --period > 0 and --beside >= 0")
    ways = waits(args.period)
    print(f"bench_wake: {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; {args.count} waits of "
          f"{args.period * 1e3:g} ms each way, {args.rounds} rounds (thread CPU us / wall ms per wait)")
    rows: dict[str, list[tuple[float, float]]] = {name: [] for name in ways}
    columns = []
    for k in range(args.rounds):
        for beside in ([0, args.beside] if args.beside else [0]):
            busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(beside)]
            try:
                time.sleep(0.2 if beside else 0.0)
                for name, wait in ways.items():
                    rows[name].append(measure(wait, args.count))
            finally:
                for proc in busy:
                    proc.kill()
                    proc.wait()
            columns.append(f"round {k + 1}" + (f", beside {beside} busy" if beside else ""))
    print("| way of waiting | " + " | ".join(columns) + " |")
    print("|---|" + "---|" * len(columns))
    for name, values in rows.items():
        print(f"| {name} | " + " | ".join(f"{cpu:.1f} us / {wall:.2f} ms" for cpu, wall in values) + " |")
    print(f"(load after: {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main(sys.argv[1:])
