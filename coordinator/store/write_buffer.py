"""What the results store holds until its next flush, and that as plain data.

The service loop adds rows, run updates, events, checkpoints, evaluations, final states and
logging teams between two flushes; a flush writes all of it in one transaction and then empties
the buffer. While the database refuses writes (locked, full) the buffer keeps growing, up to the
store's bound on :meth:`WriteBuffer.unsaved_rows`. :meth:`WriteBuffer.held` and
:meth:`WriteBuffer.hold` turn it into msgpack-able data and back, for the file a coordinator
leaves beside a database it could not write (store/unsaved.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class WriteBuffer:
    #: generations rows: (run_id, *GENERATION_COLUMNS) tuples
    generation_rows: list[tuple] = field(default_factory=list)
    #: run id -> the columns of its runs row to update
    run_updates: dict[int, dict[str, Any]] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    #: run id -> its latest checkpoint row (only the newest of a run is kept)
    checkpoints: dict[int, dict[str, Any]] = field(default_factory=dict)
    evaluations: dict[int, dict[str, Any]] = field(default_factory=dict)
    final_states: dict[int, dict[str, Any]] = field(default_factory=dict)
    #: (table, row) of the replay tables (logging teams)
    replay_rows: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    #: run id -> (first generation to delete, the checkpoint to go back to or None): runs
    #: rewound past a worker caught lying (ResultsStore.rewind)
    rewinds: dict[int, tuple[int, tuple[int, bytes] | None]] = field(default_factory=dict)

    def empty(self) -> bool:
        return not (self.generation_rows or self.run_updates or self.events or self.checkpoints
                    or self.evaluations or self.final_states or self.replay_rows
                    or self.rewinds)

    def pending(self) -> int:
        return len(self.generation_rows) + len(self.run_updates) + len(self.events)

    def unsaved_rows(self) -> int:
        """The rows that grow while the database refuses writes (generations, events,
        logging teams); checkpoints and run updates are one per run, replaced."""
        return len(self.generation_rows) + len(self.events) + len(self.replay_rows)

    def clear(self) -> None:
        self.generation_rows.clear()
        self.run_updates.clear()
        self.events.clear()
        self.checkpoints.clear()
        self.evaluations.clear()
        self.final_states.clear()
        self.replay_rows.clear()
        self.rewinds.clear()

    def add_rewind(self, run_id: int, generation: int,
                   checkpoint: tuple[int, bytes] | None) -> None:
        """A rewind of ``run_id`` to before ``generation``; of two, the earlier one wins."""
        earlier = self.rewinds.get(run_id)
        if earlier is not None and earlier[0] < generation:
            generation, checkpoint = earlier
        self.rewinds[run_id] = (generation, checkpoint)

    def held(self) -> dict[str, Any]:
        """Everything buffered, as lists and string-keyed maps (msgpack-able)."""
        return {
            "generation_rows": [list(row) for row in self.generation_rows],
            "run_updates": [[run_id, update] for run_id, update in self.run_updates.items()],
            "events": list(self.events),
            "checkpoints": list(self.checkpoints.values()),
            "evaluations": list(self.evaluations.values()),
            "final_states": list(self.final_states.values()),
            "replay_rows": [[table, row] for table, row in self.replay_rows],
            "rewinds": [[run_id, generation, None if checkpoint is None else list(checkpoint)]
                        for run_id, (generation, checkpoint) in self.rewinds.items()],
        }

    def hold(self, held: dict[str, Any]) -> int:
        """Add ``held`` (from :meth:`held`), older than what is buffered: rows and events go
        first, a run's update, checkpoint, evaluation or final state already buffered wins over
        the held one, and a rewind buffered drops what it undoes of the held rows. Returns the
        generations rows added."""
        newer = dict(self.rewinds)

        def kept(run_id: int, generation: int | None = None) -> bool:
            rewind = newer.get(int(run_id))
            return rewind is None or (generation is not None and generation < rewind[0])

        rows = [tuple(row) for row in held["generation_rows"] if kept(row[0], row[1])]
        self.generation_rows[:0] = rows
        for run_id, update in held["run_updates"]:
            self.run_updates[int(run_id)] = {**update, **self.run_updates.get(int(run_id), {})}
        self.events[:0] = list(held["events"])
        for name in ("checkpoints", "evaluations", "final_states"):
            buffered = getattr(self, name)
            for row in held[name]:
                if kept(row["run_id"]):
                    buffered.setdefault(int(row["run_id"]), row)
        self.replay_rows[:0] = [(str(table), row) for table, row in held["replay_rows"]
                                if kept(row["run_id"], row["generation"])]
        for run_id, generation, checkpoint in held.get("rewinds", []):
            self.add_rewind(int(run_id), int(generation),
                            None if checkpoint is None else (int(checkpoint[0]), checkpoint[1]))
        return len(rows)
