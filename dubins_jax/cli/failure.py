"""`dubins-jax failure CONFIG.toml --spec SPEC`: a failure probability far below 1/samples,
by mc, is, ce or subset (the flags and the file: `rare`)."""

from __future__ import annotations

import json
import math
import time

import numpy as np

from ..config import ConfigError
from ..rare_events.estimators import METHODS, estimate, importance_sampling
from ..rare_events.falsify import falsify
from ..rare_events.limit_state import GRAD_COST
from .context import RunContext
from .errors import fail
from .flags import int_arg
from .rare import add_shared_args, checked, falsify_options, falsify_record, start, write


def add_parser(sub, common) -> None:
    p = sub.add_parser("failure", help="a failure probability far below 1/samples (mc, is, ce, subset)")
    add_shared_args(p, common)
    p.add_argument(
        "--method",
        default="subset",
        choices=METHODS,
        help="mc: plain Monte Carlo; is: importance sampling around falsify's design points; "
        "ce: cross-entropy; subset: subset simulation (default)",
    )
    p.add_argument(
        "--budget",
        type=int_arg("--budget", 100, 10**9),
        default=100_000,
        help="rollouts in all, falsify's included (default 100000)",
    )
    p.set_defaults(run=run)


def run(args, ctx: RunContext) -> int:
    """The `failure` command (see `rare` for its flags and file); returns the exit status."""
    cfg, controller, spec, seed = checked(args)
    opts = falsify_options(args)
    if args.method == "is":
        need = opts.max_rollouts(GRAD_COST)
        if args.budget <= need:
            raise ConfigError(
                f"--budget = {args.budget}: must exceed falsify's {int(need)} rollout-equivalents at most "
                f"(--screen {opts.screen}, --restarts {opts.restarts} × --steps {opts.steps} × 3, --refine "
                f"{opts.refine_chains}) for --method is"
            )
    out, say, t0, problem, ls, keys = start(args, ctx, cfg, controller, spec, seed)
    say(
        f"failure: {controller}, {spec.text}, z of dimension {problem.dim}, method {args.method}, "
        f"budget {args.budget} rollouts"
    )
    groups = {}
    try:
        if args.method == "is":
            fal = falsify(ls, keys["falsify"], opts)
            est = importance_sampling(ls, keys["sample"], args.budget, falsification=fal)
            groups["falsify"] = falsify_record(problem, fal, cfg=cfg)
        else:
            est = estimate(args.method, ls, keys["sample"], args.budget)
    except RuntimeError as err:  # the method could not run (no failure found, budget spent)
        return fail(str(err), 1)
    arrays = {"samples": est.samples.astype(np.float32), "g": est.g, "weights": est.weights}
    attrs = {"p": est.p, "ci": np.asarray(est.ci), "cov": est.cov, "rollouts": est.rollouts, "method": est.method}
    for k, v in est.info.items():
        if isinstance(v, np.ndarray):
            arrays[k] = v
        else:
            attrs[k] = v
    groups["failure"] = (arrays, attrs)
    if out is not None:
        write(
            ctx,
            out,
            cfg,
            seed,
            "failure",
            controller,
            spec,
            groups,
            {
                "config": cfg.to_dict(),
                "controller": controller,
                "spec": spec.text,
                "seed": seed,
                "method": args.method,
                "budget": args.budget,
                "restarts": args.restarts,
                "steps": args.steps,
                "screen": args.screen,
                "refine": args.refine,
            },
        )
    if args.json:
        extra = {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in attrs.items()
            if isinstance(v, (bool, int, float)) and k not in ("p", "cov", "rollouts")
        }
        print(
            json.dumps(
                {
                    "p": est.p,
                    "ci": [est.ci[0], est.ci[1]],
                    "cov": est.cov if math.isfinite(est.cov) else None,
                    "rollouts": int(round(est.rollouts)),
                    "method": est.method,
                    "controller": controller,
                    "spec": spec.text,
                    **extra,
                }
            )
        )
        return 0
    print(est.line())
    print(f"{time.perf_counter() - t0:.1f} s" + (f"; wrote {out}" if out is not None else ""))
    return 0
