"""`dubins-jax falsify CONFIG.toml --spec SPEC`: the most likely failure, min |z| subject to
failing, and every distinct failure region found, from a screen, gradients through the
rollouts and a derivative-free refinement (the flags and the file: `rare`)."""

from __future__ import annotations

import json
import math
import time

import numpy as np

from ..rare_events.estimators import monte_carlo
from ..rare_events.falsification import falsify
from .context import RunContext
from .rare import add_shared_args, checked, falsify_options, falsify_record, start, write


def add_parser(sub, common) -> None:
    p = sub.add_parser(
        "falsify", help="the most likely failure and every failure region found: min |z| subject to failing"
    )
    add_shared_args(p, common)
    p.set_defaults(run=run)


def _regions_json(arrays) -> list:
    """The regions of a `falsify_record` as JSON objects, sorted by beta."""
    return [
        {
            "beta": float(b),
            "z": [float(v) for v in z],
            "g": float(g),
            "x0": [float(v) for v in x],
            "verified": bool(ok),
            "refined": bool(r),
            "failures": int(n),
        }
        for b, z, g, x, ok, r, n in zip(
            arrays["regions_beta"],
            arrays["regions_z"],
            arrays["regions_g"],
            arrays["regions_x0"],
            arrays["regions_verified"],
            arrays["regions_refined"],
            arrays["regions_counts"],
        )
    ]


def run(args, ctx: RunContext) -> int:
    """The `falsify` command (see `rare` for its flags and file); returns the exit status."""
    cfg, controller, spec, seed = checked(args)
    out, say, t0, problem, ls, keys = start(args, ctx, cfg, controller, spec, seed)
    opts = falsify_options(args)
    say(
        f"falsify: {controller}, {spec.text}, z of dimension {problem.dim}, a screen of {opts.screen}, "
        f"{opts.restarts} restarts × {opts.steps} steps, {opts.refine_chains} refinement chains"
    )
    fal = falsify(ls, keys["falsify"], opts)
    say(f"falsify: {fal.rollouts:.0f} rollout-equivalents; plain Monte Carlo with as many rollouts ...")
    mc = monte_carlo(ls, keys["mc"], max(1, int(round(fal.rollouts))))
    arrays, attrs = falsify_record(problem, fal, mc, cfg)
    if out is not None:
        write(
            ctx,
            out,
            cfg,
            seed,
            "falsify",
            controller,
            spec,
            {"falsify": (arrays, attrs)},
            {
                "config": cfg.to_dict(),
                "controller": controller,
                "spec": spec.text,
                "seed": seed,
                "restarts": args.restarts,
                "steps": args.steps,
                "screen": args.screen,
                "refine": args.refine,
            },
        )
    mc_norm = mc.info["min_failure_norm"]
    result = {
        "beta": fal.beta if fal.found else None,
        "form_p": fal.form_p,
        "verified": attrs["verified"],
        "x0": [float(v) for v in arrays["x0"]],
        "rollouts": int(round(fal.rollouts)),
        "evaluated": fal.evaluated,
        "failures": fal.failures,
        "nominal_fails": fal.nominal_fails,
        "warning": fal.warning or None,
        "regions": _regions_json(arrays),
        "step_noise_norm": float(np.linalg.norm(arrays["step_noise"])),
        "g": fal.g if fal.found else None,
        "mc_rollouts": int(mc.rollouts),
        "mc_failures": mc.info["failures"],
        "mc_min_norm": mc_norm if math.isfinite(mc_norm) else None,
        "controller": controller,
        "spec": spec.text,
    }
    if args.json:
        print(json.dumps(result))
        return 0
    if fal.nominal_fails:
        print(f"the nominal (z = 0) fails {spec.text}: beta = 0; nothing else was searched")
    elif fal.found:
        x = arrays["x0"]
        print(
            f"most likely failure: beta = |z*| = {fal.beta:.4f}, first-order p = Phi(-beta) = {fal.form_p:.3e}; "
            f"start ({x[0]:.3f}, {x[1]:.3f}, {x[2]:.3f}), t_reach {attrs['t_reach']:.2f} s, final error "
            f"{attrs['final_error']:.3f} m, per-step noise ‖z_steps‖ = {np.linalg.norm(arrays['step_noise']):.3f} "
            f"(all of it in --out); re-run through the plain rollout: "
            + ("fails (verified)" if attrs["verified"] else "does NOT fail (not verified)")
        )
        print(f"{len(result['regions'])} distinct failure region(s), {fal.failures} failures among {fal.evaluated}:")
        for i, r in enumerate(result["regions"]):
            x = r["x0"]
            print(
                f"  region {i + 1}: beta = {r['beta']:.4f}, start ({x[0]:.3f}, {x[1]:.3f}, {x[2]:.3f}), "
                f"{r['failures']} failures, "
                + ("refined" if r["refined"] else "not refined")
                + ", "
                + ("verified" if r["verified"] else "NOT verified")
                + " by the plain rollout"
            )
    else:
        print(
            f"no failure found: none of the {fal.evaluated} samples evaluated failed "
            "(more --screen, --restarts or --steps)"
        )
    if fal.warning:
        print(f"warning: {fal.warning}")
    print(
        f"plain Monte Carlo with the same {int(mc.rollouts)} rollouts: {mc.info['failures']} failures"
        + (f", the most likely at |z| = {mc_norm:.4f}" if math.isfinite(mc_norm) else "")
    )
    print(
        f"{int(round(fal.rollouts))} rollout-equivalents in {time.perf_counter() - t0:.1f} s"
        + (f"; wrote {out}" if out is not None else "")
    )
    return 0
