"""Plain records shared by the run state machine, the storage and the CLI."""

from __future__ import annotations

from dataclasses import dataclass, field

from bfc.common.parameters import Parameters


@dataclass(frozen=True)
class RunConfig:
    """What a run is a function of (with its code version).

    ``parameters`` may also be given in :meth:`Parameters.to_dict`'s form (what
    ``dataclasses.asdict`` of a RunConfig holds, as stored configs and checkpoints do): it is
    turned into Parameters, validated, so ``RunConfig(**asdict(config)) == config``.
    """

    variant: str  #: critic variant CLI name (method §4.4)
    seed: int  #: root seed; every random draw of the run derives from it
    sensing: int  #: sensing mode code (bfc.common.constants.SENSING_MODES)
    generations: int  #: number of generations G (method §5: 6000)
    #: episodes of the final evaluation: teams of fresh samples of the final distributions
    evaluation_episodes: int = 100
    #: the domain, CEM and critic parameters (common/parameters.py); docs/method.md's by default
    parameters: Parameters = field(default_factory=Parameters)

    def __post_init__(self) -> None:
        parameters = self.parameters
        if isinstance(parameters, dict):
            parameters = Parameters.from_dict(parameters)
        if not isinstance(parameters, Parameters):
            raise TypeError(f"parameters must be Parameters, got {type(parameters).__name__}")
        object.__setattr__(self, "parameters", parameters.validate())


@dataclass(frozen=True)
class GenerationRecord:
    """One row of the ``generations`` table (all deterministic but ``train_seconds``)."""

    generation: int
    score: float  #: G of the logging episode (method §3), the paper's logged score
    trace_lambda: float | None
    mean_fitness: float  #: mean over the 400 policy fitnesses of the generation
    best_fitness: float
    mean_return: float  #: mean team score G of the 50 training episodes
    best_return: float
    critic_f: float | None  #: rover 0's moving critic F of the logging trajectory
    critic_error: float | None  #: (critic_f - score) ** 2
    train_seconds: float  #: coordinator time spent on this generation (wall clock)


@dataclass(frozen=True)
class EvaluationRecord:
    """The final multi-episode evaluation of a run (method §5's stronger score)."""

    episodes: int
    mean_return: float
    sd_return: float  #: sample standard deviation of the episodes' G
