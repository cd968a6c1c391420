"""Time the pursuit-evasion game solvers: closed form and iterative method, numba vs numpy.

A moving pair per pursuer (both playing the saddle, accelerations held over each tick) is
solved every tick with the receding horizon, cold (zero controls) and warm (last tick's grid
moved on by one tick). Usage: python benchmarks/bench_game.py [--m 100] [--ticks 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mission.game import (
    FIXED,
    KRYLOV,
    TICK,
    GameWeights,
    iterative_batch,
    riccati_batch,
    shift_grid,
    solve_game,
)
from mission.game_reference import iterative_numpy, riccati_numpy


def best(fn, repeat: int) -> float:
    """Shortest wall time of `repeat` calls, seconds."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def initial_states(m: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-10.0, 10.0, (m, 3)), rng.uniform(-3.0, 3.0, (m, 3))


def ticks(weights: GameWeights, horizon: float, m: int, count: int, rule: int, warm: bool):
    """Per-tick kernel times (s) and mean iterations over a receding-horizon sequence."""
    d, w = initial_states(m)
    steps = round(horizon / TICK)
    ap = np.zeros((m, steps + 1, 3))
    ae = np.zeros((m, steps + 1, 3))
    out = [np.empty((m, 3)) for _ in range(4)]
    conv = np.empty(m, dtype=np.bool_)
    its = np.empty(m, dtype=np.int64)
    times, iters = [], []
    for k in range(count):
        if warm and k > 0:
            ap = np.ascontiguousarray(shift_grid(ap, horizon, TICK))
            ae = np.ascontiguousarray(shift_grid(ae, horizon, TICK))
        elif not warm:
            ap[:] = 0.0
            ae[:] = 0.0
        t0 = time.perf_counter()
        iterative_batch(d, w, *weights.as_tuple(), horizon, horizon, ap, ae, 1e-6, 1000, rule,
                        *out, conv, its)
        times.append(time.perf_counter() - t0)
        assert conv.all(), "benchmark pair failed to converge"
        iters.append(its.mean())
        b = out[1] - out[0]
        d, w = d + w * TICK + 0.5 * b * TICK**2, w + b * TICK
    skip = 1 if warm else 0  # the first warm tick is a cold start
    return np.array(times[skip:]), np.array(iters[skip:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--m", type=int, default=100, help="pursuers per batch")
    parser.add_argument("--ticks", type=int, default=60, help="receding-horizon ticks")
    args = parser.parse_args()
    weights, horizon, m = GameWeights(), 2.0, args.m
    d, w = initial_states(m)
    solve_game(d, w, weights, horizon, method="iterative")  # compile (or load the cache)
    solve_game(d, w, weights, horizon, method="iterative", step_rule="fixed")

    print(f"weights {weights}, horizon {horizon} s, grid {round(horizon / TICK)} steps, "
          f"M = {m}, {args.ticks} ticks, tol 1e-6")
    print("\nclosed form (riccati)")
    for mm in (1, m, 10 * m):
        dd, ww = initial_states(mm)
        out = [np.empty((mm, 3)) for _ in range(4)]
        t_nb = best(lambda dd=dd, ww=ww, out=out: riccati_batch(
            dd, ww, *weights.as_tuple(), horizon, horizon, *out), 200)
        t_np = best(lambda dd=dd, ww=ww: riccati_numpy(dd, ww, weights, horizon, horizon), 50)
        print(f"  M = {mm:5d}: numba {t_nb * 1e6:8.2f} us/batch {t_nb / mm * 1e6:7.3f} us/pursuer"
              f" | numpy {t_np * 1e6:8.1f} us/batch | ratio {t_np / t_nb:6.1f}")

    print("\niterative method, kernel time per tick for the whole batch")
    for name, rule in (("krylov", KRYLOV), ("fixed", FIXED)):
        count = args.ticks if rule == KRYLOV else max(5, args.ticks // 6)
        for warm in (False, True):
            times, iters = ticks(weights, horizon, m, count, rule, warm)
            label = "warm" if warm else "cold"
            print(f"  {name:6s} {label}: iterations/pursuer mean {iters.mean():6.1f} "
                  f"(min {iters.min():.1f}, max {iters.max():.1f}); batch median "
                  f"{np.median(times) * 1e3:7.3f} ms, max {times.max() * 1e3:7.3f} ms, "
                  f"{np.median(times) / m * 1e6:6.2f} us/pursuer")

    print("\niterative (krylov), numba vs numpy, one cold and one warm tick")
    steps = round(horizon / TICK)
    for label, grids in (("cold", None), ("warm", True)):
        base = solve_game(d, w, weights, horizon, method="iterative").warm if grids else None
        ap0 = shift_grid(base.ap, horizon, TICK) if base else np.zeros((m, steps + 1, 3))
        ae0 = shift_grid(base.ae, horizon, TICK) if base else np.zeros((m, steps + 1, 3))
        out = [np.empty((m, 3)) for _ in range(4)]
        conv = np.empty(m, dtype=np.bool_)
        its = np.empty(m, dtype=np.int64)

        def run_nb(ap0=ap0, ae0=ae0, out=out, conv=conv, its=its):
            iterative_batch(d, w, *weights.as_tuple(), horizon, horizon, ap0.copy(), ae0.copy(),
                            1e-6, 1000, KRYLOV, *out, conv, its)

        def run_np(ap0=ap0, ae0=ae0):
            iterative_numpy(d, w, weights, horizon, steps, horizon, ap0.copy(), ae0.copy(), 1e-6,
                            1000)

        t_nb, t_np = best(run_nb, 20), best(run_np, 5)
        print(f"  {label}: numba {t_nb * 1e3:7.3f} ms, numpy {t_np * 1e3:8.2f} ms, "
              f"ratio {t_np / t_nb:6.1f}")

    t_api = best(lambda: solve_game(d, w, weights, horizon), 200)
    warm = solve_game(d, w, weights, horizon, method="iterative").warm
    t_it = best(lambda: solve_game(d, w, weights, horizon, method="iterative", warm=warm,
                                   advance=TICK), 20)
    print(f"\nsolve_game overhead included: riccati {t_api * 1e6:.1f} us, "
          f"iterative warm (with the grid shift) {t_it * 1e3:.3f} ms for M = {m}")


if __name__ == "__main__":
    main()
