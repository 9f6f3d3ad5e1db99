"""What a checkpoint must hold before it is believed, and a digest of the state it holds.

A checkpoint can come from another process (a joined coordinator hands its runs back with one,
service/member.py), so its bytes are checked in full before they become a run:

- it is a msgpack map of exactly the keys :func:`checkpoint.dump` writes, of format
  :data:`CHECKPOINT_FORMAT`, taken of the run's own config;
- ``step`` is an int in [0, G + 1], ``failed`` a bool, ``pending`` and ``evaluation`` None or
  maps of exactly their record's fields, of the right types;
- the CEM arrays and the critic's tables have the names, dtypes and shapes of a fresh run's
  (science/cem_state.py's shapes, critics/table_layouts.py's fresh tables), and values a run
  can hold (:func:`_value_problem`);
- the parts that follow from the step agree with it (:func:`_step_problem`).

Anything wrong raises RunStateError with one line naming the run and the fault; no byte string
raises anything else (:func:`checked_state`). The store knows a run's state, not the run
engine: it reads the layouts of the state alone, which load no numba kernel, and what becomes a
Run is coordinator/run_checkpoints.py's.

:func:`state_digest` is a sha256 of the state alone, without its wall-clock timing, so that two
honest computations of the same span of a run give the same digest.
"""

from __future__ import annotations

import functools
import hashlib
import math
from dataclasses import dataclass, fields
from typing import Any

import msgpack
import numpy as np

from bfc.common.errors import ProtocolError, RunStateError
from bfc.common.parameters import Parameters
from bfc.common.protocol import decode_array
from bfc.coordinator.critics import table_layouts
from bfc.coordinator.critics.registry import variant as variant_spec
from bfc.coordinator.run_records import EvaluationRecord, RunConfig
from bfc.coordinator.run_state import PendingStatistics, RunState
from bfc.coordinator.science.cem_state import ALPHA_FLOOR, CemState, state_shapes

CHECKPOINT_FORMAT = 1
CEM_FIELDS = ("move_alpha", "target_alpha", "move_policies", "target_policies")
KEYS = ("format", "config", "step", "failed", "cem", "critic", "pending", "evaluation")
PENDING_FIELDS = tuple(field.name for field in fields(PendingStatistics))
EVALUATION_FIELDS = tuple(field.name for field in fields(EvaluationRecord))
#: Wall-clock timings: they differ between two honest computations, so no digest holds them.
TIMING_FIELDS = frozenset({"train_seconds"})
_ARRAY_KEYS = frozenset({"dtype", "shape", "data"})
#: The dtypes of a run's arrays, and their sizes in bytes.
_DTYPES = {"float64": 8, "int64": 8}
_DIGEST_DOMAIN = b"bfc checkpoint state 1\n"
#: A policy entry is a Dirichlet draw x / sum(x), computed as x * (1 / sum): in [0, 1] up to
#: the rounding of that product.
_POLICY_CEILING = 1.0 + 1e-12


class _Bad(Exception):
    """A fault found; becomes ``RunStateError("run N: checkpoint <text>")``."""


def checked_state(run_id: int, config: RunConfig, blob: bytes) -> RunState:
    """The state of ``config``'s run that ``blob`` holds, once every check has passed. Raises
    RunStateError (one line, naming run ``run_id``) for any blob that is not a sane
    checkpoint of this config."""
    where = f"run {run_id}: checkpoint"
    try:
        body = _body(blob)
        if config_of(body["config"]) != config:
            raise _Bad("belongs to another config")
        state = _state(body, config)
        if state.pending is not None and not state.failed:
            # The statistics' lambda is the schedule's of the generation they are of (NaN for
            # the variants without traces, as generation.generation_record expects).
            expected = variant_spec(config.variant).lambda_for(state.step - 1,
                                                               config.parameters)
            if not _same_float(state.pending.trace_lambda, expected):
                raise _Bad(f"pending trace_lambda is {state.pending.trace_lambda!r}, "
                           f"expected {expected!r} at step {state.step}")
        return state
    except _Bad as fault:
        raise RunStateError(_line(f"{where} {fault}")) from None
    except RecursionError:
        raise RunStateError(f"{where} is nested too deeply") from None
    except Exception as error:  # a fault no check above names: still one clean error
        raise RunStateError(_line(f"{where} does not load ({_reason(error)})")) from error


def state_digest(blob: bytes) -> str:
    """Hex sha256 of the state a checkpoint holds: step, failed, every array's name, dtype,
    shape and bytes, the pending statistics but their timing, and the evaluation. Leaves out
    the format and config (a digest is compared between computations of one run) and
    TIMING_FIELDS. Raises RunStateError if ``blob`` is not a checkpoint's structure."""
    try:
        body = _body(blob)
        pending = body["pending"]
        header = [
            body["step"], body["failed"],
            [[section, name, value["dtype"], value["shape"]]
             for section, name, value in _arrays(body)],
            None if pending is None
            else [[name, pending[name]] for name in PENDING_FIELDS if name not in TIMING_FIELDS],
            None if body["evaluation"] is None
            else [body["evaluation"][name] for name in EVALUATION_FIELDS],
        ]
        digest = hashlib.sha256(_DIGEST_DOMAIN)
        digest.update(msgpack.packb(header, use_bin_type=True))  # deterministic, sizes implied
        for _, _, value in _arrays(body):
            digest.update(value["data"])
        return digest.hexdigest()
    except _Bad as fault:
        raise RunStateError(_line(f"checkpoint {fault}")) from None
    except RecursionError:
        raise RunStateError("checkpoint is nested too deeply") from None
    except Exception as error:
        raise RunStateError(_line(f"checkpoint does not load ({_reason(error)})")) from error


# -- the structure -------------------------------------------------------------------------------


def _body(blob: bytes) -> dict[str, Any]:
    """The decoded map, its structure checked (types and sizes, nothing that needs a config)."""
    if not isinstance(blob, bytes | bytearray | memoryview):
        raise _Bad(f"is a {type(blob).__name__}, not bytes")
    try:
        body = msgpack.unpackb(blob, raw=False)
    except msgpack.StackError:
        raise _Bad("is damaged (nested too deeply)") from None
    except msgpack.ExtraData:
        raise _Bad("is damaged (bytes after its end)") from None
    except (ValueError, msgpack.UnpackException) as error:
        raise _Bad(f"is damaged ({_reason(error)})") from None
    if not isinstance(body, dict):
        raise _Bad(f"is damaged (a msgpack {type(body).__name__}, not a map)")
    if not _is_int(body.get("format")) or body["format"] != CHECKPOINT_FORMAT:
        raise _Bad(f"has unknown format {_shown(body.get('format'))}")
    missing = [key for key in KEYS if key not in body]
    extra = sorted(str(key) for key in body if key not in KEYS)
    if missing or extra:
        raise _Bad(f"keys do not fit: missing {missing}, unexpected {_shown(extra)}")
    if not _is_int(body["step"]):
        raise _Bad(f"step is {_shown(body['step'])}, not an int")
    if not isinstance(body["failed"], bool):
        raise _Bad(f"failed is {_shown(body['failed'])}, not a bool")
    for section in ("cem", "critic"):
        if not isinstance(body[section], dict):
            raise _Bad(f"{section} is {_shown(body[section])}, not a map")
    cem_names = sorted(body["cem"], key=str)
    if cem_names != sorted(CEM_FIELDS):
        raise _Bad(f"cem arrays are {_shown(cem_names)}, expected {sorted(CEM_FIELDS)}")
    for section, name, value in _arrays(body):
        problem = _array_problem(value)
        if problem:
            raise _Bad(f"{section} {_shown(name)} {problem}")
    _record(body["pending"], "pending", PENDING_FIELDS)
    _record(body["evaluation"], "evaluation", EVALUATION_FIELDS)
    return body


def _array_problem(value: Any) -> str | None:
    """Whether ``value`` is not an encoded array (common/protocol.py) of a checkpoint's."""
    if not isinstance(value, dict) or set(value) != _ARRAY_KEYS:
        return "is not an array"
    dtype, shape, data = value["dtype"], value["shape"], value["data"]
    if dtype not in _DTYPES:
        return f"has dtype {_shown(dtype)}, not one of {sorted(_DTYPES)}"
    if not isinstance(shape, list) or not all(_is_int(size) and size >= 0 for size in shape):
        return f"has shape {_shown(shape)}, not a list of sizes"
    if not isinstance(data, bytes) or len(data) != math.prod(shape) * _DTYPES[dtype]:
        return "has data that does not fit its shape"
    return None


def _arrays(body: dict[str, Any]) -> list[tuple[str, str, Any]]:
    """(section, name, encoded array) of every array, CEM then critic, in name order."""
    return [(section, name, body[section][name])
            for section in ("cem", "critic") for name in sorted(body[section], key=str)]


def _record(value: Any, what: str, names: tuple[str, ...]) -> None:
    """None, or a map of exactly ``names`` of numbers (which ones _state checks)."""
    if value is None:
        return
    if not isinstance(value, dict):
        raise _Bad(f"{what} is {_shown(value)}, not a map")
    if set(value) != set(names):
        missing = [name for name in names if name not in value]
        extra = sorted(str(name) for name in value if name not in names)
        raise _Bad(f"{what} fields do not fit: missing {missing}, unexpected {_shown(extra)}")
    for name in names:
        if not isinstance(value[name], int | float) or isinstance(value[name], bool):
            raise _Bad(f"{what} {name} is {_shown(value[name])}, not a number")


def config_of(stored: object) -> RunConfig | None:
    """The RunConfig a checkpoint was taken of. One written before the experiment's
    parameters were part of the config has none: it is of the default parameters."""
    if not isinstance(stored, dict):
        return None
    try:
        return RunConfig(**stored)
    except Exception:  # any wrong field, of any type: not this config
        return None


# -- the state -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Table:
    """What one array of a fresh run is: its dtype and shape, and whether it starts at +inf."""

    dtype: np.dtype
    shape: tuple[int, ...]
    starts_infinite: bool


@functools.lru_cache(maxsize=32)
def _layout(variant: str, parameters: Parameters) -> dict[str, dict[str, _Table]]:
    """{"cem": ..., "critic": ...} name -> _Table of a fresh run of the variant and parameters
    (the seed, sensing mode and generations change no array's dtype or shape)."""
    spec = variant_spec(variant)
    shapes = state_shapes(parameters.domain, parameters.cem)
    # The alphas start at initial_alpha; the members are draws, finite (only their dtypes and
    # shapes matter here, zeros stand for them).
    cem = {name: np.full(shapes[name], float(parameters.cem.initial_alpha))
           if name.endswith("_alpha") else np.zeros(shapes[name]) for name in CEM_FIELDS}
    fresh = table_layouts.fresh_tables(spec, parameters)
    arrays = {"cem": cem, "critic": table_layouts.named_tables(spec, parameters, fresh)}
    return {section: {name: _Table(array.dtype, array.shape, bool(np.isposinf(array).any()))
                      for name, array in named.items()}
            for section, named in arrays.items()}


def _state(body: dict[str, Any], config: RunConfig) -> RunState:
    layout = _layout(config.variant, config.parameters)
    names = sorted(body["critic"], key=str)
    expected = sorted(layout["critic"])
    if names != expected:
        missing = sorted(set(expected) - set(names), key=str)
        extra = sorted(str(name) for name in set(names) - set(expected))
        raise _Bad(f"critic tables do not fit {config.variant}: missing {missing}, "
                   f"unexpected {_shown(extra)}")
    step, failed = body["step"], body["failed"]
    generations = config.generations
    if not 0 <= step <= generations + 1:
        raise _Bad(f"step {step} is outside 0..{generations + 1}")
    arrays: dict[str, dict[str, np.ndarray]] = {"cem": {}, "critic": {}}
    for section, name, value in _arrays(body):
        table = layout[section][name]
        try:
            array = decode_array(value, name, table.dtype.name, table.shape)
        except ProtocolError as error:
            raise _Bad(f"{section} {error}") from None
        arrays[section][name] = array
    # A failed run never steps again, and its last apply may have stopped half way: only
    # the values of its arrays are checked, not their agreement with its step.
    latest = max(0, generations - 1) if failed else max(0, min(step, generations) - 1)
    for section, named in arrays.items():
        for name, array in named.items():
            problem = _value_problem(name, array, layout[section][name], latest, config)
            if problem:
                raise _Bad(f"{section} {name} {problem}")
    for name, array in arrays["critic"].items():
        if name.endswith(".sub_log_decay"):
            # mu_j is the key's M at sub-critic j's last update, and M only falls since.
            key_decay = arrays["critic"][name.removesuffix("sub_log_decay") + "log_decay"]
            if not (array >= key_decay[..., None]).all():
                raise _Bad(f"critic {name} lies below its key's log_decay")
    pending = _pending(body["pending"])
    evaluation = _evaluation(body["evaluation"])
    if not failed:
        problem = _step_problem(step, pending, evaluation, config)
        if problem:
            raise _Bad(problem)
    cem = {name: _read_only_copy(array) for name, array in arrays["cem"].items()}
    # The critic's tables are copied into fresh ones of the variant's layout.
    tables = table_layouts.tables_from_named(variant_spec(config.variant), config.parameters,
                                             arrays["critic"])
    return RunState(step=step, failed=failed, cem=CemState(**cem), critic=tables,
                    pending=pending, evaluation=evaluation)


def named_critic_tables(config: RunConfig, state: RunState) -> dict[str, np.ndarray]:
    """The state's critic tables as a checkpoint names them (copies)."""
    return table_layouts.named_tables(variant_spec(config.variant), config.parameters,
                                      state.critic)


def _value_problem(name: str, array: np.ndarray, table: _Table, latest: int,
                   config: RunConfig) -> str | None:
    """What is wrong with the values of one array, or None. Every float must be finite, but
    that a table whose fresh value is +inf (the plain critics' variances: a key never visited
    keeps p0 = inf, method §4.2, so a run of any length may hold some) may hold +inf there."""
    if array.dtype.kind in "iu":
        # the critics' clocks (g_last): generations already trained, 0 before any
        if array.size and (array.min() < 0 or array.max() > latest):
            return f"holds generations outside 0..{latest}"
        return None
    if name.endswith("_alpha"):
        # Alphas start at initial_alpha; every fit keeps them >= ALPHA_FLOOR (dirichlet_fit).
        floor = min(ALPHA_FLOOR, config.parameters.cem.initial_alpha)
        if not (np.isfinite(array).all() and (array >= floor).all()):
            return f"holds an alpha that is not finite and >= {floor:g}"
        return None
    if name.endswith("_policies"):
        if not (array >= 0.0).all() or not (array <= _POLICY_CEILING).all():
            return "holds a probability outside [0, 1]"
        return None
    field = name.rsplit(".", 1)[-1]
    if field.endswith(("variance", "weight")):
        if not (array >= 0.0).all():  # also false for NaN
            return "holds a negative or NaN value"
        if not table.starts_infinite and not np.isfinite(array).all():
            return "holds an infinite value"
        return None
    if not np.isfinite(array).all():
        return "holds a value that is not finite"
    if field.endswith("log_decay") and not (array <= 0.0).all():
        return "holds a positive log decay"  # decay factors are <= 1
    return None


def _step_problem(step: int, pending: PendingStatistics | None,
                  evaluation: EvaluationRecord | None, config: RunConfig) -> str | None:
    """Whether the statistics and the evaluation are those a run holds at ``step`` (run.py):
    generation s - 1's statistics wait for their logging episode at steps 1..G; the final
    evaluation is made by step G's apply."""
    generations = config.generations
    if (pending is not None) != (1 <= step <= generations):
        held = "holds" if pending is not None else "lacks"
        return f"{held} pending statistics at step {step} of {generations + 1}"
    done = step == generations + 1 and config.evaluation_episodes > 0
    if (evaluation is not None) != done:
        held = "holds" if evaluation is not None else "lacks"
        return f"{held} an evaluation at step {step} of {generations + 1}"
    if evaluation is not None and evaluation.episodes != config.evaluation_episodes:
        return (f"evaluation has {evaluation.episodes} episodes, the config "
                f"{config.evaluation_episodes}")
    return None


def _pending(value: dict[str, Any] | None) -> PendingStatistics | None:
    if value is None:
        return None
    for name in PENDING_FIELDS:
        number = value[name]
        if not isinstance(number, float):
            raise _Bad(f"pending {name} is {_shown(number)}, not a float")
        # trace_lambda is NaN for the variants without traces (checked in checked_state)
        if name != "trace_lambda" and not math.isfinite(number):
            raise _Bad(f"pending {name} is {number!r}")
    if value["train_seconds"] < 0.0:
        raise _Bad(f"pending train_seconds is {value['train_seconds']!r}")
    return PendingStatistics(**value)


def _evaluation(value: dict[str, Any] | None) -> EvaluationRecord | None:
    if value is None:
        return None
    episodes, mean, sd = (value[name] for name in EVALUATION_FIELDS)
    if not _is_int(episodes) or episodes < 0:
        raise _Bad(f"evaluation episodes is {_shown(episodes)}, not an int >= 0")
    for name in EVALUATION_FIELDS[1:]:
        if not isinstance(value[name], float) or not math.isfinite(value[name]):
            raise _Bad(f"evaluation {name} is {_shown(value[name])}, not a finite float")
    if sd < 0.0:
        raise _Bad(f"evaluation sd_return is {sd!r}, below 0")
    return EvaluationRecord(**value)


# -- small helpers -------------------------------------------------------------------------------


def _read_only_copy(array: np.ndarray) -> np.ndarray:
    """A copy owning its memory, read-only (so CemState keeps it without copying again)."""
    copy = array.copy()
    copy.flags.writeable = False
    return copy


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _same_float(first: float, second: float) -> bool:
    return first == second or (math.isnan(first) and math.isnan(second))


def _shown(value: object, limit: int = 60) -> str:
    """A value as a fault names it: short, one line, and never raising (a repr of a deeply
    nested list would)."""
    if value is None or isinstance(value, bool | int | float):
        text = repr(value)
    elif isinstance(value, str | bytes):
        text = repr(value[:limit])
    elif isinstance(value, list) and all(isinstance(item, str) for item in value):
        text = repr([item[:limit] for item in value[:8]])
    else:
        length = f" of length {len(value)}" if isinstance(value, list | dict) else ""
        text = f"a {type(value).__name__}{length}"
    return _line(text[:limit] + ("..." if len(text) > limit else ""))


def _reason(error: BaseException) -> str:
    return f"{type(error).__name__}: {error}" if str(error) else type(error).__name__


def _line(text: str) -> str:
    """``text`` as one line of at most 300 characters."""
    text = " ".join(text.split())
    return text if len(text) <= 300 else text[:297] + "..."
