"""The recorder's segment log: what a callback pays per payload, and what replaying costs.

Side by side in one run, on the same Diagnostics payloads of the paper's surface (n = 3):
the in-memory queue of a Recording without a log (the recorder before the log) and the log's
``append`` (encode, crc32, a buffered write; flushes every 0.5 s as the recorder does), both in
process time per payload; then ``Recording.from_log`` (read, check, decode, store) per record,
against draining the in-memory queue. Bytes on disk per payload are printed too.

Run: ``.venv/bin/python -m bench.bench_recorder_log [--samples 100000]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench_recorder_log", description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=100_000)
    args = parser.parse_args([] if argv is None else argv)

    from recorder.recorder import Recording
    from recorder.segments import SegmentWriter, log_path
    from swarm.messages import Diagnostics, keys

    robots = 10
    payloads = [
        Diagnostics(
            robot_id=k % robots, seq=k // robots, t_s=0.02 * (k // robots), x=(1.0, 2.0, 0.5),
            omega=(0.1 * k, 0.2), omega_hat=(0.0, 0.0), omega_rate=(1.0, -1.0), phi=(0.0, 0.0, 0.0),
            eta=(0.0, 0.0), u=(1.0, 0.0, 0.0), min_neighbour_distance=0.5,
            neighbour_ids=tuple(j for j in range(robots) if j != k % robots),
        ).to_bytes()
        for k in range(args.samples)
    ]  # fmt: skip
    key_of = [keys.diag("bench", i) for i in range(robots)]
    ids = list(range(robots))

    memory = Recording(ids)
    start = time.process_time()
    for k, payload in enumerate(payloads):
        memory.on_diagnostics(payload, key_of[k % robots])
    queue_us = (time.process_time() - start) / len(payloads) * 1e6
    start = time.process_time()
    memory.drain()
    drain_us = (time.process_time() - start) / len(payloads) * 1e6

    with tempfile.TemporaryDirectory() as tmp:
        log = SegmentWriter(Path(tmp))
        logged = Recording(ids, log=log)
        start = time.process_time()
        for k, payload in enumerate(payloads):
            logged.on_diagnostics(payload, key_of[k % robots])
            if k % 1000 == 0:
                log.flush_if_due()
        log.close()
        append_us = (time.process_time() - start) / len(payloads) * 1e6
        size = log_path(tmp).stat().st_size
        start = time.process_time()
        replayed = Recording.from_log(log_path(tmp), ids)
        replay_us = (time.process_time() - start) / len(payloads) * 1e6
    assert replayed.sample_count() == memory.sample_count() == len(payloads)
    print(f"{len(payloads)} Diagnostics payloads of {len(payloads[0])} bytes, {robots} robots")
    print(f"callback, in-memory queue      {queue_us:7.2f} us/payload")
    each_b = size / len(payloads)
    print(f"callback, segment log append   {append_us:7.2f} us/payload  ({each_b:.0f} B on disk each)")
    print(f"after the run, drain memory    {drain_us:7.2f} us/payload")
    print(f"after the run, replay the log  {replay_us:7.2f} us/payload")


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
