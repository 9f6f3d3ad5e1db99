"""``bfc-coordinator status``: ask a running coordinator for its progress (docs/design.md §5.1)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from bfc.common.arms import run_name
from bfc.common.cli_errors import EXIT_BAD_INPUT
from bfc.common.endpoints import DEFAULT_LISTEN, validate_endpoint
from bfc.common.errors import ConfigurationError
from bfc.coordinator.app.progress import clock
from bfc.coordinator.service.member_zenoh_edge import query_status
from bfc.coordinator.service.status import RATE_SECONDS


def status(
    connect: Annotated[str, typer.Option(help="Coordinator endpoint.")] = DEFAULT_LISTEN,
    timeout: Annotated[float, typer.Option(min=0.1, help="Seconds to wait.")] = 3.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    zenoh_config: Annotated[
        Path | None,
        typer.Option(exists=True, dir_okay=False,
                     help="Zenoh config file (JSON5), such as a worker's with its TLS "
                     "certificate or credentials; --connect is applied on top."),
    ] = None,
) -> None:
    """Ask a running coordinator for its progress."""
    try:
        validate_endpoint(connect)
    except ConfigurationError as error:
        raise typer.BadParameter(str(error), param_hint="--connect") from None
    try:
        answers, ignored = query_status(connect, timeout, zenoh_config)
    except ConfigurationError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(EXIT_BAD_INPUT) from None  # nothing there: as a missing database
    if ignored:
        typer.echo(f"ignored {ignored} answer(s) from other sessions, not the coordinator at "
                   f"{connect}", err=True)
    experiments = [_status_body(body) for body in answers]
    if as_json:
        typer.echo(json.dumps(experiments, indent=2))
    for body in [] if as_json else experiments:
        typer.echo(
            f"experiment {body['experiment']}: {len(body['runs'])} run(s), "
            f"{body['generations_done']}/{body['generations']} generations, "
            f"{body['local_threads']} local and {body['workers']} remote worker(s)"
        )
        if body["rate"] is not None:
            typer.echo(f"  {body['rate']:.1f} generations/s over the last "
                       f"{RATE_SECONDS:.0f} s, {_eta(body)}")
        for member in body["members"]:
            typer.echo(f"  coordinator process {member.get('id')}: runs "
                       f"{', '.join(map(str, member.get('runs', []))) or '-'}, "
                       f"{member.get('rate', 0.0):.0f} gen/s")
        for decision in body["decisions"]:
            typer.echo(f"  study: {_decision_line(decision)}")
        for run in body["runs"]:
            name = run_name(run["arm"] or run["variant"] or "?",
                            "?" if run["seed"] is None else run["seed"])
            score = run["last_score"]
            typer.echo(f"  run {run['run_id']}: {name}, {run['done']}/{run['generations']}"
                       + ("" if score is None else f", last logged score {score:g}"))
    if not experiments:
        typer.echo(f"error: no coordinator answered at {connect}", err=True)
        raise typer.Exit(EXIT_BAD_INPUT)


def _status_body(body: dict) -> dict:
    """A status answer as plain JSON; runs are [id, done, total(, variant, seed(, arm))]: the
    arm is the variant and the settings that differ among the experiment's runs
    (common/arms.py), the variant alone from a coordinator that does not send it."""
    runs = []
    for entry in body.get("runs", []):
        run_id, done, total = entry[:3]
        variant_name, seed = (entry[3], entry[4]) if len(entry) >= 5 else (None, None)
        arm = entry[5] if len(entry) >= 6 and isinstance(entry[5], str) else variant_name
        score = entry[6] if len(entry) >= 7 and isinstance(entry[6], (int, float)) else None
        runs.append({"run_id": run_id, "variant": variant_name, "seed": seed, "arm": arm,
                     "done": done, "generations": total, "last_score": score})
    return {
        "experiment": body.get("exp"),
        "workers": body.get("workers", 0),
        "local_threads": body.get("local_threads", 0),
        "generations_done": sum(run["done"] for run in runs),
        "generations": sum(run["generations"] for run in runs),
        "runs": runs,
        "members": body.get("members", []),
        # generations/s over the last RATE_SECONDS (None from a coordinator that sends none)
        "rate": rate if isinstance(rate := body.get("rate"), (int, float)) else None,
        # a study's comparisons (none from a sweep, or from a coordinator that sends none)
        "decisions": [entry for entry in body.get("decisions", []) or []
                      if isinstance(entry, dict)],
    }


def _decision_line(decision: dict) -> str:
    """``no_critic < stepwise at 4 seeds, [-2.10, -0.35]``, or ``... undecided at 2 seeds,
    running to 4``."""
    text = decision.get("text", "?")
    if decision.get("state") == "undecided":
        text = f"{decision.get('arm')} against {decision.get('baseline')} undecided"
    lower, upper = decision.get("lower"), decision.get("upper")
    span = (f", anytime-valid 95 % interval [{lower:+.2f}, {upper:+.2f}]"
            if isinstance(lower, (int, float)) and isinstance(upper, (int, float)) else "")
    going = (f", running to {decision['needs']} seeds" if decision.get("needs") else "")
    return f"{text} at {decision.get('seeds', 0)} seeds{span}{going}"


def _eta(body: dict) -> str:
    """``ETA 0:04:10`` at the answer's rate, or why there is none."""
    left = body["generations"] - body["generations_done"]
    if left <= 0:
        return "all generations done"
    if not body["rate"]:
        return "no ETA yet (no generation in the last seconds)"
    return f"ETA {clock(left / body['rate'])}"
