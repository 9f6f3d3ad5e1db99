"""common/parameters.py: the defaults of docs/method.md §7, validate()'s messages, and RunConfig's
parameters."""

from __future__ import annotations

from dataclasses import asdict, replace

import pytest

from bfc.common import constants
from bfc.common.errors import RunStateError
from bfc.common.parameters import (
    CemParameters,
    CriticParameters,
    DomainParameters,
    Parameters,
)
from bfc.coordinator.run_records import RunConfig


def test_defaults_are_the_constants() -> None:
    domain, cem, critic = DomainParameters(), CemParameters(), CriticParameters()
    assert (domain.grid_rows, domain.grid_cols) == (constants.GRID_ROWS, constants.GRID_COLS)
    assert (domain.rovers, domain.pois) == (constants.N_ROVERS, constants.N_POIS)
    assert domain.coupling == constants.ROVERS_PER_CAPTURE
    assert domain.steps == constants.N_STEPS
    assert (domain.start_row, domain.start_col) == (constants.START_ROW, constants.START_COL)
    assert domain.cells == constants.N_CELLS
    assert domain.observations == constants.N_OBS
    assert domain.target_types == constants.N_TARGET_TYPES
    assert domain.draws_per_step == constants.DRAWS_PER_STEP
    assert domain.populations == constants.N_POPULATIONS
    assert (domain.move_keys, domain.target_keys) == (400, 320)
    assert cem.population == constants.POPULATION_SIZE == cem.teams
    assert (cem.elites, cem.reinserted) == (constants.N_ELITES, constants.N_REINSERTED)
    assert cem.survivors == constants.N_SURVIVORS
    assert cem.kl_weight == constants.SMOOTHING
    assert cem.initial_alpha == 1.0
    assert critic.process_noise == critic.combined_process_noise == constants.PROCESS_NOISE
    assert critic.measurement_variance == 1.0
    assert critic.lambda_constant == 10000.0
    assert Parameters().validate() == Parameters()


@pytest.mark.parametrize(
    ("parameters", "message"),
    [
        (CemParameters(elites=60), "cem.elites must be at most cem.population (50), got 60"),
        (CemParameters(population=20), "cem.elites must be at most cem.population (20), got 25"),
        (CemParameters(population=30, elites=10),
         "cem.reinserted must be at most cem.population (30), got 37"),
        (CemParameters(elites=0), "cem.elites must be at least 1, got 0"),
        (CemParameters(population=0), "cem.population must be at least 1, got 0"),
        (CemParameters(kl_weight=-1.0), "cem.kl_weight must be at least 0, got -1.0"),
        (CemParameters(initial_alpha=0.0), "cem.initial_alpha must be greater than 0, got 0.0"),
        (CemParameters(initial_alpha=float("nan")), "cem.initial_alpha must be finite"),
        (CemParameters(elites=2.5), "cem.elites must be an integer, got 2.5"),
        (CemParameters(reinserted=True), "cem.reinserted must be an integer, got True"),
        (DomainParameters(coupling=5), "domain.coupling must be at most domain.rovers (4), got 5"),
        (DomainParameters(coupling=0), "domain.coupling must be at least 1, got 0"),
        (DomainParameters(rovers=1, coupling=1), "domain.rovers must be at least 2, got 1"),
        (DomainParameters(rovers=13), "domain.rovers must be at most 12, got 13"),
        (DomainParameters(pois=0), "domain.pois must be at least 1, got 0"),
        (DomainParameters(pois=256), "domain.pois must be at most 255, got 256"),
        (DomainParameters(grid_rows=0), "domain.grid_rows must be at least 1, got 0"),
        (DomainParameters(grid_cols=-3), "domain.grid_cols must be at least 1, got -3"),
        (DomainParameters(steps=0), "domain.steps must be at least 1, got 0"),
        (CriticParameters(process_noise=-0.1), "critic.process_noise must be at least 0"),
        (CriticParameters(combined_process_noise=float("inf")),
         "critic.combined_process_noise must be finite"),
        (CriticParameters(measurement_variance=0.0),
         "critic.measurement_variance must be greater than 0, got 0.0"),
        (CriticParameters(lambda_constant=-5.0),
         "critic.lambda_constant must be greater than 0, got -5.0"),
        (CriticParameters(lambda_constant="big"), "critic.lambda_constant must be a number"),
    ],
)
def test_validate_names_the_field(parameters, message: str) -> None:
    with pytest.raises(ValueError, match="^" + message.replace("(", r"\(").replace(")", r"\)")):
        parameters.validate()
    section = {DomainParameters: "domain", CemParameters: "cem", CriticParameters: "critic"}
    whole = replace(Parameters(), **{section[type(parameters)]: parameters})
    with pytest.raises(ValueError, match="^" + message.split(" must ")[0]):
        whole.validate()


def test_valid_edges() -> None:
    CemParameters(population=1, elites=1, reinserted=1, kl_weight=0.0).validate()
    CemParameters(population=20, elites=5, reinserted=10).validate()
    DomainParameters(grid_rows=1, grid_cols=1, rovers=2, pois=1, coupling=2, steps=1).validate()
    DomainParameters(rovers=12, coupling=12).validate()
    CriticParameters(process_noise=0.0, combined_process_noise=0.0).validate()


def test_from_dict_round_trip_and_errors() -> None:
    parameters = Parameters(DomainParameters(rovers=3, coupling=3), CemParameters(population=20,
                            elites=5, reinserted=10), CriticParameters(process_noise=0.01))
    assert Parameters.from_dict(parameters.to_dict()) == parameters
    assert Parameters.from_dict({"domain": {"rovers": 3}}).domain.rovers == 3
    assert Parameters.from_dict({}) == Parameters()
    with pytest.raises(ValueError, match="unknown parameter section"):
        Parameters.from_dict({"domians": {}})
    with pytest.raises(ValueError, match=r"unknown domain parameter\(s\) \['rover'\]"):
        Parameters.from_dict({"domain": {"rover": 3}})
    with pytest.raises(ValueError, match="domain.coupling must be at most domain.rovers"):
        Parameters.from_dict({"domain": {"rovers": 2, "coupling": 3}})


def test_run_config_holds_hashable_parameters() -> None:
    default = RunConfig("no_critic", 1, 0, 10)
    assert default.parameters == Parameters()
    other = RunConfig("no_critic", 1, 0, 10, parameters=Parameters(cem=CemParameters(
        population=20, elites=5, reinserted=10)))
    assert len({default, other, RunConfig("no_critic", 1, 0, 10)}) == 2
    # The stored form (dataclasses.asdict, as configs and checkpoints are written) comes back.
    assert RunConfig(**asdict(other)) == other
    assert RunConfig(**asdict(default)) == default
    with pytest.raises(ValueError, match="cem.elites"):
        RunConfig("no_critic", 1, 0, 10, parameters=Parameters(cem=CemParameters(elites=99)))
    with pytest.raises(TypeError):
        RunConfig("no_critic", 1, 0, 10, parameters=3)


def test_a_checkpoint_written_before_the_parameters_existed_still_loads() -> None:
    import msgpack

    from bfc.coordinator import run_checkpoints as checkpoint
    from bfc.coordinator.run import Run

    config = RunConfig("stepwise", seed=1, sensing=0, generations=5)
    body = msgpack.unpackb(checkpoint.dump(Run(1, config)), raw=False)
    del body["config"]["parameters"]  # the form stored until the parameters came
    assert checkpoint.load(1, config, msgpack.packb(body, use_bin_type=True)).step == 0
    other = RunConfig("stepwise", seed=1, sensing=0, generations=5,
                      parameters=Parameters(domain=DomainParameters(rovers=3, coupling=3)))
    with pytest.raises(RunStateError, match="another config"):
        checkpoint.load(1, other, msgpack.packb(body, use_bin_type=True))
