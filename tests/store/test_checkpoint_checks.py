"""Checkpoints are checked before they are believed (coordinator/store/checkpoint_checks.py):
hand-made damage of every kind is refused with one clean line, honest checkpoints of every
variant load and dump back to the same bytes, and the state digest ignores timing only."""

from __future__ import annotations

import dataclasses
import math
import random

import msgpack
import numpy as np
import pytest

from bfc.common.errors import RunStateError
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.critics import variant_names
from bfc.coordinator.critics.critic_tables import named_tables
from bfc.coordinator.run import Run
from bfc.coordinator.store.checkpoint_checks import KEYS, PENDING_FIELDS, state_digest
from tests.support.checkpoints import (
    GENERATIONS,
    array_of,
    blob_of,
    config_of,
    packed,
    stepped,
    unpacked,
    with_array,
)

PLAIN, ENSEMBLE = "stepwise", "bidi_ens_td_lambda"
MID = 2  #: a step with pending statistics (generation 1's, waiting for its logging episode)
END = GENERATIONS + 1  #: the finished run's step: evaluation made, nothing pending


def refused(blob: object, variant: str = PLAIN, match: str = "") -> str:
    """The message with which the checkpoint ``blob`` of run 7 is refused."""
    with pytest.raises(RunStateError) as caught:
        checkpoint.load(7, config_of(variant), blob)  # type: ignore[arg-type]
    message = str(caught.value)
    assert message.startswith("run 7: checkpoint "), message
    assert "\n" not in message and len(message) <= 300, message
    assert match in message, message
    return message


def body(variant: str = PLAIN, step: int = MID) -> dict:
    return unpacked(blob_of(variant, step))


# -- damaged bytes --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_random_bytes_are_refused(seed: int) -> None:
    noise = random.Random(seed).randbytes(random.Random(seed).randint(0, 3000))
    refused(noise)


@pytest.mark.parametrize("fraction", [0.0, 0.001, 0.3, 0.999])
def test_truncated_bytes_are_refused(fraction: float) -> None:
    blob = blob_of(PLAIN, MID)
    refused(blob[: int(len(blob) * fraction)], match="damaged")


def test_bytes_after_the_end_and_what_is_not_bytes_are_refused() -> None:
    refused(blob_of(PLAIN, MID) + b"\x00", match="bytes after its end")
    refused(None, match="not bytes")
    refused(b"\x91" * 5000, match="nested too deeply")
    refused(b"\xc1", match="damaged")


@pytest.mark.parametrize("value", [[1, 2], 3, "checkpoint", None, b"x", 1.5, True])
def test_msgpack_that_is_not_a_map_is_refused(value: object) -> None:
    refused(msgpack.packb(value, use_bin_type=True), match="not a map")


@pytest.mark.parametrize("key", KEYS)
def test_a_map_missing_any_key_is_refused(key: str) -> None:
    damaged = body()
    del damaged[key]
    refused(packed(damaged), match="format" if key == "format" else f"missing ['{key}']")


def test_an_unknown_key_or_format_is_refused() -> None:
    damaged = body()
    damaged["extra"] = 1
    refused(packed(damaged), match="unexpected ['extra']")
    for format_ in (2, True, 1.0, "1"):
        damaged = body()
        damaged["format"] = format_
        refused(packed(damaged), match="unknown format")


# -- the config and the arrays' layout ----------------------------------------------------


def test_another_config_is_refused() -> None:
    with pytest.raises(RunStateError, match="run 7: checkpoint belongs to another config"):
        checkpoint.load(7, config_of(PLAIN, seed=4), blob_of(PLAIN, MID))
    damaged = body()
    damaged["config"] = {"variant": PLAIN, "seed": [1], "parameters": {"nope": {}}}
    refused(packed(damaged), match="another config")
    refused(blob_of(ENSEMBLE, MID), variant=PLAIN, match="another config")


def test_a_wrong_dtype_is_refused() -> None:
    damaged = body()
    refused(with_array(damaged, "cem", "move_alpha",
                       array_of(damaged, "cem", "move_alpha").astype(np.float32)),
            match="dtype 'float32'")
    damaged = body()
    refused(with_array(damaged, "critic", "move_variance",
                       array_of(damaged, "critic", "move_variance").view(np.int64)),
            match="expected float64")


def test_a_wrong_shape_is_refused() -> None:
    damaged = body()
    refused(with_array(damaged, "cem", "move_policies",
                       array_of(damaged, "cem", "move_policies")[:, :-1]), match="shape")
    damaged = body(ENSEMBLE)
    refused(with_array(damaged, "critic", "u.sub_value",
                       array_of(damaged, "critic", "u.sub_value").reshape(4, 8000)),
            variant=ENSEMBLE, match="shape")
    damaged = body()
    damaged["cem"]["move_alpha"]["data"] += b"\x00" * 8
    refused(packed(damaged), match="does not fit its shape")


@pytest.mark.parametrize("variant", [PLAIN, ENSEMBLE])
def test_a_missing_or_an_extra_critic_table_is_refused(variant: str) -> None:
    damaged = body(variant)
    name = sorted(damaged["critic"])[0]
    del damaged["critic"][name]
    refused(packed(damaged), variant, match=f"missing ['{name}']")
    damaged = body(variant)
    damaged["critic"]["spare_value"] = damaged["critic"][name]
    refused(packed(damaged), variant, match="unexpected ['spare_value']")
    damaged = body(variant)
    del damaged["cem"]["target_alpha"]
    refused(packed(damaged), variant, match="cem arrays")


def test_no_critic_has_no_tables() -> None:
    damaged = body("no_critic")
    damaged["critic"]["move_value"] = body()["critic"]["move_value"]
    refused(packed(damaged), "no_critic", match="unexpected ['move_value']")


# -- the values ---------------------------------------------------------------------------


@pytest.mark.parametrize("value, match", [
    (math.nan, "alpha"), (math.inf, "alpha"), (-math.inf, "alpha"), (0.0, "alpha"),
    (-1.0, "alpha"), (5e-324, "alpha"),
])
def test_an_alpha_that_is_not_positive_and_finite_is_refused(value: float, match: str) -> None:
    damaged = body()
    alpha = array_of(damaged, "cem", "target_alpha")
    alpha[3, 79, 2] = value
    refused(with_array(damaged, "cem", "target_alpha", alpha), match=match)


@pytest.mark.parametrize("value", [math.nan, math.inf, -0.5, 1.5])
def test_a_policy_that_is_not_a_probability_is_refused(value: float) -> None:
    damaged = body()
    policies = array_of(damaged, "cem", "move_policies")
    policies[0, 0, 0, 0] = value
    refused(with_array(damaged, "cem", "move_policies", policies), match="[0, 1]")


@pytest.mark.parametrize("variant, name", [
    (PLAIN, "move_value"), (ENSEMBLE, "u.sub_value"), (ENSEMBLE, "move_q.weight"),
    (ENSEMBLE, "target_combined.log_decay"), ("trajwise_kalman", "target_variance"),
])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_critic_table_that_is_not_finite_is_refused(variant: str, name: str,
                                                      value: float) -> None:
    damaged = body(variant)
    table = array_of(damaged, "critic", name)
    table.flat[-1] = value
    refused(with_array(damaged, "critic", name, table), variant, match=name)


def test_plain_variances_may_be_infinite_where_they_start_so() -> None:
    # A key never visited keeps its initial +inf (method §4.2): legitimate at any step.
    honest = body(PLAIN, END)
    variance = array_of(honest, "critic", "move_variance")
    assert np.isposinf(variance).any()
    variance[np.isfinite(variance)] = np.inf
    run = checkpoint.load(7, config_of(PLAIN), with_array(honest, "critic", "move_variance",
                                                           variance))
    named = named_tables(run.variant, run.parameters, run.critic_tables)
    assert np.isposinf(named["move_variance"]).all()
    for value in (math.nan, -math.inf, -1.0):
        damaged = body(PLAIN, END)
        variance = array_of(damaged, "critic", "target_variance")
        variance[1, 2] = value
        refused(with_array(damaged, "critic", "target_variance", variance),
                match="negative or NaN")


@pytest.mark.parametrize("name, value, match", [
    ("move_q.sub_weight", -1.0, "negative"),
    ("u.log_decay", 0.5, "positive log decay"),
    ("move_q.sub_log_decay", -1e9, "below its key's log_decay"),
    ("target_q.last_generation", MID, "outside 0..1"),
    ("target_q.last_generation", -1, "outside 0..1"),
])
def test_an_ensemble_table_out_of_its_range_is_refused(name: str, value: float,
                                                       match: str) -> None:
    damaged = body(ENSEMBLE)
    table = array_of(damaged, "critic", name)
    table.flat[17] = value
    refused(with_array(damaged, "critic", name, table), ENSEMBLE, match=match)


def test_a_plain_clock_ahead_of_the_step_is_refused() -> None:
    damaged = body(PLAIN, 1)
    clock = array_of(damaged, "critic", "move_last_generation")
    clock[0, 0] = 1  # at step 1 only generation 0 has been trained
    refused(with_array(damaged, "critic", "move_last_generation", clock), match="outside 0..0")


# -- step, pending, evaluation ------------------------------------------------------------


@pytest.mark.parametrize("step", [-1, GENERATIONS + 2, 2**64 - 1])
def test_a_step_out_of_range_is_refused(step: int) -> None:
    damaged = body()
    damaged["step"] = step
    refused(packed(damaged), match=f"step {step} is outside 0..{GENERATIONS + 1}")


@pytest.mark.parametrize("step", [True, 1.0, "2", None])
def test_a_step_that_is_not_an_int_is_refused(step: object) -> None:
    damaged = body()
    damaged["step"] = step
    refused(packed(damaged), match="not an int")


def test_failed_must_be_a_bool() -> None:
    damaged = body()
    damaged["failed"] = 0
    refused(packed(damaged), match="failed is 0, not a bool")


@pytest.mark.parametrize("field", PENDING_FIELDS)
def test_pending_with_a_missing_field_is_refused(field: str) -> None:
    damaged = body()
    del damaged["pending"][field]
    refused(packed(damaged), match=f"missing ['{field}']")


@pytest.mark.parametrize("field, value, match", [
    ("mean_fitness", math.nan, "mean_fitness is nan"),
    ("best_return", math.inf, "best_return is inf"),
    ("train_seconds", -1.0, "train_seconds is -1.0"),
    ("mean_return", 1, "not a float"),
    ("best_fitness", "1.0", "not a number"),
    ("trace_lambda", math.nan, "trace_lambda is nan, expected 0.9999"),
])
def test_pending_with_a_wrong_value_is_refused(field: str, value: object, match: str) -> None:
    damaged = body("sarsa_td_lambda")
    damaged["pending"][field] = value
    refused(packed(damaged), "sarsa_td_lambda", match=match)


def test_trace_lambda_is_nan_exactly_for_the_variants_without_one() -> None:
    assert math.isnan(body(PLAIN)["pending"]["trace_lambda"])
    damaged = body(PLAIN)
    damaged["pending"]["trace_lambda"] = 1.0
    refused(packed(damaged), match="trace_lambda is 1.0, expected nan")


def test_pending_statistics_must_fit_the_step() -> None:
    damaged = body(PLAIN, 0)
    damaged["pending"] = body(PLAIN, MID)["pending"]
    refused(packed(damaged), match="holds pending statistics at step 0")
    damaged = body(PLAIN, MID)
    damaged["pending"] = None
    refused(packed(damaged), match="lacks pending statistics at step 2")


@pytest.mark.parametrize("field, value, match", [
    ("mean_return", math.nan, "mean_return is nan"),
    ("sd_return", math.inf, "sd_return is inf"),
    ("sd_return", -0.5, "below 0"),
    ("episodes", -1, "not an int >= 0"),
    ("episodes", 2.0, "not an int"),
    ("episodes", 5, "has 5 episodes"),
])
def test_an_evaluation_with_a_wrong_value_is_refused(field: str, value: object,
                                                     match: str) -> None:
    damaged = body(PLAIN, END)
    damaged["evaluation"][field] = value
    refused(packed(damaged), match=match)


def test_the_evaluation_must_fit_the_step() -> None:
    damaged = body(PLAIN, MID)
    damaged["evaluation"] = body(PLAIN, END)["evaluation"]
    refused(packed(damaged), match="holds an evaluation at step 2")
    damaged = body(PLAIN, END)
    damaged["evaluation"] = None
    refused(packed(damaged), match="lacks an evaluation")
    damaged = body(PLAIN, END)
    del damaged["evaluation"]["sd_return"]
    refused(packed(damaged), match="missing ['sd_return']")


def test_a_failed_run_is_not_held_to_its_step() -> None:
    # A failed run never steps again, and its last apply may have stopped half way.
    damaged = body(PLAIN, MID)
    damaged["failed"], damaged["pending"] = True, None
    run = checkpoint.load(7, config_of(PLAIN), packed(damaged))
    assert run.failed and run.finished


# -- honest checkpoints ---------------------------------------------------------------------


@pytest.mark.parametrize("variant", variant_names())
def test_every_honest_checkpoint_of_every_variant_loads(variant: str) -> None:
    config = config_of(variant)
    run = Run(1, config)
    while True:
        blob = checkpoint.dump(run)
        assert checkpoint.dump(checkpoint.load(1, config, blob)) == blob, run.step
        if run.finished:
            break
        stepped(run, 1)


@pytest.mark.parametrize("variant", [PLAIN, ENSEMBLE])
@pytest.mark.parametrize("step", [0, MID, END])
def test_dump_load_dump_is_byte_identical(variant: str, step: int) -> None:
    blob = blob_of(variant, step)
    assert checkpoint.dump(checkpoint.load(1, config_of(variant), blob)) == blob


# -- the state digest -----------------------------------------------------------------------


@pytest.mark.parametrize("variant", [PLAIN, ENSEMBLE])
def test_two_computations_of_one_span_have_one_digest(variant: str) -> None:
    start = blob_of(variant, 1)
    first = stepped(checkpoint.load(1, config_of(variant), start), 2)
    second = stepped(checkpoint.load(1, config_of(variant), start), 2)
    # Their timings differ (or are made to): the digest does not see them.
    slower = dataclasses.replace(second.state().pending, train_seconds=123.0)
    second._pending = slower
    first_blob, second_blob = checkpoint.dump(first), checkpoint.dump(second)
    assert first_blob != second_blob
    assert state_digest(first_blob) == state_digest(second_blob)
    assert state_digest(first_blob) != state_digest(start)


@pytest.mark.parametrize("section, name", [
    ("cem", "move_policies"), ("cem", "target_alpha"), ("critic", "move_value"),
    ("critic", "target_last_generation"),
])
def test_one_array_element_changes_the_digest(section: str, name: str) -> None:
    blob = blob_of(PLAIN, MID)
    damaged = unpacked(blob)
    array = array_of(damaged, section, name)
    array.flat[array.size // 2] += 1
    assert state_digest(with_array(damaged, section, name, array)) != state_digest(blob)


@pytest.mark.parametrize("key, change", [
    ("step", lambda body: body.update(step=body["step"] + 1)),
    ("failed", lambda body: body.update(failed=True)),
    ("pending", lambda body: body["pending"].update(mean_return=0.125)),
    ("evaluation", lambda body: body.update(evaluation={"episodes": 2, "mean_return": 0.0,
                                                        "sd_return": 0.0})),
    ("array name", lambda body: body["critic"].update(
        spare_value=body["critic"].pop("move_value"))),
])
def test_every_other_part_of_the_state_changes_the_digest(key: str, change) -> None:
    blob = blob_of(PLAIN, MID)
    changed = unpacked(blob)
    change(changed)
    assert state_digest(packed(changed)) != state_digest(blob), key


def test_the_digest_is_a_fixed_function_of_the_state() -> None:
    # The same in every process (no hash(), no dict order): a known answer of a tiny state.
    def array(values: list, dtype: str) -> dict:
        return {"dtype": dtype, "shape": [len(values)],
                "data": np.array(values, dtype).tobytes()}
    body = {"format": 1, "config": {}, "step": 2, "failed": False,
            "cem": {name: array([0.5, 1.0], "float64") for name in
                    ("move_alpha", "target_alpha", "move_policies", "target_policies")},
            "critic": {"move_last_generation": array([0, 1], "int64")},
            "pending": dict.fromkeys(PENDING_FIELDS, 0.25),
            "evaluation": None}
    digest = state_digest(packed(body))
    body["pending"]["train_seconds"] = 9.0
    body["config"] = {"anything": 1}
    assert state_digest(packed(body)) == digest
    assert digest == "d4c7a069042f6d84143dd85e8064338a66be2ec5136a87045467ab9e861356ca"


def test_the_digest_refuses_what_is_not_a_checkpoint() -> None:
    for blob in (b"", b"\xc1", msgpack.packb([1]), blob_of(PLAIN, MID)[:-1]):
        with pytest.raises(RunStateError, match="^checkpoint "):
            state_digest(blob)
    damaged = body()
    damaged["critic"]["move_value"]["data"] = b"short"
    with pytest.raises(RunStateError, match="does not fit its shape"):
        state_digest(packed(damaged))
