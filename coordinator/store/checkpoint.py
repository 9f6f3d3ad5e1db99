"""Checkpoints: a run's whole state as bytes, and back (for resume; docs/design.md §4.3).

A run is (step, CEM state, critic tables, the pending statistics of the last trained
generation, failed flag); every random draw derives from (root seed, purpose, generation), so no
RNG state needs saving. The blob is a msgpack map of arrays (common/protocol.py's array
encoding) with its format version and the run's config, so that a checkpoint cannot be loaded
into the wrong run. A checkpoint may come from another process (a joined coordinator's), so
``load`` believes nothing it has not checked (checkpoint_checks.py, which also has the
``state_digest`` that two honest computations of a span agree on). It is not compressed: zlib
level 1 took 0.7 s for the 15 MB of a combined ensemble's tables and saved only 40 %, while
packing takes about 15 ms.

The store knows a run's state (coordinator/run_state.py), not the run engine:
coordinator/run_checkpoints.py turns a Run into these bytes and back.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import msgpack
import numpy as np

from bfc.common.errors import ProtocolError, RunStateError
from bfc.common.protocol import decode_array, encode_array
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.run_state import RunState
from bfc.coordinator.store.checkpoint_checks import (
    CEM_FIELDS,
    CHECKPOINT_FORMAT,
    checked_state,
    named_critic_tables,
    state_digest,
)

__all__ = ["CHECKPOINT_FORMAT", "decode_state", "encode_state", "state_digest",
           "staggered_clock", "staggered_clocks"]


def _array(value: np.ndarray) -> dict[str, Any]:
    return encode_array(np.ascontiguousarray(value))


def _decode(value: Any, name: str) -> np.ndarray:
    """An array of any dtype and shape (final_state.py's; a checkpoint's are checked against
    its run's, checkpoint_checks.py)."""
    if not isinstance(value, dict) or not isinstance(value.get("shape"), list):
        raise RunStateError(f"checkpoint field {name!r} is not an array")
    try:
        return decode_array(value, name, str(value.get("dtype")), tuple(value["shape"])).copy()
    except ProtocolError as error:
        raise RunStateError(f"checkpoint field {name!r}: {error}") from None
    except (TypeError, ValueError, OverflowError) as error:  # a dtype numpy does not know
        raise RunStateError(f"checkpoint field {name!r} is not an array ({error})") from None


def encode_state(config: RunConfig, state: RunState) -> bytes:
    """The full state of ``config``'s run as bytes."""
    body = {
        "format": CHECKPOINT_FORMAT,
        "config": asdict(config),
        "step": state.step,
        "failed": state.failed,
        "cem": {name: _array(getattr(state.cem, name)) for name in CEM_FIELDS},
        "critic": {name: _array(array)
                   for name, array in named_critic_tables(config, state).items()},
        "pending": None if state.pending is None else asdict(state.pending),
        "evaluation": None if state.evaluation is None else asdict(state.evaluation),
    }
    return msgpack.packb(body, use_bin_type=True)


def decode_state(run_id: int, config: RunConfig, blob: bytes) -> RunState:
    """The state ``encode_state``'s bytes hold. Every part is checked first
    (checkpoint_checks.py): any blob that is not a sane checkpoint of ``config`` raises
    RunStateError, with one line naming run ``run_id`` and the fault, and nothing else."""
    return checked_state(run_id, config, blob)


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
