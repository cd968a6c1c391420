"""`swarmcap eval` and `swarmcap bench`: the method over many simulated episodes, and the
cost of one mission step. Bad arguments are refused in one line (exit 2)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from typing import TYPE_CHECKING, Any

from mission.methods import VARIANTS, variant_params
from mission.params import TARGET_STRATEGIES, ParamError, load_params, read_toml

if TYPE_CHECKING:
    from gcs.analysis.evaluate import Plan

__all__ = ["add_bench_arguments", "add_eval_arguments", "main_bench", "main_eval"]


def add_eval_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--episodes", type=int, default=1000, help="episodes per method and N")
    p.add_argument("--pursuers", type=int, nargs="+", default=None,
                   help="capture-UAV counts (several give the scaling table; default 4, "
                        "with --robustness 4 16)")
    p.add_argument("--method", nargs="+", default=["swarmcap"],
                   help=f"methods, or 'all' (known: {', '.join(VARIANTS)})")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.add_argument("--plots", metavar="DIR", help="write PNG figures into DIR")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="an existing dask cluster (default: a local one)")
    p.add_argument("--workers", type=int, default=None,
                   help="local workers (default: one per core; 1 runs in this process; "
                        "--backend px4: swarms, default 1, each in a worker of its own)")
    p.add_argument("--config", metavar="TOML", help="mission parameter overrides")
    p.add_argument("--gap-tolerance", type=float, default=None,
                   help="success rule's gap tolerance (default 0.2; 0.1 is the strict rule)")
    p.add_argument("--target", choices=TARGET_STRATEGIES, default=None,
                   help="target strategy (default: game)")
    p.add_argument("--timeout", type=float, default=None, help="episode timeout, s")
    p.add_argument("--noise", type=float, default=0.0,
                   help="position noise std of every fix, m: the mission then sees a Kalman "
                        "filter's estimates, as with motion capture")
    p.add_argument("--gust", type=float, default=0.0, help="wind gust std, m/s")
    p.add_argument("--ekf-wander", action="store_true",
                   help="every vehicle's velocity estimate wanders as PX4 SIH's EKF2 did "
                        "(sysid flight: 0.27 / 0.135 / 0.16 m/s east / north / up, 3-4 s "
                        "correlation); PX4 regulates it and the mission sees it")
    p.add_argument("--ekf-position", action="store_true",
                   help="every position the mission sees off as PX4 SIH's EKF2 placed its "
                        "vehicles (0.29 / 0.18 / 0.67 m east / north / up, 4-9 s correlation, "
                        "measured on --backend px4's episodes); scored on the truth")
    p.add_argument("--robustness", action="store_true",
                   help="the robustness table of one method: targets game, flee, straight, "
                        "random x vehicles fitted, lag x1.5, delay +60 ms, gain x0.8 x N")
    p.add_argument("--vehicle", metavar="VEHICLE.toml", default=None,
                   help="the vehicle model flown and predicted with (swarmcap fit --out; "
                        "default: the PX4 SIH fit)")
    p.add_argument("--hold", type=float, default=None,
                   help="s flown on after the capture to measure the ring's wobble "
                        "(default 0; 30 with --robustness)")
    p.add_argument("--sweep-episodes", type=int, default=100,
                   help="episodes per point of the success-vs-N plot")
    p.add_argument("--backend", choices=("embedded", "px4"), default="embedded",
                   help="who flies the episodes: the embedded simulator (default) or real PX4 "
                        "SITL swarms (SIH), one per Dask worker, flown by the ground station")
    p.add_argument("--px4-dir", default=os.environ.get("PX4_DIR"),
                   help="--backend px4: the PX4-Autopilot build on every worker's machine "
                        "(default: $PX4_DIR)")
    p.add_argument("--speed-factor", type=float, default=None,
                   help="--backend px4: PX4_SIM_SPEED_FACTOR (default: real time)")
    p.add_argument("--recordings", metavar="DIR", default=None,
                   help="--backend px4: each episode's recording (MCAP) into DIR")
    p.add_argument("--px4-work", metavar="DIR", default=None,
                   help="--backend px4: where each worker's swarm keeps its PX4 instance "
                        "folders (parameters, px4.log, ULogs) and the ground station's log "
                        "(default: the system's temporary folder)")


def _plan(args: argparse.Namespace) -> Plan:
    from gcs.analysis.evaluate import EvalError, Plan
    from mission.sim import SimOptions

    methods = list(VARIANTS) if args.method == ["all"] else [
        m for arg in args.method for m in arg.split(",") if m]
    for m in methods:
        if m not in VARIANTS:
            raise EvalError(f"unknown method {m!r} (known: all, {', '.join(VARIANTS)})")
    if args.episodes <= 0:
        raise EvalError(f"--episodes {args.episodes}: must be > 0")
    if args.pursuers is None:
        args.pursuers = [4, 16] if args.robustness else [4]
    if args.robustness and len(methods) != 1:
        raise EvalError(f"--robustness: one method at a time (got {', '.join(methods)})")
    if args.hold is not None and not (math.isfinite(args.hold) and 0 <= args.hold <= 600):
        raise EvalError(f"--hold {args.hold}: must be a number of seconds in [0, 600]")
    for n in args.pursuers:
        if not 1 <= n <= 256:
            raise EvalError(f"--pursuers {n}: must be in 1..256")
    if args.workers is not None and args.workers < 1:
        raise EvalError(f"--workers {args.workers}: must be >= 1")
    if args.timeout is not None and not (math.isfinite(args.timeout) and args.timeout > 0):
        raise EvalError(f"--timeout {args.timeout}: must be a number of seconds > 0")
    for name in ("noise", "gust"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v >= 0):
            raise EvalError(f"--{name} {v}: must be a number >= 0")
    overrides: dict[str, Any] = {}
    if args.config:
        load_params(args.config)  # refuses a bad file, naming the field
        overrides = read_toml(args.config)  # only what it sets overrides the variants
        overrides.pop("method", None)
    if args.gap_tolerance is not None:
        overrides.setdefault("capture", {})["gap_tolerance"] = args.gap_tolerance
    if args.target is not None:
        overrides.setdefault("target", {})["strategy"] = args.target
    vehicle = None
    if args.vehicle:
        from gcs.config import ConfigError, load_vehicle

        try:
            vehicle = load_vehicle(args.vehicle)
        except (ConfigError, OSError) as e:
            raise EvalError(f"--vehicle: {e}") from None
        overrides["vehicle"] = dataclasses.asdict(vehicle)  # the mission predicts with it
    for m in methods:
        variant_params(m, overrides)  # validates, naming the field
    if args.backend == "px4":
        _px4_refusals(args)
    opts = SimOptions(timeout=args.timeout, noise_std=args.noise, gust_std=args.gust,
                      hold=args.hold or 0.0, wobble_window=max(args.hold or 30.0, 1.0))
    if args.ekf_wander:
        from mission.vehicle import EKF_WANDER_STD

        opts = dataclasses.replace(opts, ekf_std=EKF_WANDER_STD)
    if args.ekf_position:
        from mission.vehicle import EKF_POS_WANDER_STD

        opts = dataclasses.replace(opts, ekf_pos_std=EKF_POS_WANDER_STD)
    if vehicle is not None:
        opts = dataclasses.replace(opts, vehicle=vehicle)
    if args.robustness:
        from gcs.analysis import robustness

        base = variant_params(methods[0], overrides).vehicle
        hold = robustness.HOLD if args.hold is None else args.hold
        return robustness.plan(methods[0], args.episodes, args.seed, overrides, opts, base,
                               list(args.pursuers), hold)
    return Plan(methods, list(args.pursuers), args.episodes, args.seed, overrides, opts)


def _px4_refusals(args: argparse.Namespace) -> None:
    """What --backend px4 cannot do: PX4 is the vehicle, its world has no noise of ours."""
    from gcs.analysis.evaluate import EvalError
    from gcs.analysis.px4_swarm import MAX_INSTANCES

    for flag, on in (("--robustness", args.robustness), ("--noise", args.noise),
                     ("--gust", args.gust), ("--ekf-wander", args.ekf_wander),
                     ("--ekf-position", args.ekf_position),
                     ("--vehicle", args.vehicle), ("--plots", args.plots)):
        if on:
            raise EvalError(f"{flag}: not with --backend px4 (PX4 SITL is the vehicle and its "
                            "world; --plots needs the embedded N sweep)")
    for n in args.pursuers:
        if n + 1 > MAX_INSTANCES:
            raise EvalError(f"--pursuers {n}: --backend px4 flies at most "
                            f"{MAX_INSTANCES - 1} + 1 vehicles a swarm (PX4 SITL's own "
                            "offboard ports)")
    if args.speed_factor is not None and not (math.isfinite(args.speed_factor)
                                              and 0.1 <= args.speed_factor <= 10):
        raise EvalError(f"--speed-factor {args.speed_factor}: must be in [0.1, 10]")


def main_eval(args: argparse.Namespace) -> int:
    from gcs.analysis.evaluate import EvalError, figures, public, run, summarise, table

    px4 = None
    try:
        plan = _plan(args)
        if args.backend == "px4":
            from gcs.analysis.px4_eval import Px4Options, run_px4

            results, px4 = run_px4(plan, Px4Options(args.px4_dir, args.speed_factor,
                                                    args.recordings, args.px4_work),
                                   args.scheduler, args.workers, progress=not args.json,
                                   log=lambda t: print(t, file=sys.stderr, flush=True))
        else:
            results = run(plan, args.scheduler, args.workers, progress=not args.json)
    except (EvalError, ParamError, ValueError) as e:
        print(f"swarmcap eval: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if args.backend != "px4":
            print("swarmcap eval: interrupted", file=sys.stderr)
            return 130
        print("swarmcap eval: interrupted; every PX4 instance it started is stopped",
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(130)  # Dask's own threads and exit hooks would wait for the killed workers
    tol = variant_params(plan.methods[0], plan.overrides).capture
    rule = (f"success: every UAV within r_l +- r_x, every gap within +-{tol.gap_tolerance:.0%} "
            f"of even, held {tol.dwell:g} s; timeout {tol.timeout:g} s")
    if args.robustness:
        from gcs.analysis import robustness

        rows = robustness.rows(results, plan)
        if args.json:
            print(json.dumps(rows, indent=2, allow_nan=True))
        else:
            print(robustness.table(rows, f"\nrobustness of {plan.methods[0]}: "
                                         f"{plan.episodes} episodes per row, seed {plan.seed}, "
                                         f"ring held {plan.options.hold:g} s after the "
                                         f"capture; {rule}"))
        return 0
    stats = {key: summarise(rows) for key, rows in results.items()}
    if args.json:
        first = plan.pursuers[0]
        out = {
            "seed": plan.seed, "episodes": plan.episodes, "rule": rule,
            "pursuers": plan.pursuers,
            "methods": {m: public(stats[(m, first)]) for m in plan.methods},
            "results": [{"method": m, "n": n, **public(stats[(m, n)])}
                        for n in plan.pursuers for m in plan.methods],
            "backend": args.backend,
        }
        if px4 is not None:
            out["px4"] = {**px4, "episodes": {f"{m} n{n}": results[(m, n)]
                                              for n in plan.pursuers for m in plan.methods}}
        print(json.dumps(out, indent=2, allow_nan=True))
    else:
        for n in plan.pursuers:
            print(table({m: stats[(m, n)] for m in plan.methods},
                        f"\nN = {n} capture UAVs, {plan.episodes} episodes"
                        + (" on PX4 SITL" if px4 is not None else "")
                        + f", seed {plan.seed}; {rule}"))
        if px4 is not None:
            print(f"\nPX4: {px4['episode_wall_mean_s']:.1f} s an episode on average "
                  f"({px4['reposition_mean_s']:.1f} s of it flying to the start); failed "
                  f"workers {px4['failed_workers']}"
                  + (f"; recordings in {px4['recordings']}" if px4["recordings"] else ""))
    if args.plots:
        paths = figures(args.plots, plan, stats, sweep_episodes=args.sweep_episodes,
                        scheduler=args.scheduler, workers=args.workers)
        if not args.json:
            print("\nplots: " + ", ".join(str(p) for p in paths))
    return 0


def add_bench_arguments(b: argparse.ArgumentParser) -> None:
    b.add_argument("--n", type=int, nargs="+", default=[4, 16, 64, 100, 256],
                   help="capture-UAV counts (default: 4 16 64 100 256)")
    b.add_argument("--ticks", type=int, default=300, help="timed ticks per size")
    b.add_argument("--json", action="store_true", help="print JSON instead of a table")


def main_bench(args: argparse.Namespace) -> int:
    from gcs.analysis.bench import GOALS, bench_row

    if args.ticks < 5:
        print("swarmcap bench: --ticks must be >= 5", file=sys.stderr)
        return 2
    if any(n < 1 or n > 1024 for n in args.n):
        print("swarmcap bench: --n values must be in 1..1024", file=sys.stderr)
        return 2
    result = {}
    for solver, key in (("riccati", "ticks"), ("iterative", "iterative_ticks")):
        rows = []
        for n in args.n:
            rows.append(bench_row(n, solver, args.ticks))
            if not args.json:
                r = rows[-1]
                goal = GOALS.get((solver, n))
                mark = "" if goal is None else (
                    f"  goal < {goal:g} ms: {'met' if r['median_ms'] < goal else 'MISSED'}")
                if len(rows) == 1:
                    print(f"\n{solver} game solver: one full mission step (ms)")
                    print(f"{'N':>5} {'median':>9} {'p99':>9} {'numpy med':>10} "
                          f"{'numpy p99':>10} {'ratio':>7}")
                print(f"{n:>5} {r['median_ms']:>9.4f} {r['p99_ms']:>9.4f} "
                      f"{r['numpy_median_ms']:>10.3f} {r['numpy_p99_ms']:>10.3f} "
                      f"{r['ratio']:>6.0f}x{mark}", flush=True)
        result[key] = rows
    if args.json:
        print(json.dumps(result, indent=2))
    return 0
