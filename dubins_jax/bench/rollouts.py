"""`dubins-jax bench` (rollouts): closed-loop steps per second, measured side by side.

Workload: S = 65,536 starts × N = 1,000 steps of dt = 0.05, metrics only
(no trajectory kept, no per-step noise), the default study's disturbed starts around
the paper's start, and a reference of 1,200 points (the nominal plan, then the orbit).
Every JAX controller runs in float32 and float64 on the same starts and reference;
compilation (`lower().compile()`) is timed apart from the runs.  Side by side, the
same loiter-CLF loop runs as NumPy, as Numba (if installed) and as one fused
elementwise XLA step over all S·N elements at once (no scan), and as `roofline_clf`, a
C kernel compiled for this machine when the benchmark runs (`roofline`: the machine's limit
for this arithmetic, which the CLF's rate is measured against).  Every built-in is timed
against the CLF (its time per step over the CLF's).  A run's time is the median of `repeats`
runs after one warm-up run.
"""

from __future__ import annotations

import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ..closed_loop import closed_loop_step, rollout_batch
from ..config import Config
from ..controllers import ClfGains, Controller, kbar, top_rate
from ..disturbances import disturbed_starts, sample_keys, study_keys
from ..frames import body_frame
from ..metrics import metrics_init
from ..reference import Reference
from ..study import centred, nominal_plan, sim_params
from ..window_search import kernel_status
from .baselines import constants, numba_available, numba_clf, numpy_clf
from .roofline import Kernel, compiler

BUILTIN_NAMES = ("mclf", "mclf_paper", "tvlqr", "pure_pursuit", "vector_field", "kanayama_v")
CONTROLLERS = ("clf", "user_clf", *BUILTIN_NAMES, "open_loop")


def _user_clf_act(gains, obs, carry):
    xbar = body_frame(obs.state, obs.orbit)[0]
    return kbar(xbar, gains, top_rate(obs.vehicle, obs.orbit)), carry


# The loiter CLF written as a user would write it, through the public contract: the law k̄(x̄),
# whose rate the harness clips (no `clipped` flag), where the built-in `clf` clips its own.  The
# same arithmetic, so it must run as fast as the built-in (and give the same summary).
USER_CLF = Controller(act=_user_clf_act, gains=ClfGains(), name="user_clf")
DTYPES = ("float32", "float64")
REFERENCE_POINTS = 1200

# Targets (CPU, float32), printed next to the measured ratios.
TARGETS = {
    "clf_over_numpy": 3.0,
    "clf_over_numba": 1.0,
    "clf_over_fused": 0.6,
    "clf_over_roofline": 0.5,
    "roofline_over_best_baseline": 1.0,
    "user_clf_over_clf": 0.95,
    **{f"{name}_time_per_step_over_clf": 2.0 for name in BUILTIN_NAMES},
    "compile_s": 5.0,
    "summary_rel_diff": 1e-3,
    "summary_rel_diff_float32": 1e-4,
}


def _median_time(fn, repeats: int):
    """(median seconds of `repeats` calls after a warm-up call, the warm-up's result)."""
    result = fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), result


def _summary(m):
    """The summary statistics compared across dtypes and implementations."""
    out = {
        "captured": float(np.mean(m["captured"])),
        "reached": float(np.mean(m["reached"])),
        "final_error_median": float(np.median(m["final_error"])),
        "control_cost_mean": float(np.mean(m["control_cost"])),
    }
    t = np.asarray(m["t_reach"], float)
    out["t_reach_median"] = float(np.nanmedian(t)) if np.isfinite(t).any() else float("nan")
    return out


def _baseline_metrics(result, n_steps: int, dt: float):
    reach, last_out, cost, final_error = result
    return {
        "captured": last_out < n_steps,
        "reached": reach >= 0,
        "t_reach": np.where(reach >= 0, reach * dt, np.nan),
        "final_error": final_error,
        "control_cost": cost,
    }


def workload(samples: int, n_steps: int, seed: int = 0):
    """Starts (S, 3), keys (S, 2), reference and params of the benchmark, in float32."""
    cfg = Config()
    params = sim_params(cfg, jnp.float32)
    plan = nominal_plan(cfg, jnp.float32, n_steps=max(REFERENCE_POINTS, n_steps + 30) - 1)
    ref = plan.reference()
    keys = study_keys(seed)
    idx = jnp.arange(samples)
    x0s = disturbed_starts(
        keys.start,
        idx,
        jnp.asarray(centred(cfg, cfg.start.nominal), jnp.float32),
        params.disturbance,
        cfg.disturbance.kind,
    )
    return cfg, params, ref, np.asarray(x0s), np.asarray(sample_keys(keys.noise, idx))


def _cast(tree, dtype):
    return jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, dtype) if jnp.issubdtype(jnp.asarray(a).dtype, jnp.floating) else a, tree
    )


def interleaved_ratio(runs, repeats):
    """The speed of the second of two compiled runs (`bench_jax`'s, already warm) over the
    first's, timed alternately, run for run, so that the machine's drifts (another process, a
    frequency change) fall on both alike: {"first_s", "second_s" (medians), "ratio" (first's
    median over second's: a speed ratio), "runs"}."""
    n = max(int(repeats), 7)
    times: list[list[float]] = [[], []]
    for _ in range(n):
        for k, run in enumerate(runs):
            t0 = time.perf_counter()
            run()
            times[k].append(time.perf_counter() - t0)
    a, b = float(np.median(times[0])), float(np.median(times[1]))
    return {"first_s": a, "second_s": b, "ratio": a / b, "runs": n}


def bench_jax(controller, params, ref, x0s, keys, n_steps, repeats):
    """One controller in the dtype of `x0s`: (steps/s, compile time, temp memory, summary;
    the compiled run, warm, for `interleaved_ratio`)."""
    window = Config().tracker.window
    t0 = time.perf_counter()
    compiled = rollout_batch.lower(controller, params, x0s, keys, ref, n_steps, window=window).compile()
    compile_s = time.perf_counter() - t0
    run = lambda: jax.block_until_ready(compiled(params, x0s, keys, ref))
    seconds, out = _median_time(run, repeats)
    metrics = {k: np.asarray(v) for k, v in out.metrics._asdict().items()}
    mem = compiled.memory_analysis()
    temp = int(getattr(mem, "temp_size_in_bytes", -1)) if mem is not None else -1
    report = {
        "steps_per_s": x0s.shape[0] * n_steps / seconds,
        "compile_s": compile_s,
        "seconds": seconds,
        "temp_bytes": temp,
        "summary": _summary(metrics),
    }
    return report, run


def bench_fused(params, ref, x0s, n_steps, repeats):
    """`xla_fused_clf`: the rollout's own loop body applied once to all S·N elements."""
    s = x0s.shape[0]
    e = s * n_steps
    body = closed_loop_step("clf", params, ref, None, n_steps)
    mesh = Mesh(np.asarray(jax.devices()), ("elements",))
    sharded = NamedSharding(mesh, PartitionSpec("elements"))

    def prepare(x0s):
        x = jnp.tile(x0s, (n_steps, 1))  # element e is sample e mod S at step e // S
        carry = jax.vmap(lambda s: ((s[0], s[1], s[2]), (), metrics_init(s, params.orbit, params.delta), ()))(x)
        return carry, (jnp.arange(e, dtype=jnp.int32) // s)

    prepare = jax.jit(prepare, out_shardings=sharded)
    step_all = jax.jit(jax.vmap(lambda c, i: body(c, i)[0]), donate_argnums=0)
    args = prepare(jnp.asarray(x0s))
    t0 = time.perf_counter()
    compiled = step_all.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    del args
    times = []
    for r in range(repeats + 1):  # the first run warms up; inputs are donated, so rebuilt
        args = jax.block_until_ready(prepare(jnp.asarray(x0s)))
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        if r:
            times.append(time.perf_counter() - t0)
        del args, out
    seconds = float(np.median(times))
    return {"steps_per_s": e / seconds, "compile_s": compile_s, "seconds": seconds}


def bench_baseline(name, params, x0s, n_steps, repeats):
    c = constants(params)
    fn = {"numpy_clf": numpy_clf, "numba_clf": numba_clf}[name]
    t0 = time.perf_counter()
    fn(x0s[:2], 1, c)  # compiles (Numba), trivial for NumPy
    compile_s = time.perf_counter() - t0 if name == "numba_clf" else 0.0
    seconds, result = _median_time(lambda: fn(x0s, n_steps, c), repeats)
    summary = _summary(_baseline_metrics(result, n_steps, float(params.dt)))
    return {
        "steps_per_s": x0s.shape[0] * n_steps / seconds,
        "compile_s": compile_s,
        "seconds": seconds,
        "summary": summary,
    }


def bench_roofline(params, x0s, n_steps, repeats):
    """`roofline_clf`: the C kernel (`roofline`) in the dtype of `x0s`; build time as its compile time."""
    c = constants(params)
    t0 = time.perf_counter()
    kernel = Kernel(x0s.dtype)
    compile_s = time.perf_counter() - t0
    try:
        seconds, result = _median_time(lambda: kernel(x0s, n_steps, c), repeats)
    finally:
        kernel.close()
    return {
        "steps_per_s": x0s.shape[0] * n_steps / seconds,
        "compile_s": compile_s,
        "seconds": seconds,
        "summary": _summary(_baseline_metrics(result, n_steps, float(params.dt))),
        "compiler": kernel.flags,
        "threads": int(os.environ.get("OMP_NUM_THREADS") or os.cpu_count() or 1),
    }


def machine() -> dict:
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    mem = None
    try:
        with open("/proc/meminfo") as f:
            mem = int(next(line.split()[1] for line in f if line.startswith("MemTotal"))) // 1024
    except (OSError, StopIteration):
        pass
    numba_version = None
    if numba_available():
        import numba

        numba_version = numba.__version__
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "memory_mib": mem,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "numba": numba_version,
        "backend": jax.default_backend(),
        "devices": jax.device_count(),
        "device_kind": jax.devices()[0].device_kind,
    }


def bench_rollouts(
    samples: int = 65536, n_steps: int = 1000, repeats: int = 3, fused: bool = True, progress=None
) -> dict:
    """Run every measurement; returns the report (see `format_rollouts`, `--json`)."""
    say = progress or (lambda msg: None)
    cfg, params32, ref32, x0s32, keys = workload(samples, n_steps)
    results = {}
    for dtype in DTYPES:
        suffix = "" if dtype == "float32" else ":" + dtype
        with jax.enable_x64(dtype == "float64"):
            params, ref = _cast(params32, dtype), _cast(Reference(*ref32), dtype)
            x0s = jnp.asarray(x0s32, dtype)
            runs = {}
            for c in CONTROLLERS:
                say(f"{c} {dtype}")
                ctrl: str | Controller
                ctrl, p = c, params
                if c == "user_clf":  # its gains travel in params, as rollout_batch would put them
                    ctrl, p = USER_CLF, params._replace(gains={**params.gains, "user_clf": params.gains["clf"]})
                report, runs[c] = bench_jax(ctrl, p, ref, x0s, jnp.asarray(keys), n_steps, repeats)
                results[c + suffix] = {"dtype": dtype, **report}
            say(f"user_clf against clf, alternately {dtype}")
            results["user_clf_pair" + suffix] = {
                "dtype": dtype,
                **interleaved_ratio((runs["clf"], runs["user_clf"]), repeats),
            }
            if fused:
                say(f"xla_fused_clf {dtype}")
                results["xla_fused_clf" + suffix] = {"dtype": dtype, **bench_fused(params, ref, x0s, n_steps, repeats)}
        host = x0s32.astype(dtype)
        say(f"roofline_clf {dtype}")
        if compiler() is None:
            results["roofline_clf" + suffix] = {"dtype": dtype, "skipped": "no C compiler (gcc or cc, or $CC)"}
        else:
            results["roofline_clf" + suffix] = {"dtype": dtype, **bench_roofline(params32, host, n_steps, repeats)}
        for name in ("numpy_clf", "numba_clf"):
            if name == "numba_clf" and not numba_available():
                results[name + suffix] = {"dtype": dtype, "skipped": "numba is not installed (pip install '.[bench]')"}
                continue
            say(f"{name} {dtype}")
            results[name + suffix] = {"dtype": dtype, **bench_baseline(name, params32, host, n_steps, repeats)}
    return {
        "results": results,
        "machine": machine(),
        "workload": {
            "samples": samples,
            "steps": n_steps,
            "dt": cfg.dt,
            "reference_points": int(ref32.states.shape[0]),
            "repeats": repeats,
            "window": cfg.tracker.window,
            "noise": "none (metrics only)",
        },
        "ratios": ratios(results),
        "targets": TARGETS,
        "search": search_status(),
    }


def search_status() -> dict:
    """Which window search the trackers ran, per dtype: the compiled kernel or the pure-JAX search,
    and why (`window_search.kernel_status`)."""
    out = {}
    for dtype in DTYPES:
        with jax.enable_x64(dtype == "float64"):
            if jax.default_backend() == "cpu":
                out[dtype] = kernel_status(np.dtype(dtype))
            else:
                out[dtype] = f"pure JAX (the {jax.default_backend()} backend)"
    return out


def _sps(results, name):
    r = results.get(name, {})
    return r.get("steps_per_s")


def ratios(results: dict) -> dict:
    """The ratios the targets are stated in, per dtype (None where a side is missing)."""
    out = {}
    for suffix in ("", ":float64"):
        clf = _sps(results, "clf" + suffix)
        div = lambda a, b: (a / b) if a and b else None
        out["clf_over_numpy" + suffix] = div(clf, _sps(results, "numpy_clf" + suffix))
        out["clf_over_numba" + suffix] = div(clf, _sps(results, "numba_clf" + suffix))
        out["clf_over_fused" + suffix] = div(clf, _sps(results, "xla_fused_clf" + suffix))
        out["clf_over_roofline" + suffix] = div(clf, _sps(results, "roofline_clf" + suffix))
        others = [_sps(results, n + suffix) for n in ("numpy_clf", "numba_clf", "xla_fused_clf", "clf")]
        best = max((v for v in others if v), default=None)
        out["roofline_over_best_baseline" + suffix] = div(_sps(results, "roofline_clf" + suffix), best)
        for name in BUILTIN_NAMES:
            out[f"{name}_time_per_step_over_clf" + suffix] = div(clf, _sps(results, name + suffix))
        pair = results.get("user_clf_pair" + suffix)  # measured alternately: the less noisy ratio
        out["user_clf_over_clf" + suffix] = pair["ratio"] if pair else div(_sps(results, "user_clf" + suffix), clf)
        out["open_loop_time_per_step_over_clf" + suffix] = div(clf, _sps(results, "open_loop" + suffix))
    out["compile_s_max"] = max(results[c + s]["compile_s"] for c in CONTROLLERS for s in ("", ":float64"))
    pairs = [(c, results[c]["summary"], results[c + ":float64"]["summary"]) for c in CONTROLLERS]
    out["summary_rel_diff_max"], out["summary_rel_diff_where"] = _worst_rel_diff(pairs)
    # the float32 summaries of the formulations that change round-off (the roofline kernel's
    # exponential, NumPy's and Numba's sin/cos/exp) against the JAX CLF's float64 ones
    f64 = results.get("clf:float64", {}).get("summary")
    pairs = [(c, results.get(c, {}).get("summary"), f64) for c in ("roofline_clf", "numpy_clf", "numba_clf")]
    worst = _worst_rel_diff([p for p in pairs if p[1] and p[2]], skip=("t_reach_median",))
    out["summary_rel_diff_float32_max"], out["summary_rel_diff_float32_where"] = worst
    return out


def _worst_rel_diff(pairs, skip=()) -> tuple[float, str | None]:
    """The largest |a − b| / max(1, |b|) over the finite statistics of (name, a, b) summary pairs,
    and where ("name.statistic"; None if there is none)."""
    worst: tuple[float, str | None] = (0.0, None)
    for c, a, b in pairs:
        for k in a:
            if k not in skip and np.isfinite(a[k]) and np.isfinite(b[k]):
                d = abs(a[k] - b[k]) / max(1.0, abs(b[k]))
                if d >= worst[0]:
                    worst = (d, f"{c}.{k}")
    return worst


def format_rollouts(report: dict) -> str:
    r, w, m, q = report["results"], report["workload"], report["machine"], report["ratios"]
    lines = [
        f"rollouts: {w['samples']:,} starts x {w['steps']:,} steps (dt {w['dt']}), metrics only, "
        f"reference {w['reference_points']:,} points, median of {w['repeats']}",
        f"machine: {m['cpu']}, {m['cores']} cores, {m['backend']} backend with {m['devices']} "
        f"device(s); jax {m['jax']}, numpy {m['numpy']}, numba {m['numba'] or 'not installed'}",
    ]
    if report.get("search"):
        lines.append("trackers' window search: " + "; ".join(f"{d} {v}" for d, v in report["search"].items()))
    lines.append(f"{'name':<16}{'dtype':<10}{'M steps/s':>11}{'compile s':>11}{'captured':>10}{'err med':>10}")
    for name, e in r.items():
        base = name.split(":")[0]
        if "skipped" in e:
            lines.append(f"{base:<16}{e['dtype']:<10}  skipped: {e['skipped']}")
            continue
        if "ratio" in e:  # the alternating pair: its ratio is printed with the targets below
            lines.append(
                f"{base:<16}{e['dtype']:<10}  clf {e['first_s']:.3f} s, user_clf {e['second_s']:.3f} s per run "
                f"(medians of {e['runs']} alternating runs)"
            )
            continue
        s = e.get("summary")
        cap = f"{s['captured']:.2%}" if s else ""
        err = f"{s['final_error_median']:.4f}" if s else ""
        lines.append(
            f"{base:<16}{e['dtype']:<10}{e['steps_per_s'] / 1e6:>11.1f}{e['compile_s']:>11.2f}{cap:>10}{err:>10}"
        )
    t = report["targets"]

    def ratio(key, target, fmt, better):
        v = q.get(key)
        if v is None:
            return f"{key}: n/a"
        ok = v >= target if better == ">=" else v <= target
        return f"{key} {fmt.format(v)} (target {better} {fmt.format(target)}: {'met' if ok else 'MISSED'})"

    lines.append("ratios, float32:")
    lines.append("  " + ratio("clf_over_numpy", t["clf_over_numpy"], "{:.2f}x", ">="))
    lines.append("  " + ratio("clf_over_numba", t["clf_over_numba"], "{:.2f}x", ">="))
    lines.append("  " + ratio("clf_over_fused", t["clf_over_fused"], "{:.0%}", ">="))
    lines.append(
        "  "
        + ratio("clf_over_roofline", t["clf_over_roofline"], "{:.0%}", ">=")
        + " [the CLF against the compiled C kernel of the same arithmetic]"
    )
    lines.append(
        "  "
        + ratio("roofline_over_best_baseline", t["roofline_over_best_baseline"], "{:.2f}x", ">=")
        + " [the kernel against the fastest of numpy, numba, fused XLA and clf]"
    )
    for name in BUILTIN_NAMES:
        key = f"{name}_time_per_step_over_clf"
        lines.append("  " + ratio(key, t[key], "{:.2f}x", "<="))
    lines.append(
        "  "
        + ratio("user_clf_over_clf", t["user_clf_over_clf"], "{:.2f}x", ">=")
        + " [the CLF as a user's Controller against the built-in, timed alternately]"
    )
    lines.append("  " + ratio("compile_s_max", t["compile_s"], "{:.2f} s", "<="))
    lines.append(
        "  "
        + ratio("summary_rel_diff_max", t["summary_rel_diff"], "{:.1e}", "<=")
        + f" [float32 vs float64, largest at {q['summary_rel_diff_where']}]"
    )
    lines.append(
        "  "
        + ratio("summary_rel_diff_float32_max", t["summary_rel_diff_float32"], "{:.1e}", "<=")
        + " [float32 kernels of another round-off vs the float64 CLF, largest at "
        + f"{q['summary_rel_diff_float32_where']}]"
    )
    f64 = [f"{k.split(':')[0]} {v:.2f}x" for k, v in q.items() if k.endswith(":float64") and v]
    lines.append("ratios, float64: " + ", ".join(f64))
    temp = {c: r[c].get("temp_bytes", -1) for c in CONTROLLERS}
    full = w["samples"] * w["steps"] * 4
    lines.append(
        "temporary memory (float32): "
        + ", ".join(f"{c} {b / 2**20:.1f} MiB" for c, b in temp.items())
        + f"; one samples x steps float32 array would be {full / 2**20:.0f} MiB"
    )
    return "\n".join(lines)
