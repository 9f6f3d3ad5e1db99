"""Checkpoints: a run's whole state as bytes, and back (for resume; DESIGN 4).

A run is (step, CEM state, critic tables, the pending statistics of the last trained
generation, failed flag); every random draw derives from (root seed, purpose, generation), so no
RNG state needs saving. The blob is a msgpack map of arrays (common/protocol.py's array
encoding) with its format version and the run's config, so that a checkpoint cannot be loaded
into the wrong run. It is not compressed: zlib level 1 took 0.7 s for the 15 MB of a combined
ensemble's tables and saved only 40 %, while packing takes about 15 ms.
"""

from __future__ import annotations

from dataclasses import asdict, fields
from typing import Any

import msgpack
import numpy as np

from bfc.common.errors import ProtocolError, RunStateError
from bfc.common.protocol import decode_array, encode_array
from bfc.coordinator.records import EvaluationRecord, RunConfig
from bfc.coordinator.run import PendingStatistics, Run, RunState
from bfc.coordinator.science.cem import CemState

CHECKPOINT_FORMAT = 1
_CEM_FIELDS = ("move_alpha", "target_alpha", "move_policies", "target_policies")


def _array(value: np.ndarray) -> dict[str, Any]:
    return encode_array(np.ascontiguousarray(value))


def _decode(value: Any, name: str) -> np.ndarray:
    if not isinstance(value, dict) or not isinstance(value.get("shape"), list):
        raise RunStateError(f"checkpoint field {name!r} is not an array")
    try:
        return decode_array(value, name, str(value.get("dtype")), tuple(value["shape"])).copy()
    except ProtocolError as error:
        raise RunStateError(f"checkpoint field {name!r}: {error}") from None


def dump(run: Run) -> bytes:
    """The run's full state as bytes."""
    state = run.state()
    body = {
        "format": CHECKPOINT_FORMAT,
        "config": asdict(run.config),
        "step": state.step,
        "failed": state.failed,
        "cem": {name: _array(getattr(state.cem, name)) for name in _CEM_FIELDS},
        "critic": {name: _array(array) for name, array in state.critic.items()},
        "pending": None if state.pending is None else asdict(state.pending),
        "evaluation": None if state.evaluation is None else asdict(state.evaluation),
    }
    return msgpack.packb(body, use_bin_type=True)


def load(run_id: int, config: RunConfig, blob: bytes) -> Run:
    """A Run restored from ``dump``'s bytes; raises RunStateError if they do not fit."""
    try:
        body = msgpack.unpackb(blob, raw=False)
    except (ValueError, msgpack.UnpackException) as error:
        raise RunStateError(f"run {run_id}: checkpoint is damaged ({error})") from None
    if not isinstance(body, dict) or body.get("format") != CHECKPOINT_FORMAT:
        raise RunStateError(f"run {run_id}: unknown checkpoint format")
    if _config_of(body.get("config")) != config:
        raise RunStateError(f"run {run_id}: checkpoint belongs to another config")
    pending = body["pending"]
    if pending is not None:
        names = {field.name for field in fields(PendingStatistics)}
        if set(pending) != names:
            raise RunStateError(f"run {run_id}: checkpoint statistics do not fit")
        pending = PendingStatistics(**pending)
    evaluation = body.get("evaluation")
    state = RunState(
        step=int(body["step"]),
        failed=bool(body["failed"]),
        cem=CemState(**{name: _decode(body["cem"][name], name) for name in _CEM_FIELDS}),
        critic={name: _decode(value, name) for name, value in body["critic"].items()},
        pending=pending,
        evaluation=None if evaluation is None else EvaluationRecord(**evaluation),
    )
    return Run.from_state(run_id, config, state)


def _config_of(stored: object) -> RunConfig | None:
    """The RunConfig a checkpoint was taken of. One written before the experiment's
    parameters were part of the config has none: it is of the default parameters."""
    if not isinstance(stored, dict):
        return None
    try:
        return RunConfig(**stored)
    except (TypeError, ValueError):
        return None


#: the golden ratio's fractional part: run ids times it spread evenly over [0, 1)
_GOLDEN_FRACTION = 0.6180339887498949


def staggered_clock(run_id: int, interval: float, now: float) -> float:
    """When a run taken up at ``now`` counts as last checkpointed, for runs that come and go
    (a process holds only some runs at once): its first checkpoint is due at its own point of
    the interval, (run_id x 0.618...) mod 1, so the runs' checkpoints spread out instead of
    landing in one flush (see :func:`staggered_clocks` for a fixed set of runs)."""
    return now - interval * ((run_id * _GOLDEN_FRACTION) % 1.0)


def staggered_clocks(run_ids: list[int], interval: float, now: float) -> dict[int, float]:
    """When each run counts as last checkpointed, so that the checkpoints come due spread
    evenly over ``interval`` instead of all in one flush: the k-th of n runs (by id, k from 1)
    is first due k/n x interval after ``now``, then every interval. A 110-run sweep holds
    about 0.9 GB of state; written at once, it stalls the service loop for seconds."""
    ordered = sorted(run_ids)
    count = len(ordered)
    return {
        run_id: now - interval + interval * (position + 1) / count
        for position, run_id in enumerate(ordered)
    }
