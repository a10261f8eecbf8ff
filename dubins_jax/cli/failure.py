"""`dubins-jax failure CONFIG.toml --spec SPEC`: a failure probability far below 1/samples,
by auto (the default), mc, is, ce or subset (the flags and the file: `rare`).

Every method's answer says whether its interval can be trusted (`trust`): the text ends in
`UNTRUSTED: <why>`, the JSON has "trusted" and "diagnostics", and with --strict an
untrusted answer exits 3."""

from __future__ import annotations

import json
import math
import time

import numpy as np

from ..config import ConfigError
from ..rare_events.auto_estimate import MIN_BUDGET
from ..rare_events.estimators import importance_sampling
from ..rare_events.falsification import falsify
from ..rare_events.limit_state import GRAD_COST
from ..rare_events.methods import METHODS, estimate
from .context import RunContext
from .errors import fail
from .flags import int_arg
from .rare import add_shared_args, checked, falsify_options, falsify_record, start, write


def add_parser(sub, common) -> None:
    p = sub.add_parser("failure", help="a failure probability far below 1/samples (mc, is, ce, subset)")
    add_shared_args(p, common)
    p.add_argument(
        "--method",
        default="auto",
        choices=METHODS,
        help="auto: screening, falsify, subset runs and defensive importance sampling, cross-checked "
        "(default); mc: plain Monte Carlo; is: importance sampling around falsify's design points; "
        "ce: cross-entropy; subset: independent subset-simulation runs",
    )
    p.add_argument(
        "--runs",
        type=int_arg("--runs", 1, 64),
        default=None,
        help="independent subset-simulation runs (subset: default 4; auto: default 3)",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="exit 3 when the answer's interval cannot be trusted (the diagnostics say why)",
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
    if args.method == "auto" and args.budget < MIN_BUDGET:
        raise ConfigError(f"--budget = {args.budget}: must be at least {MIN_BUDGET} for --method auto")
    if args.runs is not None and args.method not in ("auto", "subset"):
        raise ConfigError(f"--runs = {args.runs}: only --method auto and subset take it")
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
            kw = {} if args.runs is None else {"runs": args.runs}
            est = estimate(args.method, ls, keys["sample"], args.budget, **kw)
    except RuntimeError as err:  # the method could not run (no failure found, budget spent)
        return fail(str(err), 1)
    stages = est.info.get("stages", {})
    groups["failure"] = _record(est)
    for name, stage in stages.items():
        groups["failure/stages/" + name.replace(" ", "_")] = _record(stage)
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
                "runs": args.runs,
                "restarts": args.restarts,
                "steps": args.steps,
                "screen": args.screen,
                "refine": args.refine,
            },
        )
    code = 3 if args.strict and not est.trusted else 0
    if args.json:
        extra = {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in groups["failure"][1].items()
            if isinstance(v, (bool, int, float)) and k not in ("p", "cov", "rollouts", "trusted")
        }
        print(
            json.dumps(
                {
                    "p": est.p,
                    "ci": [est.ci[0], est.ci[1]],
                    "cov": est.cov if math.isfinite(est.cov) else None,
                    "rollouts": int(round(est.rollouts)),
                    "method": est.method,
                    "trusted": est.trusted,
                    "diagnostics": list(est.diagnostics),
                    "controller": controller,
                    "spec": spec.text,
                    **({"stages": {k: _summary(v) for k, v in stages.items()}} if stages else {}),
                    **({"run_p": [float(v) for v in est.info["run_p"]]} if "run_p" in est.info else {}),
                    **extra,
                }
            )
        )
        return code
    print(est.line())
    for name, stage in stages.items():
        print(f"  {name:>8}: " + stage.line())
    for name, e in (("subset", est), *stages.items()):
        if e.method == "subset" and "run_p" in e.info and len(e.info["run_p"]) > 1:
            print(f"  {name} runs: " + _runs_line(e.info))
    print(f"{time.perf_counter() - t0:.1f} s" + (f"; wrote {out}" if out is not None else ""))
    return code


def _runs_line(info: dict) -> str:
    """The subset runs' estimates and their spread beside the Au–Beck CoV."""
    runs = ", ".join(f"{v:.2e}" for v in info["run_p"])
    spread = info.get("spread", math.nan)
    return (
        f"p = {runs}; CoV Au–Beck {info.get('cov_au_beck', math.nan):.3f}, from the runs' spread "
        f"{info.get('cov_runs', math.nan):.3f}; spread statistic {spread:.1f} (99% point "
        f"{info.get('spread_limit', math.nan):.1f})"
    )


def _finite(v):
    return v if not isinstance(v, float) or math.isfinite(v) else None


def _summary(est) -> dict:
    """One stage's numbers for the JSON."""
    return {
        "p": est.p,
        "ci": [est.ci[0], est.ci[1]],
        "cov": _finite(est.cov),
        "rollouts": int(round(est.rollouts)),
        "trusted": est.trusted,
        "diagnostics": list(est.diagnostics),
    }


def _record(est) -> tuple:
    """(/failure arrays, attrs) of an `Estimate`: its samples, and its numbers and details."""
    arrays = {"samples": est.samples.astype(np.float32), "g": est.g, "weights": est.weights}
    attrs = {
        "p": est.p,
        "ci": np.asarray(est.ci),
        "cov": est.cov,
        "rollouts": est.rollouts,
        "method": est.method,
        "trusted": est.trusted,
        "diagnostics": json.dumps(list(est.diagnostics)),
    }
    for k, v in est.info.items():
        if isinstance(v, np.ndarray):
            arrays[k] = v
        elif isinstance(v, (bool, int, float, str, np.floating, np.integer)):
            attrs[k] = v
    return arrays, attrs
