"""Real checkpoints of short runs, and their decoded form to damage by hand (tests/store)."""

from __future__ import annotations

import functools
from typing import Any

import msgpack
import numpy as np

from bfc.common.protocol import encode_array
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.service.rollout_threads import roll_out

GENERATIONS = 3
EVALUATION_EPISODES = 2


def config_of(variant: str, seed: int = 3) -> RunConfig:
    return RunConfig(variant, seed=seed, sensing=0, generations=GENERATIONS,
                     evaluation_episodes=EVALUATION_EPISODES)


def stepped(run: Run, steps: int) -> Run:
    """``run`` after ``steps`` more steps (fewer if it finishes), rolled out in-process."""
    for _ in range(steps):
        if run.finished:
            break
        run.apply(roll_out(run.next_batch()))
    return run


@functools.cache
def blob_of(variant: str, step: int, seed: int = 3) -> bytes:
    """The checkpoint of ``config_of(variant, seed)`` at ``step`` (made once per session)."""
    return checkpoint.dump(stepped(Run(1, config_of(variant, seed)), step))


def unpacked(blob: bytes) -> dict[str, Any]:
    return msgpack.unpackb(blob, raw=False)


def packed(body: dict[str, Any]) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


def array_of(body: dict[str, Any], section: str, name: str) -> np.ndarray:
    """A writable copy of one array of a decoded checkpoint."""
    value = body[section][name]
    return np.frombuffer(value["data"], value["dtype"]).reshape(value["shape"]).copy()


def with_array(body: dict[str, Any], section: str, name: str, array: np.ndarray) -> bytes:
    """The checkpoint ``body`` with one array replaced, packed."""
    body[section][name] = encode_array(np.ascontiguousarray(array))
    return packed(body)
