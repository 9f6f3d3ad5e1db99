"""One run of the experiment: a thin handle on its current :class:`RunState`.

The state is data (coordinator/run_state.py) and a step is a function of it
(coordinator/generation.py: :func:`~bfc.coordinator.generation.batch_for` says what to roll
out, :func:`~bfc.coordinator.generation.advance` consumes what came back). A :class:`Run` holds
the run's id and config, which never change, and its current state, the one field that does:
``next_batch()`` and ``apply(trajectories)`` alternate, G + 1 times for a run of G generations.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from bfc.common.parameters import DomainParameters, Parameters
from bfc.common.protocol import Batch
from bfc.common.trajectories import Trajectories
from bfc.coordinator import generation
from bfc.coordinator.critics import VariantSpec, variant
from bfc.coordinator.critics.critic_tables import CriticTables
from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord, RunConfig
from bfc.coordinator.run_state import RunState
from bfc.coordinator.science import cem
from bfc.coordinator.science.pieces import Split


class Run:
    """The run ``run_id`` of ``config``, at its current state."""

    def __init__(self, run_id: int, config: RunConfig, state: RunState | None = None) -> None:
        self.run_id = run_id
        self.config = config
        #: the variant's row of the registry (critics/registry.py)
        self.variant: VariantSpec = variant(config.variant)
        self._state = generation.initial_state(config) if state is None else state

    # -- state ------------------------------------------------------------------------------

    def state(self) -> RunState:
        """The run's state between two steps (not while an apply is running). It is the
        run's own: the next :meth:`apply` trains its critic tables in place."""
        return self._state

    @classmethod
    def from_state(cls, run_id: int, config: RunConfig, state: RunState) -> Run:
        """The run of ``config`` continued from ``state`` (what :meth:`state` returned)."""
        return cls(run_id, config, state)

    @property
    def parameters(self) -> Parameters:
        """The run's domain, CEM and critic parameters (config.parameters)."""
        return self.config.parameters

    @property
    def domain(self) -> DomainParameters:
        return self.config.parameters.domain

    @property
    def step(self) -> int:
        return self._state.step

    @step.setter
    def step(self, value: int) -> None:
        """Move the run to another step, its state otherwise kept (kept for the callers that
        set ``run.step`` to fake a finished run; a step is otherwise made only by apply)."""
        self._state = replace(self._state, step=value)

    @property
    def failed(self) -> bool:
        """Whether the run cannot go on (a batch failed on every worker that tried it)."""
        return self._state.failed

    def fail(self) -> None:
        """Mark the run failed: it is finished, and never steps again."""
        self._state = replace(self._state, failed=True)

    @property
    def evaluation(self) -> EvaluationRecord | None:
        """The final evaluation, once the last step has been applied."""
        return self._state.evaluation

    @property
    def cem_state(self) -> cem.CemState:
        return self._state.cem

    @property
    def critic_tables(self) -> CriticTables:
        """The critic tables in their working layout (critics/critic_tables.py)."""
        return self._state.critic

    @property
    def finished(self) -> bool:
        return generation.is_finished(self.config, self._state)

    @property
    def generations_done(self) -> int:
        """Generations whose row is complete (logged score known)."""
        return min(max(0, self.step - 1), self.config.generations)

    # -- what to roll out --------------------------------------------------------------------

    def batch_id(self) -> str:
        return f"{self.run_id}:{self.step}"

    def next_batch(self) -> Batch:
        """The batch of the current step. Pure: the same state always gives the same batch."""
        if self.finished:
            raise RuntimeError(f"run {self.run_id} is finished")
        return generation.batch_for(self.config, self._state, self.batch_id())

    def logging_draws(self, generation_index: int) -> tuple[np.ndarray, np.ndarray]:
        """See :func:`bfc.coordinator.generation.logging_draws`."""
        return generation.logging_draws(self.config, generation_index)

    def logging_team(self) -> tuple[np.ndarray, np.ndarray, int]:
        """See :func:`bfc.coordinator.generation.logging_team`."""
        return generation.logging_team(self.config, self._state)

    def expected_episodes(self) -> int:
        return generation.expected_episodes(self.config, self._state)

    # -- what came back ----------------------------------------------------------------------

    def apply(self, trajectories: Trajectories,
              split: Split | None = None) -> GenerationRecord | None:
        """Consume the current step's trajectories; return the finished generation's row
        (see :func:`bfc.coordinator.generation.advance`)."""
        advanced = generation.advance(self.config, self._state, trajectories, split,
                                      self.run_id)
        self._state = advanced.state
        return advanced.generation
