"""Fuzzing a live coordinator: real messages captured from a run, mutated, sent to every key.

    python -m bench.fuzz                  # 10,000 messages; prints the figures
    python -m bench.fuzz --messages 50000 --generations 6000 --json figures.json
    python -m bench.fuzz --sizes          # the largest legitimate messages (transport's caps)
    python -m bench.fuzz --members        # 10,000 well-formed lies on the member keys

A real ``bfc-coordinator start`` (``--procs 2``: it starts one joined process, which leases the
second run) serves a small run to a real ``bfc-worker`` over Zenoh on a free loopback port.
A spy queryable on ``bfc/**`` records the messages the worker and the joined process send
(work requests, results, run lease requests, run reports), and a status reply; then the spy
leaves and the fuzzer sends mutations of them (fuzz_messages.py) as Zenoh ``get`` queries to
the work, result and status keys, the run join, lease and report keys, and the joined
process's own work and result keys, a few at once. Mutants that the project's own decoders
accept on their key are not sent: a well-formed work request, join, lease request or report
under a real id (with, for a member, its secret) is batch or lease theft, not a malformed
message, and the lease tokens and secrets are the answer to that (``--members`` sends them).

Figures: messages sent and their rate, replies by kind, the database's ``events`` rows and
bytes, the coordinator's log, and its RSS (``/proc/PID/status``) before the fuzzing, a second
after it, and at its peak (sampled every 20 ms while fuzzed; VmHWM over its life); the run's
rows are compared with a reference run of the same config (``--workers 1``, one process).

``--members`` (tests/support/member_fuzzing.py): the member keys of a first coordinator
(run join, lease and report) while a real ``bfc-coordinator join`` works, with messages that
carry real members' ids and secrets (the honest process's, captured by the spy, and those of
members the fuzzer joins itself), so that they reach the report checks: rows with NaN,
infinite, huge or fractional values, wrong generations and statuses, damaged checkpoints,
rewinds, full and foreign event lists, stale tokens, other members' ids, wrong secrets. The
honest process is quarantined on the way and replaced; the experiment must still end with the
rows and evaluations of a reference, the first coordinator exit 0, and the database and RSS
stay bounded. ``--generations`` (default 600) and ``--runs`` (per variant, default 5) size
its sweep of stepwise and no_critic: 6,000 generations, so that runs wait in the queue for the
whole attack at about 200 messages a second (the reference alone takes about a minute).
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
    parser.add_argument("--generations", type=int,
                        help="generations per run (default 1500; 600 with --members)")
    parser.add_argument("--members", action="store_true",
                        help="fuzz the member keys with well-formed lies instead")
    parser.add_argument("--runs", type=int, default=5,
                        help="with --members: runs per variant (stepwise and no_critic)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--sizes", action="store_true",
                        help="print the largest legitimate messages instead")
    arguments = parser.parse_args(argv)
    if arguments.sizes:
        from bench.fuzz_messages import legitimate_sizes

        print(json.dumps(legitimate_sizes(), indent=2))
        return 0
    if arguments.members:
        from tests.support.member_fuzzing import member_attack

        with tempfile.TemporaryDirectory(prefix="bfc-fuzz-members-") as folder:
            figures = member_attack(Path(folder), arguments.messages, arguments.runs,
                                    arguments.generations or 600, arguments.seed)
        ok = figures.rows_identical and figures.evaluations_identical
    else:
        with tempfile.TemporaryDirectory(prefix="bfc-fuzz-") as folder:
            figures = attack(Path(folder), arguments.messages, arguments.generations or 1500,
                             arguments.seed)
        ok = figures.rows_identical
    text = json.dumps(asdict(figures), indent=2)
    print(text)
    if arguments.json:
        arguments.json.write_text(text + "\n")
    return 0 if figures.coordinator_exit == 0 and ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
