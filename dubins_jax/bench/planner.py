"""`dubins-jax bench planner`: the planner against the paper's NLP, side by side.

`bench_planner` times, on the same random starts, the switching-time shooting planner,
the exact solver, and the paper's method: an NLP by direct transcription (implicit
Euler, 100 intervals, free final time, control bounds, terminal condition on C) solved
by IPOPT through CasADi, an optional benchmark dependency (`pip install '.[bench]'`).
Every plan is flown with the exact arc step and its join time measured the same way
(`planning.evaluate.join_time`), and compared with the exact solution measured the same way.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from ..dynamics import Vehicle
from ..frames import Orbit
from ..planning import PlannerOptions, exact_join, exact_join_batch, plan_starts
from ..planning.evaluate import join_time


def random_starts(n: int, seed: int = 0, half_width: float = 12.0, orbit: Orbit = Orbit()):
    """n starts uniform in [−w, w]² × [−π, π) with ‖p − c‖ > R + 1, shape (n, 3)."""
    rng = np.random.default_rng(seed)
    c = np.asarray(orbit.center)
    out: list[np.ndarray] = []
    while sum(len(o) for o in out) < n:
        p = rng.uniform(-half_width, half_width, (4 * n, 2)) + c
        th = rng.uniform(-np.pi, np.pi, 4 * n)
        keep = np.hypot(*(p - c).T) > orbit.radius + 1.0
        out.append(np.column_stack([p[keep], th[keep]]))
    return np.concatenate(out)[:n]


def _measure(x0s, knots_u, knots_t, vehicle, orbit):
    f = jax.jit(jax.vmap(lambda a, b, c: join_time(a, b, c, vehicle, orbit)))
    return np.array(
        f(jnp.asarray(x0s, jnp.float32), jnp.asarray(knots_u, jnp.float32), jnp.asarray(knots_t, jnp.float32))
    )


# Targets, printed next to what is measured: the shooting planner's marginal plans/s (warm,
# compilation excluded) against IPOPT's on the same starts, and the whole `plan` command on
# one start with an empty compilation cache.
TARGETS = {"shooting_over_nlp": 20.0, "cold_plan_s": 10.0}

#: timed runs of the shooting planner after its warm-up; the median is reported.  Its run
#: is about 2 s on two cores, where a burst of another job shows up whole; IPOPT's is a sum
#: over a minute, which averages such bursts.
SHOOTING_REPEATS = 5


def _time(fn, repeats=1):
    """(the result, the median seconds of `repeats` calls after a warm-up call)."""
    out = fn()  # compile / warm up
    jax.block_until_ready(out)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
    return out, float(np.median(times))


def nlp_plan(casadi, vehicle: Vehicle, orbit: Orbit, n: int = 100):
    """The paper's NLP, built once and solved per start; returns a solve(x0) function."""
    opti = casadi.Opti()
    X = opti.variable(3, n + 1)
    U = opti.variable(1, n)
    T = opti.variable()
    P = opti.parameter(3)
    h = T / n
    u_max = vehicle.u_max
    v = vehicle.speed
    cx, cy = orbit.center
    for k in range(n):
        nxt = X[:, k + 1]
        f = casadi.vertcat(v * casadi.cos(nxt[2]), v * casadi.sin(nxt[2]), U[0, k])
        opti.subject_to(X[:, k + 1] == X[:, k] + h * f)  # implicit Euler
    opti.subject_to(X[:, 0] == P)
    opti.subject_to(opti.bounded(-u_max, U, u_max))
    opti.subject_to(T >= 0.05)
    xn = X[:, n]
    dx, dy = xn[0] - cx, xn[1] - cy
    opti.subject_to(dx * casadi.cos(xn[2]) + dy * casadi.sin(xn[2]) == 0)  # tangent ...
    opti.subject_to(dx * casadi.sin(xn[2]) - dy * casadi.cos(xn[2]) == orbit.radius)  # ... CCW, on C
    opti.minimize(T + 1e-3 * h * casadi.sumsqr(U))
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "max_iter": 1000, "sb": "yes"})

    def solve(x0):
        # The paper's initial guess: a straight line to the bottom of the circle.
        goal = np.array([cx, cy - orbit.radius])
        dist = max(float(np.hypot(*(goal - x0[:2]))), 0.1)
        s = np.linspace(0.0, 1.0, n + 1)
        heading = math.atan2(goal[1] - x0[1], goal[0] - x0[0])
        opti.set_value(P, x0)
        opti.set_initial(
            X, np.vstack([x0[0] + s * (goal[0] - x0[0]), x0[1] + s * (goal[1] - x0[1]), np.full(n + 1, heading)])
        )
        opti.set_initial(U, np.zeros((1, n)))
        opti.set_initial(T, dist / v)
        try:
            sol = opti.solve()
            return float(sol.value(T)), np.asarray(sol.value(U)).reshape(n), True
        except RuntimeError:
            return float(opti.debug.value(T)), np.asarray(opti.debug.value(U)).reshape(n), False

    return solve


def _stats(name, n, seconds, join, exact_join_t, exact_time, planned_time=None):
    """Plans/s and the gap (measured join − measured exact join) / exact time.

    `claimed_gap_*` use the planner's own T instead of the measured join time.
    """
    gap = (join - exact_join_t) / exact_time
    ok = np.isfinite(gap)
    g = gap[ok]
    return {
        "plans_per_s": n / seconds,
        "seconds": seconds,
        "n": int(n),
        "failed": int((~ok).sum()),
        "gap_median": float(np.median(g)) if g.size else math.nan,
        "gap_p95": float(np.quantile(g, 0.95)) if g.size else math.nan,
        "gap_max": float(g.max()) if g.size else math.nan,
        **(
            {}
            if planned_time is None
            else {
                "claimed_gap_median": float(np.median((planned_time - exact_time) / exact_time)),
                "claimed_gap_p95": float(np.quantile((planned_time - exact_time) / exact_time, 0.95)),
            }
        ),
    }


def bench_planner(
    n_starts: int = 1024,
    nlp_starts: int | None = None,
    turn_radius: float = 2.0,
    orbit_radius: float = 2.0,
    seed: int = 0,
    progress=None,
    command_sizes=(1, 1024),
) -> dict:
    """Plans per second and optimality gaps of shooting, exact and NLP, on the same starts;
    then exact plans per second on a batch of 10⁵ starts (10 · n_starts below 1000), with the block
    solver against the reference side by side on min(n_starts, 1024) of them
    (`exact_batch_timings`); then the wall time of the `plan` command on `command_sizes`
    starts, cold and warm; and `targets` (the ratio to the NLP, the cold one-start command)."""
    report = _bench_methods(n_starts, nlp_starts, turn_radius, orbit_radius, seed, progress)
    n_large = 100_000 if n_starts >= 1000 else 10 * n_starts  # quick runs (tests) stay quick
    report["exact_batch"] = exact_batch_timings(n_large, min(n_starts, 1024), turn_radius, orbit_radius, seed)
    if progress:
        progress("exact_batch")
    if command_sizes:
        report["command"] = command_timings(command_sizes, seed, turn_radius, orbit_radius)
    report["targets"] = targets(report)
    return report


def targets(report: dict) -> dict:
    """Each of `TARGETS` as {"value", "target", "met"}; value None where it was not measured
    (no NLP without casadi; no cold start without 1 in `command_sizes`)."""
    res = report["results"]
    nlp = res.get("nlp_ipopt", {}).get("plans_per_s")
    ratio = res["shooting"]["plans_per_s"] / nlp if nlp else None
    cold = report.get("command", {}).get("1", {}).get("cold_s")
    out = {}
    for key, value, met in (
        ("shooting_over_nlp", ratio, ratio is not None and ratio >= TARGETS["shooting_over_nlp"]),
        ("cold_plan_s", cold, cold is not None and cold <= TARGETS["cold_plan_s"]),
    ):
        out[key] = {"value": value, "target": TARGETS[key], "met": bool(met)}
    return out


def _bench_methods(n_starts, nlp_starts, turn_radius, orbit_radius, seed, progress) -> dict:
    vehicle, orbit = Vehicle(1.0, turn_radius), Orbit((0.0, 0.0), orbit_radius)
    x0s = random_starts(n_starts, seed, orbit=orbit)
    n_grid = 20  # plans are timed with a short rollout grid; the knots are what is measured
    results = {}
    # the measuring process's devices (the table may be printed by another, from --json)
    about = {
        "starts": n_starts,
        "turn_radius": turn_radius,
        "orbit_radius": orbit_radius,
        "devices": jax.device_count(),
    }
    exact, t_exact = _time(lambda: exact_join_batch(x0s, vehicle, orbit))  # float64, on the host
    exact_plan = plan_starts(x0s, vehicle, orbit, 0.05, n_grid, options=PlannerOptions(method="exact"))
    exact_join_t = _measure(x0s, exact_plan.knots_controls, exact_plan.knots_durations, vehicle, orbit)
    exact_time = np.asarray(exact.time)
    results["exact"] = _stats("exact", n_starts, t_exact, exact_join_t, exact_join_t, exact_time)
    if progress:
        progress("exact")
    shoot, t_shoot = _time(
        lambda: plan_starts(x0s, vehicle, orbit, 0.05, n_grid, options=PlannerOptions()), SHOOTING_REPEATS
    )
    j = _measure(x0s, shoot.knots_controls, shoot.knots_durations, vehicle, orbit)
    results["shooting"] = _stats(
        "shooting", n_starts, t_shoot, j, exact_join_t, exact_time, np.asarray(shoot.time_to_orbit)
    )
    results["shooting"]["converged"] = float(np.mean(np.asarray(shoot.converged)))
    if progress:
        progress("shooting")
    try:
        import casadi
    except ImportError:
        results["nlp_ipopt"] = {"skipped": "casadi is not installed: pip install '.[bench]'"}
        return {"results": results, **about}
    m = n_starts if nlp_starts is None else min(nlp_starts, n_starts)
    solve = nlp_plan(casadi, vehicle, orbit)
    seconds, times, control_rows, solved = 0.0, [], [], []
    for i in range(m):
        t0 = time.perf_counter()
        t_final, u, good = solve(x0s[i])
        seconds += time.perf_counter() - t0
        times.append(max(t_final, 0.0))
        control_rows.append(u)
        solved.append(good)
    controls = np.asarray(control_rows)
    durations = np.repeat(np.asarray(times)[:, None] / controls.shape[1], controls.shape[1], axis=1)
    j = _measure(x0s[:m], controls, durations, vehicle, orbit)
    j[~np.asarray(solved)] = np.nan
    results["nlp_ipopt"] = _stats("nlp_ipopt", m, seconds, j, exact_join_t[:m], exact_time[:m], np.asarray(times))
    results["nlp_ipopt"]["solver_failed"] = int(m - np.sum(solved))
    if progress:
        progress("nlp_ipopt")
    return {"results": results, **about}


def exact_batch_timings(
    n_large: int, n_reference: int, turn_radius: float = 2.0, orbit_radius: float = 2.0, seed: int = 0
) -> dict:
    """Exact plans per second on a large batch (what a basin map needs: T* for every start),
    and, on its first `n_reference` starts, the block solver against the original
    chunk-of-128 code (`exact_join(..., reference=True)`) side by side, on one thread (the
    default) and on two, with whether the numbers agree to the bit.
    """
    vehicle, orbit = Vehicle(1.0, turn_radius), Orbit((0.0, 0.0), orbit_radius)
    x0s = random_starts(n_large, seed, orbit=orbit)
    sub = x0s[:n_reference]
    t0 = time.perf_counter()
    ref = exact_join(sub, vehicle, orbit, reference=True)
    t_ref = time.perf_counter() - t0
    t0 = time.perf_counter()
    one = exact_join(sub, vehicle, orbit, threads=1)
    t_one = time.perf_counter() - t0
    t0 = time.perf_counter()
    fast = exact_join(sub, vehicle, orbit, threads=2)
    t_fast = time.perf_counter() - t0
    t0 = time.perf_counter()
    exact_join(x0s, vehicle, orbit)
    t_large = time.perf_counter() - t0
    same = all(np.array_equal(getattr(a, f), getattr(ref, f)) for a in (one, fast) for f in ref._fields)
    return {
        "starts": int(n_large),
        "plans_per_s": n_large / t_large,
        "seconds": t_large,
        "reference_starts": int(n_reference),
        "reference_plans_per_s": n_reference / t_ref,
        "one_thread_plans_per_s": n_reference / t_one,
        "two_threads_plans_per_s": n_reference / t_fast,
        "bitwise_equal": bool(same),
    }


def command_timings(sizes=(1, 1024), seed: int = 0, turn_radius: float = 2.0, orbit_radius: float = 2.0) -> dict:
    """Wall time of the whole `dubins-jax plan` command, as a user runs it: a fresh Python
    process each time, Python start-up included, first with an empty persistent compilation
    cache (cold), then again with the cache that run left (warm).

    Returns:
        {str(n): {"cold_s": ..., "warm_s": ..., "same_result": bool}} per number of starts.
    """
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            starts = Path(tmp) / f"starts_{n}.npy"
            np.save(starts, random_starts(n, seed, orbit=Orbit((0.0, 0.0), orbit_radius)))
            env = {**os.environ, "DUBINS_JAX_CACHE_DIR": str(Path(tmp) / f"cache_{n}")}
            env.pop("DUBINS_JAX_CACHE", None)
            row, files = {}, []
            for phase in ("cold", "warm"):
                res = Path(tmp) / f"plan_{n}_{phase}.h5"
                t0 = time.perf_counter()
                done = subprocess.run(
                    [
                        sys.executable,
                        "-m",
                        "dubins_jax",
                        "plan",
                        "--starts",
                        str(starts),
                        "--out",
                        str(res),
                        "--turn-radius",
                        str(turn_radius),
                        "--orbit-radius",
                        str(orbit_radius),
                    ],
                    env=env,
                    capture_output=True,
                    text=True,
                )
                row[f"{phase}_s"] = time.perf_counter() - t0
                if done.returncode != 0:
                    raise RuntimeError(f"plan command failed: {done.stderr.strip()[-500:]}")
                files.append(res)
            with h5py.File(files[0]) as a, h5py.File(files[1]) as b:
                row["same_result"] = all(np.array_equal(a["plan"][k][()], b["plan"][k][()]) for k in a["plan"])
            out[str(n)] = row
    return out


def format_planner(report: dict) -> str:
    """The table `dubins-jax bench planner` prints, with the ratios to the NLP."""
    res = report["results"]
    nlp = res.get("nlp_ipopt", {}).get("plans_per_s")
    head = (
        f"{'method':<11}{'plans/s':>11}{'vs NLP':>9}{'gap med':>10}{'gap p95':>10}{'gap max':>10}"
        f"{'failed':>8}{'starts':>8}"
    )
    lines = [
        f"planner benchmark: r = {report['turn_radius']}, R = {report['orbit_radius']}, "
        f"{report['starts']} random starts, {report.get('devices', jax.device_count())} device(s)",
        head,
        "-" * len(head),
    ]
    for name in ("shooting", "exact", "nlp_ipopt"):
        r = res.get(name, {})
        if "skipped" in r:
            lines.append(f"{name:<11}  skipped: {r['skipped']}")
            continue
        ratio = f"{r['plans_per_s'] / nlp:.1f}x" if nlp else "-"
        lines.append(
            f"{name:<11}{r['plans_per_s']:>11.1f}{ratio:>9}{r['gap_median']:>10.2%}"
            f"{r['gap_p95']:>10.2%}{r['gap_max']:>10.2%}{r['failed']:>8}{r['n']:>8}"
        )
    lines.append(
        "plans/s: warm, compilation excluded (shooting: the median of "
        f"{SHOOTING_REPEATS} runs on all {report['starts']} starts; NLP: one start at a time, summed)"
    )
    lines.append(
        "gap: (join time of the plan flown with the exact arc step − the same for the exact "
        "solution) / exact time; failed: did not stay on C (2% R, 0.02 rad) for 2 s"
    )
    eb = report.get("exact_batch")
    if eb:
        ref = eb["reference_plans_per_s"]
        lines.append(
            f"exact, {eb['starts']} starts in one batch: {eb['plans_per_s']:.1f} plans/s ({eb['seconds']:.1f} s); "
            f"on {eb['reference_starts']} of them, side by side: reference (chunks of 128) "
            f"{ref:.1f}/s, blocks on one thread {eb['one_thread_plans_per_s']:.1f}/s "
            f"({eb['one_thread_plans_per_s'] / ref:.1f}x), on two threads "
            f"{eb['two_threads_plans_per_s']:.1f}/s ({eb['two_threads_plans_per_s'] / ref:.1f}x), "
            f"bitwise equal: {eb['bitwise_equal']}"
        )
    for n, row in report.get("command", {}).items():
        lines.append(
            f"dubins-jax plan, {n} start(s), whole command: cold cache {row['cold_s']:.1f} s, "
            f"warm {row['warm_s']:.1f} s, same result: {row['same_result']}"
        )
    t = report.get("targets") or targets(report)
    r, c = t["shooting_over_nlp"], t["cold_plan_s"]
    ratio = "not measured (no NLP)"
    if r["value"] is not None:
        ratio = f"{r['value']:.1f}x (target >= {r['target']:g}x: {'met' if r['met'] else 'MISSED'})"
    cold = "not measured (--command-starts without 1)"
    if c["value"] is not None:
        cold = f"{c['value']:.1f} s (target <= {c['target']:g} s: {'met' if c['met'] else 'MISSED'})"
    lines.append(f"target: shooting plans/s over the NLP's: {ratio}")
    lines.append(f"target: one plan from a cold start (the whole command, empty cache): {cold}")
    return "\n".join(lines)
