"""`dubins-jax bench rare`: failure probabilities near 1e-6, each method side by side.

Cases (start offsets (1, 1, 0.2) as in the paper; H = 400 steps of 0.05 s):
    vector_field  t_reach>13, start offsets only (D = 3)
    vector_field  t_reach>13, with per-step control noise σ_u = 0.05 (D = 3 + 400·4)
For each: falsify (its β, Φ(−β), the most likely failure of plain Monte Carlo with 1e6
samples for comparison), importance sampling around falsify's design points, cross-entropy
and subset simulation with 1e5 rollouts each, and the plain Monte-Carlo sample size that the
same CoV would need, (1 − p)/(p·CoV²), as a ratio.  Also: the measured cost of one gradient
row against one rollout, and the 95% intervals' coverage on the linear limit state
(p = Φ(−β) exactly) over repeated runs.

`bench rare --peers` (`compare_peers`) instead runs ours (`estimators.METHODS`) and the
established tools (`peers.PEERS`, OpenTURNS) side by side on cases of known p, over several
seeds, each on the same rollout budget: rollouts, |log10(p̂/p)| (median and worst over the
seeds), how often the 95% interval holds p, how often ours flag their interval as untrusted,
and wall time.
(p = Φ(−β) exactly) over repeated runs.  Last, plain Monte Carlo's rollouts per second on its
device path against its host path, for these cases and those of `rare_events.truths`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import Any

import jax
import numpy as np

from ..config import from_dict
from ..rare_events.bank import BANK as PEER_CASES
from ..rare_events.estimators import cross_entropy, importance_sampling, monte_carlo, subset_simulation
from ..rare_events.falsification import FalsifyOptions, falsify, normal_sf
from ..rare_events.limit_state import evaluate, linear_limit_state, problem_from_config, rollout_limit_state
from ..rare_events.margins import parse_spec
from ..rare_events.methods import METHODS, estimate
from ..rare_events.truths import CASES as TRUTH_CASES
from .peers import DETERMINISTIC, PEERS, run_peer

CASES = {
    "vf_start": {"controller": "vector_field", "spec": "t_reach>13", "overrides": {"horizon": 20.0}},
    "vf_noise": {
        "controller": "vector_field",
        "spec": "t_reach>13",
        "overrides": {"horizon": 20.0, "disturbance": {"control_sigma": 0.05}},
    },
}


def _problem(case):
    cfg = from_dict({**case["overrides"], "controllers": [case["controller"]]})
    return cfg, problem_from_config(cfg, case["controller"], parse_spec(case["spec"]))


def _row(est, seconds):
    return {
        "p": est.p,
        "ci": list(est.ci),
        "cov": est.cov,
        "rollouts": est.rollouts,
        "seconds": seconds,
        "mc_needed": (1 - est.p) / (est.p * 0.09) if est.p > 0 else math.inf,
        **{k: v for k, v in est.info.items() if isinstance(v, (int, float, bool))},
    }


def grad_cost(ls, dim, rows: int = 64, repeats: int = 3) -> dict:
    """Seconds of one value-and-gradient batch against one rollout batch of `rows` (warm)."""
    z = np.random.default_rng(0).standard_normal((rows, dim))
    ls.g(z), ls.value_and_grad(z)
    tf, tg = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        ls.g(z)
        tf.append(time.perf_counter() - t)
        t = time.perf_counter()
        ls.value_and_grad(z)
        tg.append(time.perf_counter() - t)
    return {
        "forward_s": float(np.median(tf)),
        "grad_s": float(np.median(tg)),
        "ratio": float(np.median(tg) / np.median(tf)),
    }


def coverage(repeats: int = 20, beta: float = 4.75, dims=(3, 500), budget: int = 100_000) -> dict:
    """Fraction of `repeats` runs whose 95% interval holds Φ(−β), and the spread of p̂ against
    the reported CoV, on the linear limit state (no rollouts)."""
    p = normal_sf(beta)
    out = {}
    for d in dims:
        ls = linear_limit_state(beta, d, np.ones(d))
        for m in ("is", "ce", "subset"):
            ests = [estimate(m, ls, jax.random.PRNGKey(1000 + i), budget) for i in range(repeats)]
            ps = np.array([e.p for e in ests])
            out[f"{m}:D={d}"] = {
                "covered": float(np.mean([e.ci[0] <= p <= e.ci[1] for e in ests])),
                "observed_cov": float(ps.std(ddof=1) / p),
                "reported_cov": float(np.mean([e.cov for e in ests])),
                "mean_rel_error": float(ps.mean() / p - 1),
            }
    return {"exact_p": p, "repeats": repeats, "results": out}


def _rates(paths: dict, key, n: dict, chunk: int, repeats: int) -> dict:
    """Rollouts per second of `monte_carlo` on each of `paths` (name → `LimitState`), after one
    warm-up chunk each, timed in turns `repeats` times (the median), so that a change of load
    during the run falls on every path alike."""
    for name, ls in paths.items():
        monte_carlo(ls, key, min(n[name], chunk), chunk)
    seconds: dict = {name: [] for name in paths}
    for _ in range(repeats):
        for name, ls in paths.items():
            t = time.perf_counter()
            monte_carlo(ls, key, n[name], chunk)
            seconds[name].append(time.perf_counter() - t)
    return {
        name: {"n": n[name], "seconds": float(np.median(s)), "rollouts_per_s": n[name] / float(np.median(s))}
        for name, s in seconds.items()
    }


def _trajectory_g(problem) -> Callable:
    """g of every row from the trajectory-keeping rollout (what the limit state's g of a time
    spec runs)."""

    def g(z) -> np.ndarray:
        ev: Any = evaluate(problem, z)
        return np.asarray(ev.margin.value, np.float64)

    return g


def mc_rates(
    names=None,
    n_device: int = 131_072,
    n_host: int = 32_768,
    chunk: int = 16384,
    seed: int = 0,
    repeats: int = 3,
    progress=None,
) -> dict:
    """Plain Monte Carlo's rollouts per second on its two paths, side by side in one run.

    device: `LimitState.failures` (z drawn, rolled out without trajectories and reduced on the
    device); host: NumPy draws and `LimitState.g` on every row (for a final_error spec g is
    itself metrics-only, so the trajectory-keeping g is timed too, as `host_trajectories`).

    Args:
        names: case names of `CASES` and `truths.CASES` (default: all of both).
        n_device, n_host: rollouts timed on each path (after a warm-up chunk).
        chunk: rows per chunk, both paths.
        repeats: timed turns (the median is reported).
    """
    say = progress or (lambda msg: None)
    out = {}
    for name in names or (*CASES, *TRUTH_CASES):
        if name in TRUTH_CASES:
            t = TRUTH_CASES[name]
            problem = problem_from_config(from_dict(t.config), t.controller, parse_spec(t.spec))
        else:
            problem = _problem(CASES[name])[1]
        ls = rollout_limit_state(problem)
        key = jax.random.PRNGKey(seed)
        say(f"{name}: plain Monte Carlo rollouts/s, device and host paths")
        paths = {"device": ls, "host": ls._replace(failures=None)}
        if problem.spec.kind == "final_error":
            paths["host_trajectories"] = ls._replace(failures=None, g=_trajectory_g(problem))
        n = {p: n_device if p == "device" else n_host for p in paths}
        row: dict[str, Any] = {
            "dim": problem.dim,
            "n_steps": problem.n_steps,
            "spec": problem.spec.text,
            **_rates(paths, key, n, chunk, repeats),
        }
        row["speedup"] = row["device"]["rollouts_per_s"] / row.get("host_trajectories", row["host"])["rollouts_per_s"]
        out[name] = row
    return out


def format_mc_rates(rates: dict) -> str:
    """`mc_rates` as a Markdown table."""
    lines = [
        "Plain Monte Carlo, rollouts/s (device: z drawn and reduced on the device, no trajectories; "
        "host: NumPy draws, g of every row):",
        "",
        "| case | spec | D | H | device | host | host, trajectories kept | device ÷ trajectories kept |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, r in rates.items():
        traj = r.get("host_trajectories", r["host"])["rollouts_per_s"]
        lines.append(
            f"| {name} | {r['spec']} | {r['dim']} | {r['n_steps']} | {r['device']['rollouts_per_s']:,.0f} | "
            f"{r['host']['rollouts_per_s']:,.0f} | {traj:,.0f} | {r['speedup']:.1f}× |"
        )
    return "\n".join(lines)


def bench_rare(
    budget: int = 100_000, mc_samples: int = 1_000_000, seed: int = 0, cases=None, repeats: int = 20, progress=None
) -> dict:
    """Run every case (see the module notes); returns a JSON-able report."""
    say = progress or (lambda msg: None)
    report: dict[str, Any] = {"budget": budget, "mc_samples": mc_samples, "cases": {}}
    for name in cases or CASES:
        case = CASES[name]
        _cfg, problem = _problem(case)
        ls = rollout_limit_state(problem)
        key = jax.random.PRNGKey(seed)
        kf, ki, kc, ks, km = jax.random.split(key, 5)
        rows = {}
        say(f"{name}: falsify (D = {problem.dim})")
        t = time.perf_counter()
        fal = falsify(ls, kf, FalsifyOptions())
        rows["falsify"] = {
            "beta": fal.beta,
            "form_p": fal.form_p,
            "rollouts": fal.rollouts,
            "seconds": time.perf_counter() - t,
        }
        for m, run in (
            # Each lambda runs in the iteration that made it, so the loop variables are the current ones.
            ("is", lambda: importance_sampling(ls, ki, budget, falsification=fal)),  # noqa: B023
            ("ce", lambda: cross_entropy(ls, kc, budget, n_per_level=budget // 20)),  # noqa: B023
            ("subset", lambda: subset_simulation(ls, ks, n_per_level=10_000, budget=budget)),  # noqa: B023
        ):
            say(f"{name}: {m}")
            t = time.perf_counter()
            rows[m] = _row(run(), time.perf_counter() - t)
        n_mc = mc_samples if name == "vf_start" else min(mc_samples, 100_000)
        say(f"{name}: plain Monte Carlo, {n_mc} samples")
        t = time.perf_counter()
        mc = monte_carlo(ls, km, n_mc)
        rows["mc"] = {**_row(mc, time.perf_counter() - t), "min_failure_norm": mc.info["min_failure_norm"]}
        rows["grad_cost"] = grad_cost(ls, problem.dim)
        report["cases"][name] = {
            "controller": case["controller"],
            "spec": case["spec"],
            "dim": problem.dim,
            "n_steps": problem.n_steps,
            "rows": rows,
        }
    say("coverage on the linear limit state")
    report["coverage"] = coverage(repeats)
    report["mc_rates"] = mc_rates(seed=seed, progress=say)
    return report


def format_rare(report: dict) -> str:
    """The benchmark's tables as text (Markdown)."""
    lines = []
    for name, c in report["cases"].items():
        r = c["rows"]
        f = r["falsify"]
        lines.append(f"### {name}: {c['controller']}, {c['spec']}, D = {c['dim']}, H = {c['n_steps']}")
        lines.append("")
        lines.append(
            "| method | p | 95% interval | CoV | rollouts | s | MC for CoV 0.3 | ÷ rollouts | "
            "MC for this CoV | ÷ rollouts |"
        )
        lines.append("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for m in ("is", "ce", "subset", "mc"):
            x = r[m]
            same = (1 - x["p"]) / (x["p"] * x["cov"] ** 2) if x["p"] > 0 and math.isfinite(x["cov"]) else math.nan
            cells = (
                ("–", "–", "–", "–")
                if m == "mc"
                else (
                    f"{x['mc_needed']:.2e}",
                    f"{x['mc_needed'] / x['rollouts']:.0f}×",
                    f"{same:.2e}",
                    f"{same / x['rollouts']:.0f}×",
                )
            )
            lines.append(
                f"| {m} | {x['p']:.3e} | [{x['ci'][0]:.2e}, {x['ci'][1]:.2e}] | {x['cov']:.3f} | "
                f"{x['rollouts']:.0f} | {x['seconds']:.0f} | " + " | ".join(cells) + " |"
            )
        lines.append("")
        lines.append(
            f"falsify: β = {f['beta']:.3f}, Φ(−β) = {f['form_p']:.2e}, {f['rollouts']:.0f} rollout-equivalents "
            f"({f['seconds']:.0f} s); plain MC with {r['mc']['rollouts']:.0f} samples: most likely failure at "
            f"‖z‖ = {r['mc']['min_failure_norm']:.3f}; a gradient row costs {r['grad_cost']['ratio']:.2f} rollouts"
        )
        lines.append("")
    cov = report["coverage"]
    lines.append(f"Linear limit state, p = Φ(−4.75) = {cov['exact_p']:.3e}, {cov['repeats']} runs each:")
    lines.append("")
    lines.append("| method | 95% interval covers p | observed CoV | reported CoV | mean relative error |")
    lines.append("| --- | ---: | ---: | ---: | ---: |")
    for k, v in cov["results"].items():
        lines.append(
            f"| {k} | {v['covered']:.0%} | {v['observed_cov']:.3f} | {v['reported_cov']:.3f} | "
            f"{v['mean_rel_error']:+.3f} |"
        )
    if "mc_rates" in report:
        lines += ["", format_mc_rates(report["mc_rates"])]
    return "\n".join(lines)


# ---------------------------------------------------------------- ours against the peers


def _run_ours(method, ls, seed, budget):
    t = time.perf_counter()
    try:
        est = estimate(method, ls, jax.random.PRNGKey(seed), budget)
    except Exception as err:  # failure is data, for ours as for the peers
        text = str(err).strip().splitlines()
        return {
            "p": math.nan,
            "ci": None,
            "rollouts": math.nan,
            "seconds": time.perf_counter() - t,
            "failed": True,
            "message": f"{type(err).__name__}: {text[-1] if text else ''}",
            "trusted": None,
        }
    return {
        "p": float(est.p),
        "ci": [float(est.ci[0]), float(est.ci[1])],
        "rollouts": float(est.rollouts),
        "seconds": time.perf_counter() - t,
        "failed": est.info.get("converged") is False,
        "message": "not converged" if est.info.get("converged") is False else "",
        "trusted": bool(est.trusted),
    }


def _run_peer(method, ls, seed, budget):
    r = run_peer(method, ls, seed, budget)
    return {
        "p": r.p,
        "ci": None if r.ci is None else [float(r.ci[0]), float(r.ci[1])],
        "rollouts": r.rollouts,
        "seconds": r.seconds,
        "failed": r.failed,
        "message": r.message,
        "trusted": None,
    }


def _log_error(p_hat, p) -> float:
    """|log10(p̂/p)|, inf for p̂ = 0 or a failed run."""
    if not (p_hat > 0 and math.isfinite(p_hat)):
        return math.inf
    return abs(math.log10(p_hat / p))


def _median(values) -> float:
    v = [x for x in values if math.isfinite(x)]
    return float(np.median(v)) if v else math.nan


def _summary(runs, p, intervals: bool) -> dict:
    """Over the seeds' runs; a failed run counts as an infinite error and an interval that misses."""
    errors = [math.inf if r["failed"] else _log_error(r["p"], p) for r in runs]
    covered = sum(1 for r in runs if r["ci"] is not None and not r["failed"] and r["ci"][0] <= p <= r["ci"][1])
    trusted = [r["trusted"] for r in runs if r["trusted"] is not None]
    messages = sorted({r["message"] for r in runs if r["message"]})
    return {
        "runs": len(runs),
        "failed": sum(r["failed"] for r in runs),
        "rollouts": _median([r["rollouts"] for r in runs]),
        "log_error_median": float(np.median(errors)),
        "log_error_worst": float(max(errors)),
        "covered": covered if intervals else None,
        "untrusted": sum(not t for t in trusted) if trusted else None,
        "seconds": _median([r["seconds"] for r in runs]),
        "messages": messages,
        "seeds": runs,
    }


def compare_peers(
    cases: Mapping | None = None,
    seeds: int = 5,
    budget: int | None = None,
    *,
    ours=None,
    peers=None,
    first_seed: int = 0,
    progress=None,
) -> dict:
    """Ours and the peers on every case, `seeds` runs each; returns a JSON-able report.

    Args:
        cases: name → `BankCase` (default `PEER_CASES`, the bank).
        seeds: runs per case and method (seeds first_seed, first_seed + 1, ...); FORM and
            SORM draw nothing, so they run once (`peers.DETERMINISTIC`).
        budget: rollouts per run (default: each case's own).
        ours: our methods (default `estimators.METHODS`); peers: names of `peers.PEERS`
            (default all).
        progress: called with one line per (case, method) before it runs.

    Returns:
        {"seeds", "cases": {name: {description, dim, p, p_ci, budget, rows: {method: summary}}}},
        a summary holding runs, failed, rollouts (median), log_error_median and _worst
        (|log10(p̂/p)|, inf for a failed run), covered (runs whose 95% interval holds p; None
        without intervals), untrusted (ours), seconds (median), messages and the runs.
    """
    say = progress or (lambda msg: None)
    cases = PEER_CASES if cases is None else cases
    ours = tuple(METHODS if ours is None else ours)
    peers = tuple(PEERS if peers is None else peers)
    seed_list = [first_seed + i for i in range(int(seeds))]
    report: dict[str, Any] = {"seeds": seed_list, "cases": {}}
    for name, case in cases.items():
        ls = case.make()
        n = int(budget if budget is not None else case.budget)
        rows = {}
        for method in ours + peers:
            runner = _run_ours if method in ours else _run_peer
            these = seed_list[:1] if method in DETERMINISTIC else seed_list
            say(f"{name}: {method} ({len(these)} × {n} rollouts)")
            runs = [{"seed": s, **runner(method, ls, s, n)} for s in these]
            rows[method] = _summary(runs, case.p, intervals=method not in DETERMINISTIC)
        report["cases"][name] = {
            "description": case.description,
            "dim": int(case.dim),
            "p": float(case.p),
            "p_ci": None if case.p_ci is None else [float(v) for v in case.p_ci],
            "budget": n,
            "rows": rows,
        }
    return report


def _num(x, fmt) -> str:
    return "∞" if x == math.inf else format(x, fmt)


def format_peers(report: dict) -> str:
    """`compare_peers`'s report as Markdown: a table per case (err = |log10(p̂/p)|)."""
    lines = ["err = |log10(p̂/p)| over the seeds (∞: p̂ = 0 or failed); a failed run holds no p.", ""]
    for name, c in report["cases"].items():
        lines.append(f"### {name}: {c['description']} (D = {c['dim']}, p = {c['p']:.3e}, budget {c['budget']})")
        lines.append("")
        lines.append(
            "| method | runs | failed | rollouts | median err | worst err | 95% interval holds p | untrusted | s |"
        )
        lines.append("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for m, r in c["rows"].items():
            cov = "–" if r["covered"] is None else f"{r['covered']}/{r['runs']}"
            unt = "–" if r["untrusted"] is None else f"{r['untrusted']}/{r['runs']}"
            lines.append(
                f"| {m} | {r['runs']} | {r['failed']} | {r['rollouts']:.0f} | {_num(r['log_error_median'], '.3f')} | "
                f"{_num(r['log_error_worst'], '.3f')} | {cov} | {unt} | {r['seconds']:.1f} |"
            )
        notes = [f"{m}: {'; '.join(r['messages'])}" for m, r in c["rows"].items() if r["messages"]]
        if notes:
            lines.append("")
            lines.extend(f"- {n}" for n in notes)
        lines.append("")
    return "\n".join(lines)


__all__ = [
    "CASES",
    "bench_rare",
    "format_rare",
    "coverage",
    "grad_cost",
    "mc_rates",
    "format_mc_rates",
    "PEER_CASES",
    "compare_peers",
    "format_peers",
]
