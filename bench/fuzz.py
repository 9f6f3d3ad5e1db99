"""Fuzzing a live coordinator: real messages captured from a run, mutated, sent to every key.

    python -m bench.fuzz                  # 10,000 messages; prints the figures
    python -m bench.fuzz --messages 50000 --generations 6000 --json figures.json
    python -m bench.fuzz --sizes          # the largest legitimate messages (transport's caps)

A real ``bfc-coordinator start`` (``--procs 2``: it starts one joined process, which leases the
second run) serves a small run to a real ``bfc-worker`` over Zenoh on a free loopback port.
A spy queryable on ``bfc/**`` records the messages the worker and the joined process send
(work requests, results, run lease requests, run reports), and a status reply; then the spy
leaves and the fuzzer sends mutations of them (fuzz_messages.py) as Zenoh ``get`` queries to
the work, result and status keys, the run lease and report keys, and the joined process's own
work and result keys, a few at once. Mutants that the project's own decoders accept on their
key are not sent: a well-formed work request, lease request or report under a real id is batch
or lease theft, not a malformed message, and the lease tokens are the answer to that.

Figures: messages sent and their rate, replies by kind, the database's ``events`` rows and
bytes, the coordinator's log, and its RSS (``/proc/PID/status``) before the fuzzing, a second
after it, and at its peak (sampled every 20 ms while fuzzed; VmHWM over its life); the run's
rows are compared with a reference run of the same config (``--workers 1``, one process).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import asdict
from pathlib import Path

# The harness lives in tests/support (the tests use it too, and tests do not import bench);
# these are its names in the bench.
from tests.support.fuzzing import (  # noqa: F401
    ATTACKED,
    CAPTURE_MORE_SECONDS,
    IN_FLIGHT,
    REPLY_SECONDS,
    RUN,
    Figures,
    Sampler,
    Spy,
    Target,
    attack,
    coordinator,
    events,
    free_port,
    fuzz,
    rejected_count,
    rows,
    status_kb,
    wait_for,
    worker,
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.fuzz", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--messages", type=int, default=10_000)
    parser.add_argument("--generations", type=int, default=1500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--sizes", action="store_true",
                        help="print the largest legitimate messages instead")
    arguments = parser.parse_args(argv)
    if arguments.sizes:
        from bench.fuzz_messages import legitimate_sizes

        print(json.dumps(legitimate_sizes(), indent=2))
        return 0
    with tempfile.TemporaryDirectory(prefix="bfc-fuzz-") as folder:
        figures = attack(Path(folder), arguments.messages, arguments.generations,
                         arguments.seed)
    text = json.dumps(asdict(figures), indent=2)
    print(text)
    if arguments.json:
        arguments.json.write_text(text + "\n")
    return 0 if figures.coordinator_exit == 0 and figures.rows_identical else 1


if __name__ == "__main__":
    raise SystemExit(main())
