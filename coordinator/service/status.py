"""What a coordinator says of itself: the progress its display shows, and the ``status``
answer to ``bfc-coordinator status`` and to any peer that asks (docs/design.md §2.6).

The service loop publishes a frozen :class:`ProgressSnapshot` after each turn
(``Coordinator.snapshot``); the display and the status answer read that snapshot only, never
the loop's own fields. The first coordinator knows every run of the experiment (its run source
tracks them, and what the joined processes send); a joined one knows only the runs it holds.
Each run is named by its arm (common/arms.py), which the first coordinator reads from the
store once (:func:`stored_arms`). The answer also says how many results and failures were
dropped as not from an assignment's holder, and which workers are quarantined
(verification.py).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

from bfc.common import protocol
from bfc.common.arms import arm_labels, readable_settings_of


@dataclass(frozen=True)
class ProgressSnapshot:
    """What the CLI shows and ``status`` answers: per run (run id -> generations done)."""

    done: dict[int, int]
    total: dict[int, int]
    last_score: dict[int, float]
    workers: int  #: remote workers (bfc-worker processes) that announced themselves
    batches_in_flight: int
    local_threads: int = 0  #: rollout threads in the coordinator's process
    #: the first coordinator's view of the joined processes: [{id, runs, rate}]
    members: list = field(default_factory=list)
    active_runs: int = 0  #: runs this process holds in memory now
    #: (variant, seed) of each run in memory here
    labels: dict[int, tuple[str, int]] = field(default_factory=dict)
    #: (variant, seed) of every run of the experiment, as stored (first coordinator only)
    stored_labels: dict[int, tuple[str, int]] = field(default_factory=dict)
    #: the arm label of every run of the experiment (first coordinator only; common/arms.py)
    arms: dict[int, str] = field(default_factory=dict)
    #: results and failures dropped: (not from the assignment's holder, from a quarantined
    #: worker)
    dropped: tuple[int, int] = (0, 0)
    quarantined: tuple[str, ...] = ()  #: quarantined workers, sorted (at most 100)
    #: generations per second of the whole experiment (this process's view) over the last
    #: :data:`RATE_SECONDS`; 0 until two snapshots lie apart
    rate: float = 0.0
    #: a study's comparisons (first coordinator only; decisions.Comparison.as_json without
    #: its rounds): arm, baseline, state, seeds, text, and the latest interval
    decisions: list = field(default_factory=list)


#: the window of the rate a status answer gives
RATE_SECONDS = 30.0


class RecentRate:
    """Generations per second over the last ``seconds``, from (time, generations done)
    samples, one per snapshot: the rate ``status`` reports and its ETA is made from."""

    def __init__(self, seconds: float = RATE_SECONDS) -> None:
        self.seconds = seconds
        self._samples: deque[tuple[float, int]] = deque()

    def add(self, done: int, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        samples = self._samples
        samples.append((now, done))
        while len(samples) > 2 and samples[1][0] <= now - self.seconds:
            samples.popleft()  # keep one sample at least as old as the window
        first_time, first_done = samples[0]
        return (done - first_done) / (now - first_time) if now > first_time else 0.0


def snapshot_of(runs: dict, last_score: dict[int, float], lending_source, members: list,
                workers: set[str], local_threads: int, dropped, quarantined: set[str],
                batches_in_flight: int, rate: RecentRate | None = None) -> ProgressSnapshot:
    """A snapshot of the loop's progress, copied from what it holds: ``runs`` in memory,
    ``last_score`` per run; ``lending_source`` (LendingSource: every run of the experiment)
    and ``members`` for the first coordinator, None and [] for a joined one; the workers in
    view, local threads, the dispatch's ``dropped`` counts, the quarantined workers."""
    if lending_source is not None:
        done, total = dict(lending_source.done), dict(lending_source.total)
        stored_labels = lending_source.labels  # read once from the store, never changed
        arms = lending_source.arms
    else:
        done = {run_id: run.generations_done for run_id, run in runs.items()}
        total = {run_id: run.config.generations for run_id, run in runs.items()}
        stored_labels, arms = {}, {}
    return ProgressSnapshot(
        done=done,
        total=total,
        last_score=dict(last_score),
        workers=len(workers),
        batches_in_flight=batches_in_flight,
        local_threads=local_threads,
        members=members,
        active_runs=len(runs),
        labels={run_id: (run.config.variant, run.config.seed) for run_id, run in runs.items()},
        stored_labels=stored_labels,
        arms=arms,
        dropped=(dropped.not_assigned, dropped.quarantined),
        quarantined=tuple(sorted(quarantined)[:100]),
        rate=0.0 if rate is None else rate.add(sum(done.values())),
        decisions=_decisions(lending_source),
    )


def _decisions(lending_source) -> list:
    """A study's comparisons now, as its seed decider last saw them (none for a sweep)."""
    grower = getattr(lending_source, "grower", None)
    decisions = []
    for comparison in getattr(grower, "comparisons", []):
        body = comparison.as_json()
        last = body["points"][-1] if body["points"] else {}
        decisions.append({key: body[key] for key in ("arm", "baseline", "state", "seeds",
                                                     "text", "needs")}
                         | {key: last.get(key) for key in ("mean", "lower", "upper")})
    return decisions


def status_body(experiment: str, snapshot: ProgressSnapshot) -> bytes:
    """The ``status`` message answering a status query, from ``snapshot`` alone."""
    not_assigned, quarantined = snapshot.dropped
    return protocol.pack(
        experiment,
        "status",
        workers=snapshot.workers,
        local_threads=snapshot.local_threads,
        # [id, done, total, variant, seed, arm, last logged score or None]: readers of the
        # first three ignore the rest
        runs=[
            [run_id, snapshot.done.get(run_id, 0), snapshot.total[run_id],
             *_label(snapshot, run_id), _arm(snapshot, run_id),
             snapshot.last_score.get(run_id)]
            for run_id in sorted(snapshot.total)
        ],
        rate=snapshot.rate,
        members=snapshot.members,
        active_runs=snapshot.active_runs,
        # the wire keeps the field's first name
        dropped={"not_leased": not_assigned, "quarantined": quarantined},
        quarantined=list(snapshot.quarantined),
        decisions=snapshot.decisions,
    )


def _label(snapshot: ProgressSnapshot, run_id: int) -> tuple[str, int]:
    """(variant, seed) of a run, whichever process holds it."""
    label = snapshot.labels.get(run_id)
    return label if label is not None else snapshot.stored_labels.get(run_id, ("?", -1))


def _arm(snapshot: ProgressSnapshot, run_id: int) -> str:
    """The run's arm label; its variant where the arms are not known (a joined process)."""
    return snapshot.arms.get(run_id) or _label(snapshot, run_id)[0]


def stored_arms(store, run_ids: list[int]) -> dict[int, str]:
    """run id -> the arm label of each of ``run_ids``, from the store (read once, by the
    lending side): the variant and the settings that differ among these runs."""
    wanted = set(run_ids)
    configs = store.run_configs()
    runs = [{"run_id": row["run_id"], "variant": row["variant"],
             "settings": readable_settings_of(
                 {"sensing": row["sensing"], "generations_planned": row["generations"]},
                 configs.get(row["run_id"]))}
            for row in store.progress() if row["run_id"] in wanted]
    return arm_labels(runs)
