"""`dubins-jax bench tune`: gradient tuning against the defaults, random search and a grid.

On the paper's disturbed distribution (the default config: start σ (1, 1, 0.2), 60 s,
dt 0.05), for each case: the gradient search and random search spend the same number of
rollouts on the training draws (seed S); the defaults, the tuned gains, random search's
best point and (CLF only) the best point of a fine grid are then run as one study each on
the same held-out draws (seed S + 1) and reported with 95% intervals.  The grid's points
are scored on draws of their own (seed S + 2), so that its best point, like the others, is
validated on draws it was not chosen on.

    case            controller  keys                         objective                method  estimator
    clf             clf         clf.a, clf.eps               capture (captured rate)  bfgs    pathwise
    clf_adam        the same                                                          adam    pathwise
    mclf            mclf        tracker.k_y, tracker.k_theta, cost (t_reach + ∫u²)    bfgs    difference
                                tracker.closeness
    mclf_adam       the same                                                          adam    pathwise (closeness:
                                                                                              differences)
    mclf_pathwise   the same                                                          bfgs    the same
    mclf_cvar       the same                     cvar (CVaR_0.1 of the final error)   bfgs    difference
    mclf_cvar_adam  the same                                                          adam    difference
    mclf_cvar_warm, mclf_cvar_warm_adam   the same two, started from the best of 48 random points

Each case's budget is that of 48 Adam steps of 512 samples with its adam twin's estimator (the
rollouts of a step: 512 per pathwise gradient, 1,024 more per key estimated by differences; mclf
and mclf_pathwise have mclf_adam's 73,728, so mclf's differences buy fewer gradients); `bfgs` may leave a remainder
unspent (`tune.search`).  The paired differences (tuned − each other method, on the shared
held-out draws) are in each case's report.
"""

from __future__ import annotations

import time
from typing import Any

import jax.numpy as jnp
import numpy as np

from ..closed_loop import dummy_reference
from ..config import from_dict
from ..controllers import CONTROLLERS
from ..study import nominal_plan
from ..tune.objectives import Settings, paired_difference
from ..tune.search import gradient_search, make_problem, random_search, validate
from ..tune.space import make_space

_TRACKER = ("tracker.k_y", "tracker.k_theta", "tracker.closeness")
CASES = {
    "clf": dict(
        controller="clf",
        keys=("clf.a", "clf.eps"),
        objective="capture",
        estimator="pathwise",
        method="bfgs",
        budget=48 * 512,
        batch=512,
    ),
    "clf_adam": dict(
        controller="clf",
        keys=("clf.a", "clf.eps"),
        objective="capture",
        estimator="pathwise",
        method="adam",
        budget=48 * 512,
        batch=512,
        grid=False,
    ),
    # the cost's pathwise gradient is biased along its valley (module docstring of tune.search):
    # differences for every key, at the budget the pathwise case had
    "mclf": dict(
        controller="mclf",
        keys=_TRACKER,
        objective="cost",
        estimator="difference",
        method="bfgs",
        budget=48 * 3 * 512,
        batch=512,
    ),
    "mclf_adam": dict(
        controller="mclf",
        keys=_TRACKER,
        objective="cost",
        estimator="pathwise",
        method="adam",
        budget=48 * 3 * 512,
        batch=512,
    ),
    "mclf_cvar": dict(
        controller="mclf",
        keys=_TRACKER,
        objective="cvar",
        estimator="difference",
        method="bfgs",
        budget=48 * 7 * 512,
        batch=512,
    ),
    "mclf_cvar_adam": dict(
        controller="mclf",
        keys=_TRACKER,
        objective="cvar",
        estimator="difference",
        method="adam",
        budget=48 * 7 * 512,
        batch=512,
    ),
    # the same, the gradient started from the best of 48 random points (24,576 of its rollouts)
    "mclf_cvar_warm": dict(
        controller="mclf",
        keys=_TRACKER,
        objective="cvar",
        estimator="difference",
        method="bfgs",
        budget=48 * 7 * 512,
        batch=512,
        warm_start=48,
    ),
    "mclf_cvar_warm_adam": dict(
        controller="mclf",
        keys=_TRACKER,
        objective="cvar",
        estimator="difference",
        method="adam",
        budget=48 * 7 * 512,
        batch=512,
        warm_start=48,
    ),
    # bfgs on the cost's pathwise gradient: where its bias stops it
    "mclf_pathwise": dict(
        controller="mclf",
        keys=_TRACKER,
        objective="cost",
        estimator="pathwise",
        method="bfgs",
        budget=48 * 3 * 512,
        batch=512,
    ),
}
GRID = 13  # points per key of the CLF's grid (13 × 13 = 169 studies)
VALIDATION = 4096


def _case(name, spec, seed, validation, grid, progress):

    cfg = from_dict({"controllers": [spec["controller"]], "samples": validation, "seed": seed})
    ref = nominal_plan(cfg).reference() if CONTROLLERS[spec["controller"]].uses_reference else dummy_reference()
    space = make_space(cfg, spec["keys"], spec["estimator"])
    settings = Settings(spec["objective"])
    problem = make_problem(cfg, spec["controller"], space, settings, seed, ref)
    t0 = time.perf_counter()
    grad = gradient_search(
        problem, spec["budget"], spec["batch"], warm_start=spec.get("warm_start", 0), seed=seed, method=spec["method"]
    )
    t_grad = time.perf_counter() - t0
    rand = random_search(problem, spec["budget"], spec["batch"], seed)
    t_rand = time.perf_counter() - t0 - t_grad
    candidates = {
        "default": space.default,
        "tuned": tuple(grad.values[-1]),
        "random_search": tuple(rand.values[rand.best]),
    }
    report = {
        "controller": spec["controller"],
        "keys": list(space.keys),
        "objective": settings.objective,
        "estimator": spec["estimator"],
        "method": spec["method"],
        "warm_start": spec.get("warm_start", 0),
        "budget": spec["budget"],
        "batch": spec["batch"],
        "validation_samples": validation,
        "gradient_seconds": t_grad,
        "random_seconds": t_rand,
        "gradient_rollouts": int(grad.rollouts[-1]),
        "random_rollouts": int(rand.rollouts[-1]),
    }
    grid_rollouts = 0
    if grid and spec.get("grid", True) and len(space.keys) == 2:
        progress(f"{name}: grid of {grid} x {grid} points, {validation} samples each")
        t = np.linspace(0.5 / grid, 1 - 0.5 / grid, grid)
        pts = np.asarray(
            space.from_unit(jnp.asarray(np.stack(np.meshgrid(t, t, indexing="ij"), -1).reshape(-1, 2), jnp.float32)),
            np.float64,
        )
        t1 = time.perf_counter()
        scored = validate(
            cfg,
            spec["controller"],
            space,
            settings,
            {i: tuple(p) for i, p in enumerate(pts)},
            seed + 2,
            validation,
            ref,
        )
        lossy = [(-v.estimate.value if v.estimate.higher_is_better else v.estimate.value) for v in scored.values()]
        best = int(np.argmin(lossy))
        candidates["grid"] = tuple(pts[best])
        grid_rollouts = len(pts) * validation
        report.update(
            grid_points=len(pts),
            grid_rollouts=grid_rollouts,
            grid_seconds=time.perf_counter() - t1,
            grid_scores=[scored[i].estimate.value for i in range(len(pts))],
            grid_values=pts.tolist(),
        )
    progress(f"{name}: validating {', '.join(candidates)} on {validation} held-out samples")
    val = validate(cfg, spec["controller"], space, settings, candidates, seed + 1, validation, ref)
    horizon = cfg.n_steps * cfg.dt
    report["paired_differences"] = {
        f"tuned - {m}": paired_difference(settings, val["tuned"].metrics, val[m].metrics, horizon)._asdict()
        for m in val
        if m != "tuned"
    }
    report["methods"] = {
        m: {
            "values": dict(zip(space.keys, v.values)),
            **v.estimate._asdict(),
            "rollouts": {
                "default": 0,
                "tuned": report["gradient_rollouts"],
                "random_search": report["random_rollouts"],
                "grid": grid_rollouts,
            }[m],
        }
        for m, v in val.items()
    }
    return report


def bench_tuning(
    seed: int = 0, cases=tuple(CASES), validation: int = VALIDATION, grid: int = GRID, progress=None
) -> dict:
    """Run the benchmark's cases (see the module docstring); returns a JSON-able report."""
    say = progress or (lambda msg: None)
    out: dict[str, Any] = {"seed": seed, "cases": {}}
    for name in cases:
        say(f"{name}: gradient search and random search, {CASES[name]['budget']} rollouts each")
        out["cases"][name] = _case(name, CASES[name], seed, validation, grid, say)
    return out


def format_tuning(report: dict) -> str:
    """The benchmark's table: one row per case and method."""
    lines = []
    for name, case in report["cases"].items():
        lines.append(
            f"{name}: {case['objective']} over {', '.join(case['keys'])} ({case.get('method', 'adam')}, "
            f"{case['estimator']} gradient"
            + (f", started from the best of {case['warm_start']} random points" if case.get("warm_start") else "")
            + "); validated on "
            f"{case['validation_samples']} held-out samples (seed {report['seed'] + 1})"
        )
        head = f"  {'method':14s}{'gains':44s}{'value':>9s}  {'95% interval':18s}{'rollouts':>10s}"
        lines += [head, "  " + "-" * (len(head) - 2)]
        for m, r in case["methods"].items():
            gains = ", ".join(f"{k.split('.')[-1]}={v:.3g}" for k, v in r["values"].items())
            lines.append(f"  {m:14s}{gains:44s}{r['value']:9.4f}  [{r['lo']:.4f}, {r['hi']:.4f}]  {r['rollouts']:>9d}")
        for k, d in case.get("paired_differences", {}).items():
            lines.append(f"  {k}: {d['value']:+.4f} [{d['lo']:+.4f}, {d['hi']:+.4f}] (paired bootstrap 95%)")
        lines.append(
            f"  gradient search {case['gradient_seconds']:.0f} s, random search {case['random_seconds']:.0f} s"
            + (f", grid {case['grid_seconds']:.0f} s" if "grid_seconds" in case else "")
            + " (wall)"
        )
    return "\n".join(lines)
