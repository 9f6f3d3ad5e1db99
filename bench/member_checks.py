"""What verifying joined coordinators costs the first one (coordinator/service/span_checks.py).

A checked span is computed again from its start checkpoint on the first coordinator: its cost
is the span's own compute (rollouts, critics, CEM) plus the checks (rows compared, two state
digests). This times, for each variant asked, computing a span of ``--generations`` as a
member does and verifying it as the first coordinator does, medians of ``--repeats``, and
gives the expected share of a member's work that the default policy computes again (every
span of its first PROBATION_SPANS, then CHECK_FRACTION of them), for members that close a few
or many spans. Prints JSON.

    python -m bench.member_checks [--variants stepwise,bidi_ens_td_lambda] [--generations 20]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

from bfc.common import run_protocol as rp
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.service.rollout_threads import roll_out
from bfc.coordinator.service.span_checks import (
    CHECK_FRACTION,
    PROBATION_SPANS,
    Span,
    verify,
)
from bfc.coordinator.store.run_config import config_to_json


def span_of(variant: str, generations: int, warm: int = 5) -> tuple[Span, float]:
    """A span of ``generations`` computed as a member computes it (after ``warm``
    generations), and the CPU seconds that took."""
    run = Run(1, RunConfig(variant, 0, 0, 6000, 100))
    while run.step < warm:
        run.apply(roll_out(run.next_batch()))
    start_step, start_state = run.step, checkpoint.dump(run)
    started = time.process_time()
    rows = []
    while run.step < start_step + generations:
        record = run.apply(roll_out(run.next_batch()))
        if record is not None:
            rows.append(rp.row_of(record))
    end_state = checkpoint.dump(run)
    seconds = time.process_time() - started
    span = Span("bench", 1, "0" * 32, config_to_json(run.config), start_step, start_state,
                rows, run.step, end_state)
    return span, seconds


def expected_share(spans: int) -> float:
    """The share of a member's spans the default policy checks, for ``spans`` closed."""
    checked = min(spans, PROBATION_SPANS) + max(0, spans - PROBATION_SPANS) * CHECK_FRACTION
    return checked / spans


def measure(variants: list[str], generations: int, repeats: int) -> dict:
    figures = {}
    for variant in variants:
        computed, verified = [], []
        for _ in range(repeats):
            span, seconds = span_of(variant, generations)
            started = time.process_time()
            verdict = verify(span)
            verified.append(time.process_time() - started)
            computed.append(seconds)
            assert verdict is None, verdict
        compute = statistics.median(computed) / generations * 1e3
        check = statistics.median(verified) / generations * 1e3
        figures[variant] = {"member_cpu_ms_per_generation": round(compute, 3),
                            "check_cpu_ms_per_generation": round(check, 3),
                            "check_over_compute": round(check / compute, 3)}
    return {
        "variants": figures,
        "generations_per_span": generations,
        "repeats": repeats,
        "probation_spans": PROBATION_SPANS,
        "check_fraction": CHECK_FRACTION,
        "share_of_member_work_checked": {str(n): round(expected_share(n), 4)
                                         for n in (2, 10, 50, 100, 1000)},
        "machine": platform.processor() or platform.machine(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.member_checks", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", default="stepwise,bidi_ens_td_lambda")
    parser.add_argument("--generations", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    arguments = parser.parse_args()
    print(json.dumps(measure(arguments.variants.split(","), arguments.generations,
                             arguments.repeats), indent=2))


if __name__ == "__main__":
    main()
