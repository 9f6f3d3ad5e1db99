"""``python -m bench``: the speed benchmark of bfc (see bench/README.md).

    python -m bench                       # full: ~10 minutes on 2 cores
    python -m bench --quick --out b.json  # CI: under ~2 minutes, no timing assertions
    python -m bench --variants bidi_ens_td_lambda,no_critic --repeat 3 --sections inprocess

Exit status 0 when every section ran (targets missed or not), 1 when a section failed (the
JSON is written either way, with the error).

numba's cache: the bench runs on a cache folder of its own, created empty (``--numba-cache``
to keep and reuse one). The first section, ``start``, measures the cold start on that empty
folder and so fills it with the kernels of bidi_ens_td_lambda; every later section and child
process (they inherit ``NUMBA_CACHE_DIR``) then finds a warm cache, and the in-process
sections compile only what the other variants add. A cold cache is therefore paid once, and
``~/.cache`` is neither used nor changed.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path

SECTIONS = ("start", "inprocess", "breakdown", "messaging", "sweep", "scale", "memory", "service",
            "compile", "single_run")


def parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="fewer generations, runs and repeats (CI; under ~2 minutes)")
    parser.add_argument("--out", type=Path, help="write the JSON results here")
    parser.add_argument("--variants", default="all",
                        help="comma-separated variants for the in-process sections, 'all' (the "
                             "paper's 11 rows, the default) or 'extended' (every variant)")
    parser.add_argument("--repeat", type=int, default=1,
                        help="rounds (fresh seeds) of each in-process variant measurement")
    parser.add_argument("--full-run", action=argparse.BooleanOptionalAction, default=None,
                        help="the 6000-generation single run (~1 min; default: on unless --quick)")
    parser.add_argument("--sections", default=",".join(SECTIONS),
                        help=f"comma-separated subset of: {', '.join(SECTIONS)}")
    parser.add_argument("--numba-cache", type=Path,
                        help="numba cache folder to use and keep (default: a fresh temporary "
                        "one, removed at the end; the cold start always gets an empty one)")
    args = parser.parse_args(argv)
    args.argv = sys.argv[1:] if argv is None else list(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    args.sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = sorted(set(args.sections) - set(SECTIONS))
    if unknown:
        parser.error(f"unknown section(s) {unknown}; valid: {', '.join(SECTIONS)}")
    if args.full_run is None:
        args.full_run = not args.quick
    if not args.full_run and "single_run" in args.sections:
        args.sections.remove("single_run")
    return args


def settings(quick: bool) -> dict[str, object]:
    """How much of everything: quick is sized for CI on a cold numba cache."""
    if quick:
        return {"burn_in": 5, "generations": 25, "breakdown_generations": 20,
                "messaging_repeats": 200, "sweep_runs_per_variant": 2, "sweep_generations": 30,
                "sweep_variants": ["bidi_ens_td_lambda", "sarsa_ens_td_lambda", "stepwise",
                                   "no_critic"],
                "breakdown_variants": ["bidi_ens_td_lambda"],
                "warm_repeats": 1, "service_runs": 1, "service_generations": 50}
    from bfc.coordinator.critics import paper_variant_names, variant_names

    return {"burn_in": 50, "generations": 200, "breakdown_generations": 100,
            "messaging_repeats": 200, "sweep_runs_per_variant": 2, "sweep_generations": 300,
            # the paper's 10 critic rows x 2 seeds = 20 runs, comparable with earlier reports;
            # no_critic (the cheapest) and the variants not in the paper are left out
            "sweep_variants": [v for v in paper_variant_names() if v != "no_critic"],
            "breakdown_variants": variant_names(),
            "warm_repeats": 2, "service_runs": 2, "service_generations": 150}


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    if args.numba_cache is not None:
        args.numba_cache.mkdir(parents=True, exist_ok=True)
        cache, owned = args.numba_cache.resolve(), False
    else:
        cache, owned = Path(tempfile.mkdtemp(prefix="bfc-bench-numba-")), True
    # Before any bfc module is imported: common/numba_cache.py lets this setting win.
    os.environ["NUMBA_CACHE_DIR"] = str(cache)
    # SIGTERM unwinds like Ctrl-C, so that child coordinators are stopped and temp folders go.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    try:
        return run(args, cache)
    finally:
        if owned:
            shutil.rmtree(cache, ignore_errors=True)


def run(args: argparse.Namespace, cache: Path) -> int:
    began = time.perf_counter()
    from rich.console import Console

    from bench import machine, report
    from bfc.coordinator.critics import paper_variant_names, variant_names

    console = Console(stderr=True)

    def say(message: str) -> None:
        console.print(f"[dim]{time.perf_counter() - began:7.1f} s[/dim] {message}")

    all_variants = variant_names()
    sets = {"all": paper_variant_names(), "extended": all_variants}
    variants = sets.get(args.variants) or args.variants.split(",")
    unknown = [v for v in variants if v not in all_variants]
    if unknown:
        console.print(f"unknown variant(s) {unknown}; valid: {', '.join(all_variants)}")
        return 2
    plan = settings(args.quick)
    results: dict[str, object] = {
        "command": [sys.executable, "-m", "bench", *args.argv],
        "mode": "quick" if args.quick else "full",
        "settings": {**plan, "repeat": args.repeat, "variants": variants,
                     "sections": args.sections},
        "machine": machine.machine_info(),
        "errors": {},
    }
    digest = results["machine"]["source_digest"]
    # an empty cache for the cold start: the bench's own if it is still empty
    empty = None if any(path.is_file() for path in cache.rglob("*")) else cache
    calibrations: list[dict[str, float]] = []
    results["section_seconds"] = {}

    def section(name: str, function) -> None:
        if name not in args.sections:
            return
        say(f"{name} ...")
        cpu_before = machine.cpu_times()
        started = time.perf_counter()
        try:
            results[name] = function()
        except Exception as error:  # recorded and reported; the other sections still run
            results["errors"][name] = {"error": repr(error), "traceback": traceback.format_exc()}
            say(f"[red]{name} failed: {error!r}[/red]")
        results["section_seconds"][name] = time.perf_counter() - started
        results.setdefault("loadavg", {})[name] = os.getloadavg()[0]
        results.setdefault("cpu_shares", {})[name] = machine.cpu_shares(
            cpu_before, machine.cpu_times()
        )

    from bench import breakdown, inprocess, memory, messaging, processes, scale

    def run_inprocess():
        measured = inprocess.measure_all(variants, plan["burn_in"], plan["generations"],
                                         args.repeat, progress=say)
        out = {"variants": measured, "rollout": inprocess.rollout_summary(measured)}
        if "bidi_ens_td_lambda" in variants:
            say("in-process: bidi_ens_td_lambda split over 2 threads")
            out["split"] = inprocess.measure_split(
                "bidi_ens_td_lambda", plan["burn_in"], plan["generations"])
        return out

    def run_breakdown():
        return {
            "phases": {v: breakdown.phase_breakdown(v, plan["burn_in"],
                                                    plan["breakdown_generations"])
                       for v in plan["breakdown_variants"] if v in variants},
            "cprofile": breakdown.cprofile_run("bidi_ens_td_lambda", plan["burn_in"],
                                               plan["breakdown_generations"]),
        }

    def run_messaging():
        measured = (results.get("inprocess") or {}).get("variants") or {}
        reference = "bidi_ens_td_lambda" if "bidi_ens_td_lambda" in measured else None
        reference = reference or next(iter(measured), "bidi_ens_td_lambda")
        compute = measured[reference]["compute_ms"] if reference in measured else None
        return messaging.measure(plan["messaging_repeats"], compute, reference)

    section("start", lambda: processes.start_times(plan["warm_repeats"], empty))
    say("calibrating")  # after the cold start, whose cache must not even hold this kernel
    calibrations.append(machine.calibrate())
    section("inprocess", run_inprocess)
    section("breakdown", run_breakdown)
    section("messaging", run_messaging)
    calibrations.append(machine.calibrate())
    section("sweep", lambda: processes.sweep(plan["sweep_variants"],
                                             plan["sweep_runs_per_variant"],
                                             plan["sweep_generations"], 2, digest))
    section("scale", lambda: {
        "procs": scale.procs_pair(plan["sweep_variants"], plan["sweep_runs_per_variant"],
                                  plan["sweep_generations"], digest),
        "absorb": scale.absorb(), "wire": scale.wire_bytes()})
    section("memory", lambda: memory.measure_all(all_variants, args.quick))
    if not args.quick:  # profiles of the service loop and of a cold compile: full mode only
        section("service", lambda: breakdown.service_profile(
            plan["sweep_variants"][:5], plan["service_runs"], plan["service_generations"],
            digest))
        section("compile", breakdown.compile_times)
    section("single_run", lambda: processes.single_run(digest))
    calibrations.append(machine.calibrate())
    results["calibration"] = machine.calibration_summary(calibrations)
    results["loadavg_end"] = list(os.getloadavg())
    results["source_digest_end"] = machine.source_digest()
    results["source_changed_during_bench"] = results["source_digest_end"] != digest
    results["targets"] = report.figures(results)
    results["calibrated"] = report.calibrated(results)
    results["wall_seconds"] = time.perf_counter() - began
    report.print_tables(results, Console(width=None if sys.stdout.isatty() else 170))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=2, default=str) + "\n")
        say(f"wrote {args.out}")
    say(f"done in {results['wall_seconds']:.0f} s")
    return 1 if results["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
