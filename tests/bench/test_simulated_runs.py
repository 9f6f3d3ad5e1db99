"""The scale simulation's stand-in runs (bench/simulated_runs.py) go through the real checks:
a span computed with the stand-in verifies (coordinator/service/span_checks.py) and a changed
row does not; its checkpoints are real-sized and load through the real checkpoint checks; the
real steps come back after the ``with`` block."""

from __future__ import annotations

from bench import simulated_runs
from bfc.common import run_protocol as rp
from bfc.coordinator import generation
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.service import rollout_threads
from bfc.coordinator.service.span_checks import Span, verify
from bfc.coordinator.store.run_config import config_to_json

VARIANT = "stepwise"


def _span(run: Run, start: int) -> tuple[Span, bytes]:
    start_state = None
    rows = []
    while not run.finished:
        if run.step == start:
            start_state = checkpoint.dump(run)
        counted = run.step >= start  # the span's applies: from its start step on
        record = run.apply(rollout_threads.roll_out(run.next_batch()))
        if record is not None and counted:
            rows.append(rp.row_of(record))
    evaluation = [run.evaluation.episodes, run.evaluation.mean_return, run.evaluation.sd_return]
    span = Span("member", 1, "0" * 32, config_to_json(run.config), start, start_state, rows,
                run.step, None, checkpoint.dump_final(run), evaluation)
    return span, start_state


def test_a_stand_in_span_verifies_and_a_changed_row_does_not() -> None:
    real_advance = generation.advance
    config = RunConfig(VARIANT, 3, 0, 12, 5)
    fresh_size = len(checkpoint.dump(Run(1, config)))
    with simulated_runs.installed({VARIANT: 0.0}):
        span, start_state = _span(Run(1, config), 4)
        assert len(span.rows) == 12 + 1 - 4  # generations 3 to 11
        assert verify(span) is None
        # real-sized: the real arrays are kept (the pending statistics add a few bytes)
        assert fresh_size <= len(start_state) <= fresh_size + 1024
        assert checkpoint.load(1, config, start_state).step == 4  # the real checks pass
        span.rows[2][1] += 1.0
        assert verify(span) == f"generation {span.rows[2][0]} differs (score " \
            f"{span.rows[2][1] - 1.0}, reported {span.rows[2][1]})"
    assert generation.advance is real_advance


def test_the_stand_in_sleeps_the_calibrated_time() -> None:
    with simulated_runs.installed({VARIANT: 0.02}):
        assert simulated_runs.sleep_seconds(VARIANT) == 0.02
    with simulated_runs.installed({VARIANT: 0.02}, verify_seconds={VARIANT: 0.01},
                                  owner_seconds=0.5):
        assert simulated_runs.sleep_seconds(VARIANT) == 0.5  # the first coordinator's own run
