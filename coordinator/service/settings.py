"""The service's settings (:class:`ServiceSettings`): a plain record, resolved before the
service starts and importable from anywhere in the service package without a cycle."""

from __future__ import annotations

import os
from dataclasses import dataclass, field


def _from_environment(name: str, default: float, kind: type = float):
    """A spot-check setting from the environment (documented in deploy/README.md)."""
    text = os.environ.get(name)
    if text is None:
        return lambda: default
    try:
        value = kind(text)
    except ValueError:
        raise SystemExit(f"error: {name}={text!r} is not a {kind.__name__}") from None
    return lambda: value


@dataclass
class ServiceSettings:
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
    #: a remote worker's first results checked before they are applied (verification.py);
    #: BFC_PROBATION_RESULTS in the environment sets it
    probation_results: int = field(
        default_factory=_from_environment("BFC_PROBATION_RESULTS", 8, int))
    #: the share of its later results checked so (BFC_SPOT_CHECK_FRACTION)
    spot_check_fraction: float = field(
        default_factory=_from_environment("BFC_SPOT_CHECK_FRACTION", 1 / 16))
    #: seeds which results are checked (BFC_SPOT_CHECK_SEED; tests only): None = unpredictable
    spot_check_seed: int | None = field(
        default_factory=_from_environment("BFC_SPOT_CHECK_SEED", None, int))
    #: a joined coordinator's first spans computed again by the first one (span_checks.py);
    #: BFC_MEMBER_PROBATION_SPANS sets it
    member_probation_spans: int = field(
        default_factory=_from_environment("BFC_MEMBER_PROBATION_SPANS", 2, int))
    #: the share of its later spans computed again (BFC_MEMBER_CHECK_FRACTION)
    member_check_fraction: float = field(
        default_factory=_from_environment("BFC_MEMBER_CHECK_FRACTION", 1 / 40))
    #: seeds which spans are checked (BFC_MEMBER_CHECK_SEED; tests only): None = unpredictable
    member_check_seed: int | None = field(
        default_factory=_from_environment("BFC_MEMBER_CHECK_SEED", None, int))
    #: a member's run lease without a new row for this long expires (BFC_RUN_LEASE_SECONDS)
    run_lease_seconds: float = field(
        default_factory=_from_environment("BFC_RUN_LEASE_SECONDS", 120.0))
    #: the most runs one joined coordinator holds at once (BFC_MEMBER_MAX_RUNS)
    member_max_runs: int = field(
        default_factory=_from_environment("BFC_MEMBER_MAX_RUNS", 64, int))
