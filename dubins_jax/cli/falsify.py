"""`dubins-jax falsify CONFIG.toml --spec SPEC`: the most likely failure, min |z| subject to
failing, by gradients through the rollouts (the flags and the file: `rare`)."""

from __future__ import annotations

import json
import math
import time

import numpy as np

from ..rare_events.estimators import monte_carlo
from ..rare_events.falsify import FalsifyOptions, falsify
from .context import RunContext
from .rare import add_shared_args, checked, falsify_record, start, write


def add_parser(sub, common) -> None:
    p = sub.add_parser("falsify", help="the most likely failure: min |z| subject to failing, by gradients")
    add_shared_args(p, common)
    p.set_defaults(run=run)


def run(args, ctx: RunContext) -> int:
    """The `falsify` command (see `rare` for its flags and file); returns the exit status."""
    cfg, controller, spec, seed = checked(args)
    out, say, t0, problem, ls, keys = start(args, ctx, cfg, controller, spec, seed)
    say(
        f"falsify: {controller}, {spec.text}, z of dimension {problem.dim}, {args.restarts} restarts × "
        f"{args.steps} steps"
    )
    fal = falsify(ls, keys["falsify"], FalsifyOptions(restarts=args.restarts, steps=args.steps, screen=args.screen))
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
            },
        )
    mc_norm = mc.info["min_failure_norm"]
    result = {
        "beta": fal.beta if fal.found else None,
        "form_p": fal.form_p,
        "verified": attrs["verified"],
        "x0": [float(v) for v in arrays["x0"]],
        "rollouts": int(round(fal.rollouts)),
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
    if fal.found:
        x = arrays["x0"]
        print(
            f"most likely failure: beta = |z*| = {fal.beta:.4f}, first-order p = Phi(-beta) = {fal.form_p:.3e}; "
            f"start ({x[0]:.3f}, {x[1]:.3f}, {x[2]:.3f}), t_reach {attrs['t_reach']:.2f} s, final error "
            f"{attrs['final_error']:.3f} m, per-step noise ‖z_steps‖ = {np.linalg.norm(arrays['step_noise']):.3f} "
            f"(all of it in --out); re-run through the plain rollout: "
            + ("fails (verified)" if attrs["verified"] else "does NOT fail (not verified)")
        )
    else:
        print(f"no failure found in {args.restarts} restarts × {args.steps} steps (more --restarts or --steps)")
    print(
        f"plain Monte Carlo with the same {int(mc.rollouts)} rollouts: {mc.info['failures']} failures"
        + (f", the most likely at |z| = {mc_norm:.4f}" if math.isfinite(mc_norm) else "")
    )
    print(
        f"{int(round(fal.rollouts))} rollout-equivalents in {time.perf_counter() - t0:.1f} s"
        + (f"; wrote {out}" if out is not None else "")
    )
    return 0
