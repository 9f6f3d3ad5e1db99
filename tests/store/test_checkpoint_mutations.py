"""Mutated real checkpoints: ``checkpoint.load`` either gives a Run or raises RunStateError,
never anything else, and a Run it gives is sane: it takes its next step, and its checkpoint
after that loads again. Mutations act on the bytes (flip, delete, insert, around the map's
keys as well as anywhere) and on the decoded values (replace, delete or add one, or poke a
special number into an array), re-packed."""

from __future__ import annotations

import re
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given
from hypothesis import strategies as st

from bfc.common.errors import RunStateError
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.run import Run
from bfc.coordinator.store.checkpoint_checks import state_digest
from tests.support.checkpoints import (
    GENERATIONS,
    blob_of,
    config_of,
    packed,
    stepped,
    unpacked,
)
from tests.support.examples import examples

#: (variant, step): a plain critic (its variances partly +inf) mid-run and finished, and an
#: ensemble mid-run
CHECKPOINTS = [("stepwise", 2), ("stepwise", GENERATIONS + 1), ("sarsa_ens_td_lambda", 1)]
SETTINGS = examples(100, suppress_health_check=[HealthCheck.too_slow,
                                                HealthCheck.data_too_large])


def outcome(variant: str, blob: bytes) -> Run | None:
    """The Run ``blob`` loads as, or None if refused; fails the test on anything else, or if
    the Run cannot step and checkpoint again."""
    config = config_of(variant)
    try:
        run = checkpoint.load(1, config, blob)
    except RunStateError as error:
        message = str(error)
        assert message.startswith("run 1: checkpoint ") and "\n" not in message, message
        return None
    assert isinstance(run, Run)
    stepped(run, 1)
    again = checkpoint.dump(run)
    assert checkpoint.dump(checkpoint.load(1, config, again)) == again
    return run


def digest_or_refusal(blob: bytes) -> None:
    try:
        assert len(state_digest(blob)) == 64
    except RunStateError as error:
        assert str(error).startswith("checkpoint ") and "\n" not in str(error)


def hot_spots(blob: bytes) -> list[int]:
    """Offsets of the map's structure: keys, array headers, the small maps at either end."""
    keys = rb"format|config|step|failed|cem|critic|pending|evaluation|dtype|shape|data|_"
    return [match.start() for match in re.finditer(keys, blob)] + [0, len(blob) - 1]


@st.composite
def byte_mutations(draw: st.DrawFn) -> tuple[str, bytes]:
    variant, step = draw(st.sampled_from(CHECKPOINTS))
    blob = bytearray(blob_of(variant, step))
    spots = hot_spots(bytes(blob))
    for _ in range(draw(st.integers(1, 3))):
        position = draw(st.one_of(
            st.integers(0, len(blob) - 1),
            st.builds(lambda spot, offset: spot + offset, st.sampled_from(spots),
                      st.integers(-12, 12)),
        ))
        position = min(max(position, 0), len(blob) - 1)
        kind = draw(st.sampled_from(["flip", "delete", "insert"]))
        if kind == "flip":
            blob[position] ^= draw(st.integers(1, 255))
        elif kind == "delete":
            del blob[position:position + draw(st.integers(1, 16))]
        else:
            blob[position:position] = draw(st.binary(min_size=1, max_size=16))
        if not blob:
            break
    return variant, bytes(blob)


@given(byte_mutations())
@SETTINGS
def test_mutated_bytes_load_or_are_refused_cleanly(mutation: tuple[str, bytes]) -> None:
    variant, blob = mutation
    outcome(variant, blob)
    digest_or_refusal(blob)


def paths(value: object, prefix: tuple = ()) -> list[tuple]:
    """Every place in a decoded checkpoint (map keys and list indices), arrays' data too."""
    found = [prefix]
    if isinstance(value, dict):
        for key, item in value.items():
            found += paths(item, (*prefix, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            found += paths(item, (*prefix, index))
    return found


SCALARS = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats()
           | st.text(max_size=8) | st.binary(max_size=16))
VALUES = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=3)
                      | st.dictionaries(st.text(max_size=6), inner, max_size=3), max_leaves=6)
#: what a poke writes into one element of an array (8 bytes)
SPECIALS = [struct.pack("<d", value) for value in
            (np.nan, np.inf, -np.inf, -1.0, 0.0, -0.0, 1.5, 1e308, 5e-324, 1e-300)] + [
    struct.pack("<q", value) for value in (-1, 2**62, 2**63 - 1, 3, GENERATIONS + 1)]


@st.composite
def value_mutations(draw: st.DrawFn) -> tuple[str, bytes]:
    variant, step = draw(st.sampled_from(CHECKPOINTS))
    body = unpacked(blob_of(variant, step))
    for _ in range(draw(st.integers(1, 2))):
        places = paths(body)
        *parents, last = draw(st.sampled_from(places[1:]))
        parent = body
        for key in parents:
            parent = parent[key]
        kind = draw(st.sampled_from(["replace", "delete", "add", "poke"]))
        if kind == "poke" and last == "data" and len(parent[last]) >= 8:
            data = bytearray(parent[last])
            at = 8 * draw(st.integers(0, len(data) // 8 - 1))
            data[at:at + 8] = draw(st.sampled_from(SPECIALS))
            parent[last] = bytes(data)
        elif kind == "delete" and isinstance(parent, dict):
            del parent[last]
        elif kind == "add" and isinstance(parent, dict):
            parent[draw(st.text(max_size=12) | st.binary(max_size=4))] = draw(VALUES)
        else:
            parent[last] = draw(VALUES)
    return variant, packed(body)


@given(value_mutations())
@SETTINGS
def test_mutated_values_load_or_are_refused_cleanly(mutation: tuple[str, bytes]) -> None:
    variant, blob = mutation
    outcome(variant, blob)
    digest_or_refusal(blob)


@pytest.mark.parametrize("variant, step", CHECKPOINTS)
def test_the_unmutated_checkpoints_load(variant: str, step: int) -> None:
    assert outcome(variant, blob_of(variant, step)) is not None
