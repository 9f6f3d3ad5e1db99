"""The ``[decide]`` table of an experiment file: a study that decides how many seeds it
needs (docs/method.md §9; README "Studies that decide how many seeds they need").

    [decide]
    baseline = "bidi_ens_td_lambda"   # a variant, a grid arm ("cem.population=50"), or both;
                                      # without it, every pair of arms is compared
    alpha = 0.05                      # the chance of any wrong decision, per comparison
    min_effect = 0.0                  # the smallest difference of converged scores that matters
    effect_size = 1.0                 # the standardised effect the sequence is tuned for
    start_seeds = 3                   # seeds of every arm at first
    add_seeds = 2                     # more seeds per round, for the comparisons undecided
    max_seeds = 10                    # the most seeds of an arm

The table's presence turns a study on (so does ``--set decide.enabled=true``). The seeds are
``seed`` .. ``seed + max_seeds - 1``; ``runs`` is the study's to decide and may not be given.
"""

from __future__ import annotations

from typing import Any

# (the study's modules are imported where a study is used: they bring scipy, which every
# bfc-coordinator command would otherwise load at start)


def enabled(settings: dict[str, Any]) -> bool:
    return bool(settings.get("decide.enabled"))


def problem(settings: dict[str, Any], given: set[str]) -> str | None:
    """What is wrong with a study's [decide] settings (``given``: the keys set anywhere),
    as one line naming the fix; None if nothing (or if the experiment is no study)."""
    if not enabled(settings):
        return None
    if "runs" in given:
        return ("runs cannot be given with [decide]: a study decides its seeds (start_seeds, "
                "add_seeds, max_seeds); remove runs")
    from bfc.coordinator.results.sequences import seed_rounds

    baseline = settings["decide.baseline"]
    if baseline is not None and not isinstance(baseline, str):
        return f"decide.baseline must be a text, got {baseline!r}"
    try:
        rule_of(settings)
    except ValueError as error:
        return f"decide: {error}"
    try:
        seed_rounds(settings["decide.start_seeds"], settings["decide.add_seeds"],
                    settings["decide.max_seeds"])
    except ValueError as error:
        return (f"decide: {error} (start_seeds at least 2, add_seeds at least 1, max_seeds "
                "at least start_seeds)")
    return None


def rule_of(settings: dict[str, Any]):
    """The study's decision rule (sequences.DecideRule)."""
    from bfc.coordinator.results.sequences import DecideRule

    return DecideRule(alpha=settings["decide.alpha"], min_effect=settings["decide.min_effect"],
                      effect_size=settings["decide.effect_size"])


def design_of(settings: dict[str, Any]):
    """The study's design (decisions.StudyDesign), from checked settings (:func:`problem`
    found nothing)."""
    from bfc.coordinator.results.decisions import StudyDesign

    return StudyDesign(rule_of(settings), settings["decide.start_seeds"],
                       settings["decide.add_seeds"], settings["decide.max_seeds"],
                       settings["seed"], settings["decide.baseline"])
