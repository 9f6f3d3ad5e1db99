"""The service's settings and what it reports: plain records, importable from anywhere in
the service package without a cycle."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class ServiceOptions:
    hold_seconds: float = 1.0  #: longest a work query is held before the answer ``idle``
    deadline_seconds: float = 30.0  #: a leased batch not returned by then is handed out again
    flush_seconds: float = 0.5  #: how often buffered rows are committed
    #: how often each run's full state is saved for resume (see bench/README.md for the cost)
    checkpoint_seconds: float = 300.0
    #: threads that train critics and run the CEM of different runs at once (compute.py)
    apply_threads: int = 2
    stop_grace_seconds: float = 0.5  #: how long ``stop`` is answered after the last run ends
    #: rollout threads in this process (rollout_threads.py); 0 = remote workers only
    local_threads: int = 0
    #: runs this process holds in memory at once; the others wait in the database
    max_active_runs: int = 1_000_000
    #: keep the logging team of every K-th generation (and of the last) for replays
    replay_every: int = 100


@dataclass
class Progress:
    """What the CLI shows: per run (run id -> generations done)."""

    done: dict[int, int]
    total: dict[int, int]
    last_score: dict[int, float]
    workers: int  #: remote workers (bfc-worker processes) that announced themselves
    batches_in_flight: int
    local_threads: int = 0  #: rollout threads in the coordinator's process
    #: the first coordinator's view of the joined processes: [{id, runs, rate}]
    members: list = field(default_factory=list)
    active_runs: int = 0  #: runs this process holds in memory now
