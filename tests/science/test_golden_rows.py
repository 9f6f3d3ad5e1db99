"""Golden digests of every variant's rows: a re-layout or a speed-up must change no number.

Each variant runs 50 generations in-process (seed 7, published sensing, a 5-episode final
evaluation); the digest covers every deterministic column of every ``generations`` row and the
evaluation, written with ``float.hex`` so that a change in the last bit shows. The digests were
recorded before the coordinator was re-laid into packages (issue 10) and must never change
unless a change of the science is intended and said so in its commit.
"""

from __future__ import annotations

import hashlib

from bfc.common.domain import rollout
from bfc.coordinator.critics import VariantSpec, variant_names
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig

GENERATIONS = 50

GOLDEN = {
    "bidi_ens_td_lambda": "f1e3e6e2bf30ca5f7820991f6273fcd64188e7c8a615e62f844e956ff4478657",
    "bidi_ens_td0": "9c8de872fafa67a7cc2531cb836ccbe1af669fa97db4c326f23208e4e5cd924d",
    "bidi_ens_td1": "a56f7140ee1269033f1c932a37adb328fca5018bcc77fe21fe7cf8a6513ae6d8",
    "bidi_td_lambda": "7c0fc76b82598054373c0727255dd84628a094b77ec75eea91cb6d9c0c31e67d",
    "sarsa_ens_td_lambda": "055e5b6901c0993dee9b481a23e9c9f004be2a878076b6a48e559d47476ae1a6",
    "sarsa_td_lambda": "d6e1649af412edc6b2fcb500b87dc14befe4af53e80c28b68585e8f68821127e",
    "adv_ens_td_lambda": "81b44693056c5be3cf6b8aec797d0e2f19c140fe27823be20cedd8bac1a446ea",
    "stepwise_ens": "7a69fb7fb02743d0608740d446d89d83c905a6d880abaa8df2090b773677adea",
    "stepwise": "e4aa53dc523b6bd205d37fa20f8b45fe2e9e7fdc17f80d9509df1c221c9f962c",
    "trajwise_kalman": "d64dcc1c48b4a3af20daf10f215258a3376bd9a05a397ed466665b0ceda4f601",
    "trajwise": "42661696236996d617551c7890ea51dc1f295f5cf28bc9723639b602c578aa2c",
    "no_critic": "8a3bf7c38648e7b1a51ddb986b686f84a5806a57666e1a77cdb503859f3be37c",
}
GOLDEN_CORRECTED = "23304826c3d14dc48c38563eb9cfa938d524ee12ea304cd18f3bdf9f2b6b3ad0"


def _text(value: float | int | None) -> str:
    if value is None:
        return "None"
    if isinstance(value, float):
        return value.hex()
    return str(value)


def rows_digest(variant: str, sensing: int = 0) -> str:
    config = RunConfig(variant, seed=7, sensing=sensing, generations=GENERATIONS,
                       evaluation_episodes=5)
    run = Run(1, config)
    digest = hashlib.sha256()
    while not run.finished:
        batch = run.next_batch()
        record = run.apply(rollout(batch.move_populations, batch.target_populations,
                                   batch.move_members, batch.target_members, batch.seeds,
                                   batch.sensing))
        if record is None:
            continue
        values = (record.generation, record.score, record.trace_lambda, record.mean_fitness,
                  record.best_fitness, record.mean_return, record.best_return, record.critic_f,
                  record.critic_error)
        digest.update(" ".join(_text(value) for value in values).encode() + b"\n")
    evaluation = run.evaluation
    assert evaluation is not None
    digest.update(" ".join(_text(value) for value in (
        evaluation.episodes, evaluation.mean_return, evaluation.sd_return)).encode())
    return digest.hexdigest()


def test_every_variant_has_a_golden_digest() -> None:
    assert sorted(GOLDEN) == sorted(variant_names())


def test_rows_match_the_golden_digest(variant: VariantSpec) -> None:
    assert rows_digest(variant.name) == GOLDEN[variant.name]


def test_corrected_sensing_rows_match_the_golden_digest() -> None:
    assert rows_digest("bidi_ens_td_lambda", sensing=1) == GOLDEN_CORRECTED

