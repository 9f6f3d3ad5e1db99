"""The figures against the issue's targets, the tables printed with rich, and the JSON.

Every timing is also given as a ratio to the calibration workloads (bench/machine.py) timed in
the same process: ``x_numba`` = figure in ms / numba calibration ms, ``x_numpy`` likewise. On a
shared machine a slower run with the same ratio means the machine was slower, not the code.
"""

from __future__ import annotations

from dataclasses import dataclass

from rich.console import Console
from rich.table import Table

GB = 1e9


@dataclass(frozen=True)
class Target:
    key: str
    what: str
    unit: str
    limit: float
    at_most: bool  #: True: figure <= limit is met; False: figure >= limit is met


TARGETS = [
    Target("bidi_generation_ms", "one generation of bidi_ens_td_lambda, in-process", "ms",
           5.0, True),
    Target("bidi_generation_split_ms", "the same, split over 2 threads (a lone run does this)",
           "ms", 5.0, True),
    Target("rollout_msteps", "rollout throughput", "M rover-steps/s", 10.0, False),
    Target("slowest_variant_ms", "one generation of the slowest variant, in-process", "ms",
           5.0, True),
    Target("single_run_s", "6000-generation single run, start to exit (warm cache)", "s",
           60.0, True),
    Target("sweep_gen_per_s", "sweep aggregate on 2 cores (20-run proxy for 110)", "gen/s",
           300.0, False),
    Target("messaging_percent", "Zenoh + msgpack per batch, % of batch compute", "%",
           10.0, True),
    Target("rss_110_gb", "coordinator peak RSS, 110 runs (11 variants x 10 seeds)", "GB",
           3.0, True),
    Target("rss_110_bidi_gb", "coordinator peak RSS, 110 bidi_ens_td_lambda runs", "GB",
           3.0, True),
    Target("warm_start_s", "warm start to first generation row", "s", 3.0, True),
]
#: figures that are timings in ms (for the calibration ratios), and their scale to ms
_TIMINGS_MS = {"bidi_generation_ms": 1.0, "bidi_generation_split_ms": 1.0,
               "slowest_variant_ms": 1.0, "single_run_s": 1e3, "warm_start_s": 1e3}


def _get(data: dict, *path):
    for key in path:
        if not isinstance(data, dict) or key not in data:
            return None
        data = data[key]
    return data


def figures(results: dict) -> dict[str, dict[str, object]]:
    """The target figures pulled out of the section results (None: not measured)."""
    inprocess = results.get("inprocess") or {}
    variants = inprocess.get("variants") or {}
    totals = {v: r["median_ms"]["total"] for v, r in variants.items()}
    slowest = max(totals, key=totals.get) if totals else None
    rate = _get(inprocess, "rollout", "rover_steps_per_s_median")
    memory = results.get("memory") or {}
    values = {
        "bidi_generation_ms": totals.get("bidi_ens_td_lambda"),
        "bidi_generation_split_ms": _get(inprocess, "split", "median_wall_ms"),
        "rollout_msteps": None if rate is None else rate / 1e6,
        "slowest_variant_ms": totals.get(slowest) if slowest else None,
        "single_run_s": _get(results, "single_run", "wall_start_to_exit_s"),
        "sweep_gen_per_s": _get(results, "sweep", "generations_per_s"),
        "messaging_percent": _get(results, "messaging", "overhead_percent_of_compute"),
        "rss_110_gb": _scaled(_get(memory, "mixed", "peak_rss_bytes_at_target"), GB),
        "rss_110_bidi_gb": _scaled(
            _get(memory, "bidi_ens_td_lambda", "peak_rss_bytes_at_target"), GB
        ),
        "warm_start_s": _get(results, "start", "warm_first_generation_s"),
    }
    notes = {
        "slowest_variant_ms": slowest or "",
        "rss_110_gb": _memory_note(memory.get("mixed")),
        "rss_110_bidi_gb": _memory_note(memory.get("bidi_ens_td_lambda")),
        "sweep_gen_per_s": _sweep_note(results.get("sweep")),
        "messaging_percent": _messaging_note(results.get("messaging")),
        "single_run_s": "" if results.get("single_run") else "not run (--quick / --no-full-run)",
        "bidi_generation_split_ms": _split_note(inprocess.get("split")),
    }
    calibration = results.get("calibration") or {}
    out = {}
    for target in TARGETS:
        value = values[target.key]
        if value is None:
            status = "not measured"
        elif target.at_most:
            status = "met" if value <= target.limit else "missed"
        else:
            status = "met" if value >= target.limit else "missed"
        row = {"what": target.what, "value": value, "unit": target.unit,
               "target": ("<= " if target.at_most else ">= ") + f"{target.limit:g}",
               "status": status, "note": notes.get(target.key, "")}
        if value is not None and target.key in _TIMINGS_MS and calibration:
            ms = value * _TIMINGS_MS[target.key]
            row["x_numba"] = ms / calibration["numba_ms"]
            row["x_numpy"] = ms / calibration["numpy_ms"]
        out[target.key] = row
    return out


def _scaled(value, unit):
    return None if value is None else value / unit


def _memory_note(result) -> str:
    if not result:
        return ""
    if result.get("extrapolated"):
        return f"extrapolated from {result['runs']} runs"
    return f"measured, {result['runs']} runs"


def _split_note(result) -> str:
    if not result:
        return ""
    return f"wall; {result['median_cpu_ms']:.2f} ms of CPU (both threads)"


def _sweep_note(result) -> str:
    if not result:
        return ""
    return (f"{result['runs']} runs x {result['generations_per_run']} gen, "
            f"{result['workers']} workers")


def _messaging_note(result) -> str:
    if not result:
        return ""
    return (f"{result['overhead_ms_per_batch']:.2f} ms of "
            f"{result['compute_ms_per_batch']:.2f} ms ({result['compute_variant']})")


def calibrated(results: dict) -> dict[str, dict[str, float]]:
    """Every per-variant phase median as a ratio to the calibration workloads."""
    calibration = results.get("calibration") or {}
    variants = _get(results, "inprocess", "variants") or {}
    if not calibration:
        return {}
    out = {}
    for variant, result in variants.items():
        for phase, ms in result["median_ms"].items():
            out[f"{variant}.{phase}"] = {"x_numba": ms / calibration["numba_ms"],
                                        "x_numpy": ms / calibration["numpy_ms"]}
    return out


def _fmt(value, digits: int = 2) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:,.{digits}f}"
    return str(value)


def print_tables(results: dict, console: Console | None = None) -> None:
    console = console or Console()
    variants = _get(results, "inprocess", "variants") or {}
    if variants:
        table = Table(title="In-process, median ms per generation (one step: 50 training + "
                      "1 logging episode)")
        columns = ("batch", "rollout", "log", "critic", "cem", "other", "total")
        table.add_column("variant")
        for column in columns:
            table.add_column(column, justify="right")
        table.add_column("p90 total", justify="right")
        table.add_column("M steps/s", justify="right")
        table.add_column("checkpoint", justify="right")
        for name, result in variants.items():
            medians = result["median_ms"]
            table.add_row(name, *(_fmt(medians[c]) for c in columns),
                          _fmt(result["p90_total_ms"]), _fmt(result["rover_steps_per_s"] / 1e6),
                          f"{_fmt(result['checkpoint_dump_ms'], 0)} ms / "
                          f"{result['checkpoint_bytes'] / 1e6:.1f} MB")
        console.print(table)
    table = Table(title="Figures vs the issue's targets")
    for column in ("figure", "value", "target", "status", "x numba-cal", "note"):
        table.add_column(column, justify="right" if column in ("value", "x numba-cal") else "left")
    for row in (results.get("targets") or {}).values():
        style = {"met": "green", "missed": "red"}.get(row["status"], "yellow")
        table.add_row(row["what"], f"{_fmt(row['value'])} {row['unit']}", row["target"],
                      f"[{style}]{row['status']}[/{style}]", _fmt(row.get("x_numba")),
                      row["note"])
    console.print(table)
    extra = Table(title="Other figures")
    extra.add_column("figure")
    extra.add_column("value", justify="right")
    for label, value in _extra_rows(results):
        extra.add_row(label, value)
    console.print(extra)
    errors = results.get("errors") or {}
    for section, error in errors.items():
        console.print(f"[red]section {section} failed:[/red] {error['error']}")


def _extra_rows(results: dict):
    calibration = results.get("calibration") or {}
    if calibration:
        yield "calibration numba / numpy (ms)", (
            f"{calibration['numba_ms']:.2f} / {calibration['numpy_ms']:.2f}")
    sweep = results.get("sweep") or {}
    if sweep:
        yield "sweep: gen/s start-to-exit", _fmt(sweep["generations_per_s_start_to_exit"])
        yield "sweep: coordinator / workers cores (serving)", (
            f"{_fmt(sweep.get('serving_coordinator_cores_used'))} / "
            f"{_fmt(sweep.get('serving_workers_cores_used'))}")
        yield "sweep: coordinator CPU ms per generation", _fmt(
            sweep.get("serving_coordinator_cpu_ms_per_generation"))
    start = results.get("start") or {}
    if start:
        yield "cold start to first generation (s)", _fmt(start["cold_first_generation_s"])
    messaging = results.get("messaging") or {}
    if messaging:
        yield "msgpack encode+decode per batch (ms)", _fmt(messaging["codec"]["total_ms"], 3)
        yield "zenoh work + result round trips (ms)", _fmt(messaging["zenoh"]["total_ms"], 3)
    single = results.get("single_run") or {}
    if single:
        yield "single run: gen/s while serving", _fmt(single["generations_per_s"])
    shares = {name: value for name, value in (results.get("cpu_shares") or {}).items() if value}
    if shares:
        yield "CPU stolen by the hypervisor, % per section", ", ".join(
            f"{name} {value['steal']:.0f}" for name, value in shares.items()
        )
    load = results.get("machine", {}).get("loadavg_start")
    if load:
        yield "load average at start / end", (
            f"{load[0]:.2f} / {_fmt((results.get('loadavg_end') or [None])[0])}")
