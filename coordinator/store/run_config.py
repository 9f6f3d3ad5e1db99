"""The stored form of a RunConfig: JSON with the sensing mode's *name* (``"published"``).

The run state machine works with the sensing mode's integer code (the rollout kernel's
argument); the database says what a reader understands. Databases written before this stored
the code (``"sensing": 0``); :func:`config_from_json` reads both, so they still resume.
"""

from __future__ import annotations

import json
from dataclasses import asdict

from bfc.common.constants import SENSING_MODES, sensing_code
from bfc.coordinator.run_records import RunConfig

_NAMES = {code: name for name, code in SENSING_MODES.items()}


def sensing_name(code: int) -> str:
    return _NAMES[code]


def config_to_json(config: RunConfig) -> str:
    body = asdict(config)
    body["sensing"] = sensing_name(config.sensing)
    return json.dumps(body, sort_keys=True)


def config_from_json(text: str) -> RunConfig:
    """The RunConfig of a stored config; ``sensing`` may be a name or a legacy integer code.
    Raises TypeError, ValueError or UnknownSensingError if it does not fit."""
    body = json.loads(text)
    if not isinstance(body, dict):
        raise ValueError("stored config is not an object")
    sensing = body.get("sensing")
    if isinstance(sensing, str):
        body["sensing"] = sensing_code(sensing)
    elif isinstance(sensing, int) and sensing in _NAMES:
        body["sensing"] = int(sensing)
    else:
        raise ValueError(f"unknown sensing mode {sensing!r}")
    return RunConfig(**body)
