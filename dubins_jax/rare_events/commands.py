"""`dubins-jax falsify` and `dubins-jax failure`: the command-line edge of `rare_events`.

    dubins-jax falsify CONFIG.toml --spec SPEC [--controller NAME] [--restarts N] [--steps K]
                       [--screen M] [--seed S] [--out FILE.h5] [--force] [--json]
    dubins-jax failure CONFIG.toml --spec SPEC [--controller NAME] [--method mc|is|ce|subset]
                       [--budget N] [--seed S] [--restarts N] [--steps K] [--screen M]
                       [--out FILE.h5] [--force] [--json]

Every flag is checked before any work (one line naming the flag, the value and what is
allowed; exit 2; nothing written).  Without --out nothing is written; with it the results
file goes through a temporary file renamed into place (`results.atomic_h5`) and an existing
file is replaced only with --force.

Results file layout (D = len(z), H steps, R restarts, k kept samples, L levels, N per level):
    /           attrs: config (JSON), seed, provenance, kind ("falsify" or "failure"),
                controller, spec, identity
    /falsify    z (D,), x0 (3,), states (H+1, 3), controls (H,), step_noise (H, n_step) (the
                standard-normal per-step part of z), nominal_states (H+1, 3) (z = 0),
                restarts_z (R, D), restarts_beta (R,), history_g (K, R), history_norm (K, R);
                attrs beta, form_p, g, verified, found, rollouts, mc_rollouts, mc_failures,
                mc_min_norm                      (falsify; and failure --method is)
    /failure    samples (k, D), g (k,), weights (k,) (the final-level samples, at most 10,000);
                subset: thresholds (L,), p_levels (L+1,), gammas, acceptance, sigmas,
                level_g (L+1, N), level_z3 (L+1, N, 3); is: design_points, betas,
                mixture_weights; ce: levels, means; attrs p, ci, cov, rollouts, method and the
                method's scalars (cov_upper, converged, ess, ...)    (failure)
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
import time

from ..config import SEED_MAX, ConfigError, refuse_start_file

METHODS = ("mc", "is", "ce", "subset")


def _int(flag, lo, hi):
    import argparse

    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} = {text!r}: must be an integer in [{lo}, {hi}]") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{flag} = {v}: must be an integer in [{lo}, {hi}]")
        return v
    return conv


def add_parsers(sub, common) -> None:
    """Register `falsify` and `failure` on the CLI's subparsers (`common`: --set, --no-progress)."""
    def shared(p):
        p.add_argument("config", metavar="CONFIG.toml", help="the study's config (disturbance, horizon, gains)")
        p.add_argument("--spec", required=True, metavar="SPEC",
                       help="what counts as a failure: not_captured, not_reached, t_reach>T (s) or final_error>E (m)")
        p.add_argument("--controller", metavar="NAME", help="the controller (default: the config's first)")
        p.add_argument("--seed", type=_int("--seed", 0, SEED_MAX), help="root seed (default: the config's seed)")
        p.add_argument("--restarts", type=_int("--restarts", 1, 4096), default=8,
                       help="falsify's restarts, optimised as one batch (default 8)")
        p.add_argument("--steps", type=_int("--steps", 1, 100_000), default=240,
                       help="falsify's gradient steps per restart (default 240)")
        p.add_argument("--screen", type=_int("--screen", 0, 10**7), default=0, metavar="M",
                       help="start falsify's restarts at the best of M samples of 2.5·N(0, I) instead of "
                            "N(0, I) draws (counted in the rollouts; finds failure modes behind a "
                            "discontinuity, e.g. a loop taken or not; default 0)")
        p.add_argument("--out", metavar="FILE.h5", help="results file (default: none written)")
        p.add_argument("--force", action="store_true", help="replace an existing --out file")
        p.add_argument("--json", action="store_true", help="print one JSON object")
        common(p)

    f = sub.add_parser("falsify", help="the most likely failure: min |z| subject to failing, by gradients")
    shared(f)
    e = sub.add_parser("failure", help="a failure probability far below 1/samples (mc, is, ce, subset)")
    shared(e)
    e.add_argument("--method", default="subset", choices=METHODS,
                   help="mc: plain Monte Carlo; is: importance sampling around falsify's design points; "
                        "ce: cross-entropy; subset: subset simulation (default)")
    e.add_argument("--budget", type=_int("--budget", 100, 10**9), default=100_000,
                   help="rollouts in all, falsify's included (default 100000)")


def _checked(args):
    """(cfg, controller, spec, seed): every input checked before any work."""
    from ..config import from_dict, load_toml
    from ..controllers import CONTROLLERS
    from .margins import parse_spec
    try:
        spec = parse_spec(args.spec)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    base = load_toml(args.config, overrides=args.overrides, check=False)
    controller = args.controller or base.controllers[0]
    if controller not in CONTROLLERS:
        raise ConfigError(f"--controller = {controller!r}: must be one of {', '.join(sorted(CONTROLLERS))}")
    # validated, for this controller alone (the [gains.NAME] of the file's other controllers dropped)
    cfg = from_dict({"controllers": [controller]}, base=dataclasses.replace(base, gains={}))
    refuse_start_file(cfg, "falsify and failure search the Gaussian start around start.nominal (the start is "
                           "part of z)")
    if spec.kind == "t_reach" and spec.threshold >= cfg.horizon:
        raise ConfigError(f"--spec = {args.spec!r}: T must be below the horizon {cfg.horizon:g} s "
                          "(t_reach>T with T ≥ horizon is not_reached)")
    seed = cfg.seed if args.seed is None else args.seed
    return cfg, controller, spec, seed


def _output(args):
    """The checked --out path, locked, or None."""
    if not args.out:
        return None
    from .. import cli
    out = cli._output_path(args, [("CONFIG", args.config)])
    cli._refuse_existing(out, args.force)
    cli._make_folder(out.parent)
    cli._lock(out)
    cli._refuse_existing(out, args.force)  # again, now that no other run can write it
    cli._kept(f"nothing was written ({str(out)!r} is unchanged)" if out.exists()
              else f"nothing was written ({str(out)!r} was not created)")
    return out


def _problem(cfg, controller, spec, quiet):
    from .. import cli
    from ..controllers import CONTROLLERS
    from ..study import check_plan, nominal_plan
    from .limit_state import problem_from_config
    plan = nominal_plan(cfg)
    if CONTROLLERS[controller].uses_reference:
        check = check_plan(cfg, plan)
        if not quiet:
            cli._report_plan(check)
        elif not check.ok and not check.allowed:
            raise cli._Refused(f"plan from start.nominal did not succeed: {check.describe()}; the run stops "
                               "(set planner.allow_unconverged = true to use it anyway)")
    return problem_from_config(cfg, controller, spec, plan=plan)


def _keys(seed):
    """Named subkeys of the root seed (uint32 pairs, as the estimators' NumPy generators take)."""
    import numpy as np
    return {name: np.array([seed, i + 1], np.uint32) for i, name in enumerate(("falsify", "sample", "mc"))}


def falsify_record(problem, fal, mc=None, cfg=None) -> tuple:
    """(/falsify arrays, attrs) of a `Falsification`, with the failure re-run: the plain
    rollout (metrics only, the boolean metric of the spec) says whether z* really fails."""
    import jax.numpy as jnp
    import numpy as np

    from ..latent import rollout_z, starts_from_z
    from .limit_state import evaluate
    from .margins import spec_failed
    d = problem.dim
    z = np.where(np.isfinite(fal.z), fal.z, 0.0).astype(np.float32)[None]
    both = np.concatenate([z, np.zeros((1, d), np.float32)])
    ev = evaluate(problem, both)
    plain = rollout_z(problem.controller, problem.params, problem.x0, jnp.asarray(z), problem.ref, problem.n_steps,
                      window=problem.window, noisy=problem.noisy, noise_kind=problem.noise_kind)
    verified = bool(fal.found and np.asarray(spec_failed(problem.spec, plain.metrics, problem.n_steps,
                                                         problem.params.dt))[0])
    lay = problem.layout
    start = lay.n_start + lay.n_sample
    step_noise = z[0, start:].reshape(lay.n_steps, lay.n_step) if lay.n_step else np.zeros((lay.n_steps, 0))
    x0 = np.asarray(starts_from_z(lay, problem.params, problem.x0, jnp.asarray(z), problem.noise_kind))[0]
    states, nominal = ev.rollout.states[0], ev.rollout.states[1]
    if cfg is not None:  # orbit-centred → world coordinates, as every results file holds them
        from ..study import world
        x0, states, nominal = world(cfg, x0), world(cfg, states), world(cfg, nominal)
    arrays = {"z": z[0], "x0": x0, "states": states, "controls": ev.rollout.controls[0],
              "step_noise": step_noise, "nominal_states": nominal,
              "restarts_z": fal.restarts_z.astype(np.float32), "restarts_beta": fal.restarts_beta,
              "history_g": fal.history_g, "history_norm": fal.history_norm}
    attrs = {"beta": fal.beta, "form_p": fal.form_p, "g": fal.g, "verified": verified, "found": fal.found,
             "rollouts": fal.rollouts, "t_reach": float(plain.metrics.t_reach[0]),
             "final_error": float(plain.metrics.final_error[0])}
    if mc is not None:
        attrs.update(mc_rollouts=mc.rollouts, mc_failures=mc.info["failures"],
                     mc_min_norm=mc.info["min_failure_norm"])
    return arrays, attrs


def _write(out, cfg, seed, kind, controller, spec, groups, identity):
    from .. import cli
    from ..results import atomic_h5, write_arrays, write_provenance
    if not out.exists():
        cli._STACK.callback(cli._if_failed, lambda: out.unlink(missing_ok=True))
    with atomic_h5(out) as fh:
        write_provenance(fh, cfg.to_json(), seed)
        fh.attrs.update(kind=kind, controller=controller, spec=spec.text, identity=json.dumps(identity, sort_keys=True))
        for name, (arrays, attrs) in groups.items():
            write_arrays(fh.create_group(name), arrays, attrs)


def _say(args):
    return (lambda msg: None) if args.json or args.no_progress else (
        lambda msg: print(msg, file=sys.stderr, flush=True))


def _start(args, cfg, controller, spec, seed):
    """What both commands set up once the flags are checked: (out, say, t0, problem, limit
    state, keys)."""
    from .limit_state import rollout_limit_state
    out, say, t0 = _output(args), _say(args), time.perf_counter()
    problem = _problem(cfg, controller, spec, args.json)
    return out, say, t0, problem, rollout_limit_state(problem), _keys(seed)


def cmd_falsify(args) -> int:
    """The `falsify` command (see the module docstring); returns the exit status."""
    import numpy as np
    cfg, controller, spec, seed = _checked(args)
    from .estimators import monte_carlo
    from .falsify import FalsifyOptions, falsify
    out, say, t0, problem, ls, keys = _start(args, cfg, controller, spec, seed)
    say(f"falsify: {controller}, {spec.text}, z of dimension {problem.dim}, {args.restarts} restarts × "
        f"{args.steps} steps")
    fal = falsify(ls, keys["falsify"], FalsifyOptions(restarts=args.restarts, steps=args.steps, screen=args.screen))
    say(f"falsify: {fal.rollouts:.0f} rollout-equivalents; plain Monte Carlo with as many rollouts ...")
    mc = monte_carlo(ls, keys["mc"], max(1, int(round(fal.rollouts))))
    arrays, attrs = falsify_record(problem, fal, mc, cfg)
    if out is not None:
        _write(out, cfg, seed, "falsify", controller, spec, {"falsify": (arrays, attrs)},
               {"config": cfg.to_dict(), "controller": controller, "spec": spec.text, "seed": seed,
                "restarts": args.restarts, "steps": args.steps, "screen": args.screen})
    mc_norm = mc.info["min_failure_norm"]
    result = {"beta": fal.beta if fal.found else None, "form_p": fal.form_p, "verified": attrs["verified"],
              "x0": [float(v) for v in arrays["x0"]], "rollouts": int(round(fal.rollouts)),
              "step_noise_norm": float(np.linalg.norm(arrays["step_noise"])),
              "g": fal.g if fal.found else None, "mc_rollouts": int(mc.rollouts), "mc_failures": mc.info["failures"],
              "mc_min_norm": mc_norm if math.isfinite(mc_norm) else None, "controller": controller, "spec": spec.text}
    if args.json:
        print(json.dumps(result))
        return 0
    if fal.found:
        x = arrays["x0"]
        print(f"most likely failure: beta = |z*| = {fal.beta:.4f}, first-order p = Phi(-beta) = {fal.form_p:.3e}; "
              f"start ({x[0]:.3f}, {x[1]:.3f}, {x[2]:.3f}), t_reach {attrs['t_reach']:.2f} s, final error "
              f"{attrs['final_error']:.3f} m, per-step noise ‖z_steps‖ = {np.linalg.norm(arrays['step_noise']):.3f} "
              f"(all of it in --out); re-run through the plain rollout: "
              + ("fails (verified)" if attrs["verified"] else "does NOT fail (not verified)"))
    else:
        print(f"no failure found in {args.restarts} restarts × {args.steps} steps (more --restarts or --steps)")
    print(f"plain Monte Carlo with the same {int(mc.rollouts)} rollouts: {mc.info['failures']} failures"
          + (f", the most likely at |z| = {mc_norm:.4f}" if math.isfinite(mc_norm) else ""))
    print(f"{int(round(fal.rollouts))} rollout-equivalents in {time.perf_counter() - t0:.1f} s"
          + (f"; wrote {out}" if out is not None else ""))
    return 0


def cmd_failure(args) -> int:
    """The `failure` command (see the module docstring); returns the exit status."""
    import numpy as np
    cfg, controller, spec, seed = _checked(args)
    from .falsify import FalsifyOptions
    opts = FalsifyOptions(restarts=args.restarts, steps=args.steps, screen=args.screen)
    if args.method == "is":
        need = opts.restarts * (opts.steps * 3.0 + 1) + opts.screen + 1 + 1
        if args.budget <= need:
            raise ConfigError(f"--budget = {args.budget}: must exceed falsify's {int(need)} rollout-equivalents "
                              f"(--restarts {opts.restarts} × --steps {opts.steps} × 3) for --method is")
    from .estimators import estimate, importance_sampling
    from .falsify import falsify
    out, say, t0, problem, ls, keys = _start(args, cfg, controller, spec, seed)
    say(f"failure: {controller}, {spec.text}, z of dimension {problem.dim}, method {args.method}, "
        f"budget {args.budget} rollouts")
    groups = {}
    try:
        if args.method == "is":
            fal = falsify(ls, keys["falsify"], opts)
            est = importance_sampling(ls, keys["sample"], args.budget, falsification=fal)
            groups["falsify"] = falsify_record(problem, fal, cfg=cfg)
        else:
            est = estimate(args.method, ls, keys["sample"], args.budget)
    except RuntimeError as err:  # the method could not run (no failure found, budget spent)
        from .. import cli
        return cli._fail(str(err), 1)
    arrays = {"samples": est.samples.astype(np.float32), "g": est.g, "weights": est.weights}
    attrs = {"p": est.p, "ci": np.asarray(est.ci), "cov": est.cov, "rollouts": est.rollouts, "method": est.method}
    for k, v in est.info.items():
        if isinstance(v, np.ndarray):
            arrays[k] = v
        else:
            attrs[k] = v
    groups["failure"] = (arrays, attrs)
    if out is not None:
        _write(out, cfg, seed, "failure", controller, spec, groups,
               {"config": cfg.to_dict(), "controller": controller, "spec": spec.text, "seed": seed,
                "method": args.method, "budget": args.budget, "restarts": args.restarts, "steps": args.steps,
                "screen": args.screen})
    if args.json:
        extra = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in attrs.items()
                 if isinstance(v, (bool, int, float)) and k not in ("p", "cov", "rollouts")}
        print(json.dumps({"p": est.p, "ci": [est.ci[0], est.ci[1]],
                          "cov": est.cov if math.isfinite(est.cov) else None,
                          "rollouts": int(round(est.rollouts)), "method": est.method, "controller": controller,
                          "spec": spec.text, **extra}))
        return 0
    print(est.line())
    print(f"{time.perf_counter() - t0:.1f} s" + (f"; wrote {out}" if out is not None else ""))
    return 0


__all__ = ["add_parsers", "cmd_falsify", "cmd_failure", "falsify_record"]
