"""What `dubins-jax falsify` and `dubins-jax failure` share: their flags, their checks, the
problem they search, and their results file.

    dubins-jax falsify CONFIG.toml --spec SPEC [--controller NAME] [--restarts N] [--steps K]
                       [--screen M] [--refine K] [--seed S] [--out FILE.h5] [--force] [--json]
    dubins-jax failure CONFIG.toml --spec SPEC [--controller NAME]
                       [--method auto|mc|is|ce|subset] [--budget N] [--runs R] [--strict]
                       [--seed S] [--restarts N] [--steps K] [--screen M] [--refine K]
                       [--out FILE.h5] [--force] [--json]

Every flag is checked before any work (one line naming the flag, the value and what is
allowed; exit 2; nothing written).  Without --out nothing is written; with it the results
file goes through a temporary file renamed into place (`results.atomic_h5`) and an existing
file is replaced only with --force.

Results file layout (D = len(z), H steps, R restarts, Q failure regions, k kept samples, L
levels, N per level):
    /           attrs: config (JSON), seed, provenance, kind ("falsify" or "failure"),
                controller, spec, identity
    /falsify    z (D,), x0 (3,), states (H+1, 3), controls (H,), step_noise (H, n_step) (the
                standard-normal per-step part of z), nominal_states (H+1, 3) (z = 0),
                restarts_z (R, D), restarts_beta (R,), history_g (K, R), history_norm (K, R),
                regions_z (Q, D), regions_beta (Q,), regions_g (Q,), regions_counts (Q,),
                regions_refined (Q,), regions_x0 (Q, 3) (each region's start, world
                coordinates), regions_verified (Q,) (its plain rollout fails);
                attrs beta, form_p, g, verified, found, rollouts, evaluated, failures,
                nominal_fails, screen_p, warning, mc_rollouts, mc_failures, mc_min_norm
                                                 (falsify; and failure --method is)
    /failure    samples (k, D), g (k,), weights (k,) (the final-level samples, at most 10,000);
                subset: thresholds (L,), p_levels (L+1,), gammas, acceptance, sigmas,
                level_g (L+1, N), level_z3 (L+1, N, 3); is: design_points, betas,
                mixture_weights; ce: levels, means; subset: run_p, run_cov (R,); attrs p, ci,
                cov, rollouts, method, trusted, diagnostics (a JSON list of sentences) and the
                method's scalars (cov_upper, converged, ess, khat, spread, ...)    (failure)
    /failure/stages/NAME   auto's stages (screen, subset, is, is_pilot; or screen, mc), each
                laid out as /failure                                    (failure, auto)
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import jax.numpy as jnp
import numpy as np

from .. import study as studies
from ..config import SEED_MAX, ConfigError, from_dict, group_name, load_toml, refuse_start_file
from ..controllers import CONTROLLERS, resolve
from ..latent import rollout_z, starts_from_z
from ..rare_events.falsification import FalsifyOptions
from ..rare_events.limit_state import evaluate, problem_from_config, rollout_limit_state
from ..rare_events.margins import parse_spec, spec_failed
from ..results import atomic_h5, write_arrays, write_provenance
from .context import RunContext
from .flags import int_arg
from .outputs import config_inputs, output_path, prepare_output, refuse_existing, remove_on_failure
from .plans import plan_checked


def add_shared_args(p, common) -> None:
    """The flags of both commands (`common`: --set, --no-progress)."""
    p.add_argument("config", metavar="CONFIG.toml", help="the study's config (disturbance, horizon, gains)")
    p.add_argument(
        "--spec",
        required=True,
        metavar="SPEC",
        help="what counts as a failure: not_captured, not_reached, t_reach>T (s) or final_error>E (m)",
    )
    p.add_argument(
        "--controller",
        metavar="NAME",
        help="the controller: a built-in's name or a user controller 'module:attribute' (default: the config's first)",
    )
    p.add_argument("--seed", type=int_arg("--seed", 0, SEED_MAX), help="root seed (default: the config's seed)")
    defaults = FalsifyOptions()
    p.add_argument(
        "--restarts",
        type=int_arg("--restarts", 1, 4096),
        default=defaults.restarts,
        help=f"falsify's gradient restarts, optimised as one batch (default {defaults.restarts})",
    )
    p.add_argument(
        "--steps",
        type=int_arg("--steps", 1, 100_000),
        default=defaults.steps,
        help=f"falsify's gradient steps per restart (default {defaults.steps})",
    )
    p.add_argument(
        "--screen",
        type=int_arg("--screen", 0, 10**7),
        default=defaults.screen,
        metavar="M",
        help=f"falsify first evaluates M samples of {defaults.screen_scale:g}·N(0, I) and starts half its "
        "restarts from them (counted in the rollouts; finds failure modes behind a discontinuity, "
        f"e.g. a loop taken or not; default {defaults.screen})",
    )
    p.add_argument(
        "--refine",
        type=int_arg("--refine", 0, 4096),
        default=defaults.refine_chains,
        metavar="K",
        help="falsify's derivative-free refinement chains, shared round the failure regions found "
        f"(each up to {defaults.refine_steps} steps × {defaults.refine_moves} rollouts; default "
        f"{defaults.refine_chains}; 0: none)",
    )
    p.add_argument("--out", metavar="FILE.h5", help="results file (default: none written)")
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    common(p)


def checked(args):
    """(cfg, controller, spec, seed): every input checked before any work.  `controller` is
    the name the results go by, as a study's group (a user controller's attribute);
    `cfg.controllers[0]` is the entry it came from (a built-in's name or 'module:attribute')."""
    try:
        spec = parse_spec(args.spec)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    base = load_toml(args.config, overrides=args.overrides, check=False)
    entry = args.controller or base.controllers[0]
    if ":" not in entry and entry not in CONTROLLERS:
        raise ConfigError(
            f"--controller = {entry!r}: must be one of {', '.join(sorted(CONTROLLERS))}, "
            "or a user controller 'module:attribute'"
        )
    # validated, for this controller alone (the [gains.NAME] of the file's other controllers dropped;
    # a user controller is imported here, so a missing module is refused before any work)
    own = {k: v for k, v in base.gains.items() if k == group_name(entry)}
    cfg = from_dict({"controllers": [entry]}, base=dataclasses.replace(base, gains=own))
    controller = group_name(entry)
    refuse_start_file(
        cfg, "falsify and failure search the Gaussian start around start.nominal (the start is part of z)"
    )
    if spec.kind == "t_reach" and spec.threshold >= cfg.horizon:
        raise ConfigError(
            f"--spec = {args.spec!r}: T must be below the horizon {cfg.horizon:g} s "
            "(t_reach>T with T ≥ horizon is not_reached)"
        )
    seed = cfg.seed if args.seed is None else args.seed
    return cfg, controller, spec, seed


def _output(args, ctx: RunContext, cfg):
    """The checked --out path, locked, or None."""
    if not args.out:
        return None
    out = output_path(args, config_inputs(args.config, [cfg]))
    refuse_existing(out, args.force)
    prepare_output(ctx, out, args.force)
    return out


def _problem(cfg, spec, quiet):
    """The `FailureProblem` of the config's one controller: a built-in's name, or the imported
    `Controller`, named, with the config's gains (as a study runs it)."""
    controller = resolve(studies.controller_of(cfg, cfg.controllers[0]))
    plan = studies.nominal_plan(cfg)
    if controller.uses_reference:
        plan_checked(cfg, plan, quiet=quiet)
    return problem_from_config(cfg, controller, spec, plan=plan)


def _keys(seed):
    """Named subkeys of the root seed (uint32 pairs, as the estimators' NumPy generators take)."""
    return {name: np.array([seed, i + 1], np.uint32) for i, name in enumerate(("falsify", "sample", "mc"))}


def falsify_options(args) -> FalsifyOptions:
    """The `FalsifyOptions` of the shared flags."""
    return FalsifyOptions(restarts=args.restarts, steps=args.steps, screen=args.screen, refine_chains=args.refine)


def _plain_failed(problem, z):
    """((S,) whether each z (S, D) fails by the plain rollout's boolean metric, that metrics-only
    `Rollout`)."""
    plain = rollout_z(
        problem.controller,
        problem.params,
        problem.x0,
        jnp.asarray(z, jnp.float32),
        problem.ref,
        problem.n_steps,
        window=problem.window,
        noisy=problem.noisy,
        noise_kind=problem.noise_kind,
    )
    return np.asarray(spec_failed(problem.spec, plain.metrics, problem.n_steps, problem.params.dt)), plain


def falsify_record(problem, fal, mc=None, cfg=None) -> tuple:
    """(/falsify arrays, attrs) of a `Falsification`, with every region's failure re-run: the
    plain rollout (metrics only, the boolean metric of the spec) says whether it really
    fails."""
    d = problem.dim
    z = np.where(np.isfinite(fal.z), fal.z, 0.0).astype(np.float32)[None]
    both = np.concatenate([z, np.zeros((1, d), np.float32)])
    ev = evaluate(problem, both)
    reg = fal.regions
    rz = np.concatenate([z, reg.z.astype(np.float32)])
    failed, plain = _plain_failed(problem, rz)
    verified = bool(fal.found and failed[0])
    lay = problem.layout
    start = lay.n_start + lay.n_sample
    step_noise = z[0, start:].reshape(lay.n_steps, lay.n_step) if lay.n_step else np.zeros((lay.n_steps, 0))
    x0s = np.asarray(starts_from_z(lay, problem.params, problem.x0, jnp.asarray(rz), problem.noise_kind))
    x0, regions_x0 = x0s[0], x0s[1:]
    # `evaluate` keeps the trajectories, so states and controls are set
    states, nominal = ev.rollout.states[0], ev.rollout.states[1]  # type: ignore[index]
    if cfg is not None:  # orbit-centred → world coordinates, as every results file holds them
        x0, states, nominal = studies.world(cfg, x0), studies.world(cfg, states), studies.world(cfg, nominal)
        regions_x0 = studies.world(cfg, regions_x0)
    arrays = {
        "z": z[0],
        "x0": x0,
        "states": states,
        "controls": ev.rollout.controls[0],  # type: ignore[index]
        "step_noise": step_noise,
        "nominal_states": nominal,
        "restarts_z": fal.restarts_z.astype(np.float32),
        "restarts_beta": fal.restarts_beta,
        "history_g": fal.history_g,
        "history_norm": fal.history_norm,
        "regions_z": reg.z.astype(np.float32),
        "regions_beta": reg.beta,
        "regions_g": reg.g,
        "regions_counts": reg.counts,
        "regions_refined": reg.refined,
        "regions_x0": np.asarray(regions_x0, np.float64).reshape(-1, 3),
        "regions_verified": failed[1:],
    }
    attrs = {
        "beta": fal.beta,
        "form_p": fal.form_p,
        "g": fal.g,
        "verified": verified,
        "found": fal.found,
        "rollouts": fal.rollouts,
        "evaluated": fal.evaluated,
        "failures": fal.failures,
        "nominal_fails": fal.nominal_fails,
        "screen_p": fal.screen_p,
        "warning": fal.warning,
        "t_reach": float(plain.metrics.t_reach[0]),
        "final_error": float(plain.metrics.final_error[0]),
    }
    if mc is not None:
        attrs.update(mc_rollouts=mc.rollouts, mc_failures=mc.info["failures"], mc_min_norm=mc.info["min_failure_norm"])
    return arrays, attrs


def write(ctx: RunContext, out, cfg, seed, kind, controller, spec, groups, identity):
    """The results file of either command (the layout of the module docstring)."""
    remove_on_failure(ctx, out)
    with atomic_h5(out) as fh:
        write_provenance(fh, cfg.to_json(), seed)
        fh.attrs.update(kind=kind, controller=controller, spec=spec.text, identity=json.dumps(identity, sort_keys=True))
        for name, (arrays, attrs) in groups.items():
            write_arrays(fh.create_group(name), arrays, attrs)


def _say(args):
    return (
        (lambda msg: None) if args.json or args.no_progress else (lambda msg: print(msg, file=sys.stderr, flush=True))
    )


def start(args, ctx: RunContext, cfg, controller, spec, seed):
    """What both commands set up once the flags are checked: (out, say, t0, problem, limit
    state, keys)."""
    out, say, t0 = _output(args, ctx, cfg), _say(args), time.perf_counter()
    problem = _problem(cfg, spec, args.json)
    return out, say, t0, problem, rollout_limit_state(problem), _keys(seed)
