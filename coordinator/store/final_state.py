"""What a completed run keeps: its final distributions, not its training state
(docs/design.md §4.3).

A checkpoint holds everything needed to continue a run: the CEM populations and every critic
table, up to 16 MB for an ensemble variant. Once a run is completed nothing continues it; what a
later command can use is the final Dirichlet parameters of each rover's two policies (to sample
and evaluate or replay the learnt team) and the final evaluation. That is about 23 KB:
float64 alphas of 4 rovers x 80 observations x (5 moves + 4 target types), kept exactly.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import msgpack
import numpy as np

from bfc.common.errors import RunStateError
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.run_state import RunState
from bfc.coordinator.science.cem_state import state_shapes
from bfc.coordinator.store.checkpoint import _array, _decode
from bfc.coordinator.store.checkpoint_checks import config_of

FINAL_STATE_FORMAT = 1


def encode_final(config: RunConfig, state: RunState) -> bytes:
    """The completed run's final distributions and evaluation, as bytes."""
    body = {
        "format": FINAL_STATE_FORMAT,
        "config": asdict(config),
        "step": state.step,
        "move_alpha": _array(state.cem.move_alpha),
        "target_alpha": _array(state.cem.target_alpha),
        "evaluation": None if state.evaluation is None else asdict(state.evaluation),
    }
    return msgpack.packb(body, use_bin_type=True)


def load_final(blob: bytes) -> dict[str, Any]:
    """``encode_final``'s bytes as a dict: config, step, move_alpha, target_alpha, evaluation."""
    try:
        body = msgpack.unpackb(blob, raw=False)
    except (ValueError, msgpack.UnpackException) as error:
        raise RunStateError(f"final state is damaged ({error})") from None
    if not isinstance(body, dict) or body.get("format") != FINAL_STATE_FORMAT:
        raise RunStateError("unknown final state format")
    body["move_alpha"] = _decode(body["move_alpha"], "move_alpha")
    body["target_alpha"] = _decode(body["target_alpha"], "target_alpha")
    return body


def check_final(run_id: int, config: RunConfig, blob: bytes) -> None:
    """RunStateError (one line) unless ``blob`` is a final state of this run's config, at its
    last step, with alphas of the run's shapes and dtypes, finite and positive (a joined
    process's report, coordinator/service/leased_run_rows.py)."""
    try:
        body = load_final(blob)
        shapes = state_shapes(config.parameters.domain, config.parameters.cem)
        if config_of(body.get("config")) != config or body.get("step") != (
                config.generations + 1):
            raise RunStateError("a final state of another config or step")
        for name in ("move_alpha", "target_alpha"):
            theirs = body[name]
            if theirs.shape != shapes[name] or theirs.dtype != np.float64:
                raise RunStateError(f"a final state's {name} of the wrong shape or dtype")
            if not (np.isfinite(theirs).all() and (theirs > 0).all()):
                raise RunStateError(f"a final state's {name} is not finite and positive")
    except RunStateError:
        raise
    except (KeyError, TypeError, ValueError) as error:
        raise RunStateError(f"a damaged final state ({error})") from None
