"""`dubins-jax tune CONFIG.toml --controller NAME --params KEY,...`: tune a controller's gains.

Everything is checked before any work (one line naming the flag, the value and what is
allowed; exit 2; nothing written); the results file is written through a temporary file
renamed into place (`results.atomic_h5`), and neither it nor the figure replaces an
existing file without --force.

Results file layout (all NumPy; P keys, K gradient steps, n random points, N validation
samples):
    /               attrs: config (JSON), seed, provenance, kind = "tune", identity,
                    controller, keys (JSON), objective, label, alpha, cvar_of, temperature,
                    estimator, method, budget, batch, validation_seed, validated (JSON: the table),
                    paired_differences (JSON: tuned − default and tuned − random_search on the
                    shared draws, paired bootstrap 95% intervals)
    /space          attrs: keys, kinds, lo, hi, default (the box)
    /gradient       z (K+1, P), values (K+1, P), smooth (K,), exact (K,), grad_norm (K,),
                    rollouts (K,), seconds (K,), batch (K,) (the samples of each step's batch);
                    attrs learning_rate, steps, batch, method
    /random_search  values (n, P), smooth (n,), exact (n,), best_so_far (n,), rollouts (n,),
                    seconds (n,); attrs best
    /validation/<default|tuned|random_search>
                    values (P,), the per-sample metrics (N,); attrs value, lo, hi, n, method,
                    higher_is_better and the `statistics.summarize` summary
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from .. import results
from .. import study as studies
from ..closed_loop import dummy_reference
from ..config import SEED_MAX, ConfigError, from_dict, group_name, load_toml, refuse_start_file
from ..controllers import CONTROLLERS, resolve
from ..figures import tune_figure
from ..results import atomic_h5, write_arrays, write_provenance
from ..study import controller_of
from ..tune.objectives import CVAR_OF, DEFAULT_ALPHA, OBJECTIVES, Settings, label, paired_difference
from ..tune.search import gradient_search, largest_batch, make_problem, random_search, rollouts_per_step, validate
from ..tune.space import make_space, parse_keys
from .context import RunContext
from .outputs import config_inputs, not_an_input, output_path, prepare_output, refuse_existing, remove_on_failure
from .plans import plan_checked

METHODS = ("default", "tuned", "random_search")


def add_parser(sub, common) -> None:
    """Register `tune` on the CLI's subparsers (`common` adds --set and --no-progress)."""
    p = sub.add_parser("tune", help="tune a controller's gains by gradient descent through the rollouts")
    p.add_argument("config", metavar="CONFIG.toml", help="the study's config (its disturbance, horizon, gains)")
    p.add_argument(
        "--controller",
        required=True,
        metavar="NAME",
        help="the controller to tune: a built-in's name, e.g. clf or mclf, or a user controller 'module:attribute'",
    )
    p.add_argument(
        "--params",
        required=True,
        metavar="KEY,KEY,...",
        help="config keys to tune, e.g. clf.a,clf.eps or tracker.k_y,tracker.k_theta,tracker.closeness",
    )
    p.add_argument(
        "--objective",
        default="capture",
        choices=OBJECTIVES,
        help="capture: captured rate; cost: mean t_reach + control cost; cvar: the tail "
        "(CVaR_alpha) of --cvar-of (default capture)",
    )
    p.add_argument("--alpha", default=DEFAULT_ALPHA, metavar="A", help="CVaR level in (0, 1) (default 0.1)")
    p.add_argument(
        "--cvar-of", default="final_error", choices=CVAR_OF, help="what cvar takes the tail of (default final_error)"
    )
    p.add_argument(
        "--estimator",
        default="pathwise",
        choices=("pathwise", "difference"),
        help="pathwise (default): jax.grad through the rollouts (a central difference for keys "
        "without a pathwise derivative, e.g. tracker.closeness); difference: central "
        "differences on the same batch for every key (2 x batch rollouts per key and step)",
    )
    p.add_argument(
        "--method",
        default="adam",
        choices=("adam", "bfgs"),
        help="adam (default): Adam on fresh batches each step; bfgs: quasi-Newton with a line search "
        "on one fixed batch, doubled each time the search stalls on it (see docs/guides/tuning.md)",
    )
    p.add_argument(
        "--warm-start",
        default="0",
        metavar="N",
        help="start the gradient search from the best of N random points of the box (N x batch "
        "rollouts of the budget) instead of the config's values (default 0)",
    )
    p.add_argument(
        "--budget",
        default="32768",
        metavar="N",
        help="rollouts for the gradient search, and the same for random search (default 32768)",
    )
    p.add_argument("--batch", default="512", metavar="B", help="samples per gradient step (default 512)")
    p.add_argument(
        "--learning-rate",
        default="0.15",
        metavar="LR",
        help="Adam's first step in the reparameterised variables (default 0.15; adam only)",
    )
    p.add_argument(
        "--temperature", default="0.05", metavar="TAU", help="smoothing width of the objectives in m (default 0.05)"
    )
    p.add_argument("--seed", metavar="S", help="seed of the training draws (default: the config's seed)")
    p.add_argument(
        "--validation-seed",
        metavar="S",
        help="seed of the held-out validation study (default: seed + 1); its size is the config's samples",
    )
    p.add_argument(
        "--out",
        metavar="FILE.h5",
        help="results file (default runs/<config name>_tune_<controller>.h5); the figure "
        "goes next to it as <name>_objective.png",
    )
    p.add_argument("--force", action="store_true", help="replace an existing results file and figure")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    common(p)
    p.set_defaults(run=run)


def _number(flag, text, kind=float, lo=None, hi=None, lo_open=False, hi_open=False):
    """`text` as a number in the range, or a one-line `ConfigError` naming the flag."""
    bounds = (
        f"{'(' if lo_open else '['}{lo if lo is not None else '-inf'}, "
        f"{hi if hi is not None else 'inf'}{')' if hi_open or hi is None else ']'}"
    )
    what = f"must be {'an integer' if kind is int else 'a number'} in {bounds}"
    try:
        v = kind(text)
    except (TypeError, ValueError):
        raise ConfigError(f"{flag} = {text!r}: {what}") from None
    if kind is float and not math.isfinite(v):
        raise ConfigError(f"{flag} = {text!r}: {what}")
    if (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and (v >= hi if hi_open else v > hi)):
        raise ConfigError(f"{flag} = {text!r}: {what}")
    return v


def _checked(args):
    """Every input, checked before any work: (cfg, space, settings, run dict)."""
    if ":" not in args.controller and args.controller not in CONTROLLERS:
        raise ConfigError(
            f"--controller = {args.controller!r}: must be one of {', '.join(sorted(CONTROLLERS))}, "
            "or a user controller 'module:attribute'"
        )
    if ":" not in args.controller:
        parse_keys(args.params, args.controller)  # before the config: the flags first
    base = load_toml(args.config, overrides=args.overrides, check=False)
    own = {k: v for k, v in base.gains.items() if k == group_name(args.controller)}  # the others' dropped
    cfg = from_dict({"controllers": [args.controller]}, base=dataclasses.replace(base, gains=own))  # validated
    keys = parse_keys(args.params, args.controller, cfg)
    refuse_start_file(cfg, "tune draws fresh starts around start.nominal at every step")
    settings = Settings(
        args.objective,
        _number("--alpha", args.alpha, lo=0.0, hi=1.0, lo_open=True, hi_open=True),
        args.cvar_of,
        _number("--temperature", args.temperature, lo=0.0, lo_open=True),
    )
    batch = _number("--batch", args.batch, int, 1, 65536)
    budget = _number("--budget", args.budget, int, 1, 10**8)
    lr = _number("--learning-rate", args.learning_rate, lo=0.0, hi=100.0, lo_open=True)
    seed = cfg.seed if args.seed is None else _number("--seed", args.seed, int, 0, SEED_MAX)
    default_vs = seed + 1 if seed < SEED_MAX else seed - 1
    vseed = (
        default_vs
        if args.validation_seed is None
        else _number("--validation-seed", args.validation_seed, int, 0, SEED_MAX)
    )
    if vseed == seed:
        raise ConfigError(
            f"--validation-seed = {vseed}: must differ from the training seed {seed} (validation is on held-out draws)"
        )
    space = make_space(cfg, keys, args.estimator)
    per_step = rollouts_per_step(space, batch)
    warm = _number("--warm-start", args.warm_start, int, 0, 10**6)
    if budget < per_step + warm * batch:
        by_differences = " x (1 + 2 per key estimated by differences)" if per_step > batch else ""
        step = f"{per_step} rollouts (--batch {batch}{by_differences})"
        warmth = f" after the --warm-start's {warm} x {batch}" if warm else ""
        raise ConfigError(f"--budget = {budget}: must leave at least one gradient step, {step}{warmth}")
    # the kept trajectories and, for a reverse pass, the scan's residuals: XLA's memory analysis
    # of the CLF's gradient step gives 232 bytes per sample and step in float32; 512 leaves room
    # for the trackers' larger carry
    most = largest_batch(args.method, batch)  # bfgs doubles its batch when it stalls
    need = most * (cfg.n_steps + 1) * (512 if any(space.pathwise) else 64) + 2**28
    avail = results.available_memory()
    if avail is not None and need > avail:
        grown = f" (--method bfgs grows it to {most})" if most > batch else ""
        raise ConfigError(
            f"--batch = {batch}: a step{grown} needs about {need / 2**30:.1f} GiB of memory for "
            f"{cfg.n_steps} steps but {avail / 2**30:.1f} GiB is available; use a smaller --batch"
        )
    run = dict(
        controller=group_name(args.controller),  # its identity, as a study's group; cfg.controllers[0] its entry
        keys=list(keys),
        objective=settings.objective,
        alpha=settings.alpha,
        cvar_of=settings.cvar_of,
        temperature=settings.temperature,
        estimator=args.estimator,
        method=args.method,
        budget=budget,
        batch=batch,
        learning_rate=lr,
        warm_start=warm,
        seed=seed,
        validation_seed=vseed,
        validation_samples=cfg.samples,
    )
    return cfg, space, settings, run


def _paths(args, run, cfg):
    """(results file, figure file), checked: writable folder, not an input, no overwrite
    without --force."""
    if args.out is None:
        args.out = str(Path("runs") / f"{Path(args.config).stem}_tune_{run['controller']}.h5")
        Path(args.out).parent.mkdir(exist_ok=True)
    inputs = config_inputs(args.config, [cfg])
    out = output_path(args, inputs)
    fig = out.with_name(out.stem + "_objective.png")
    not_an_input(fig, inputs, "--out's figure")
    refuse_existing(out, args.force)
    if fig.exists() and not args.force:
        raise ConfigError(f"--out = {str(out)!r}: its figure {str(fig)!r} exists; pass --force to replace it")
    return out, fig


def run(args, ctx: RunContext) -> int:
    """The `tune` command (see the module docstring); returns the exit status."""
    cfg, space, settings, run = _checked(args)
    out, fig = _paths(args, run, cfg)
    prepare_output(ctx, out, args.force)
    say = (lambda msg: None) if args.json or args.no_progress else (lambda msg: print(msg, file=sys.stderr, flush=True))

    t0 = time.perf_counter()
    if resolve(controller_of(cfg, cfg.controllers[0])).uses_reference:
        plan = studies.nominal_plan(cfg)
        plan_checked(cfg, plan, quiet=args.json)  # refuses a bad plan
        ref = plan.reference()
    else:
        ref = dummy_reference()
    for line in space.describe():
        say(f"tune: {line}")
    problem = make_problem(cfg, cfg.controllers[0], space, settings, run["seed"], ref)
    grad = gradient_search(
        problem,
        run["budget"],
        run["batch"],
        run["learning_rate"],
        run["warm_start"],
        run["seed"],
        progress=lambda k, s, v: say(f"  step {k + 1}: smooth objective {s:.5g} at " + _values_text(space, v)),
        method=run["method"],
    )
    t_grad = time.perf_counter() - t0
    rand = random_search(problem, run["budget"], run["batch"], run["seed"])
    t_rand = time.perf_counter() - t0 - t_grad
    candidates = {
        "default": space.default,
        "tuned": tuple(grad.values[-1]),
        "random_search": tuple(rand.values[rand.best]),
    }
    say(f"tune: validating {', '.join(candidates)} on {cfg.samples} held-out samples (seed {run['validation_seed']})")
    val = validate(cfg, cfg.controllers[0], space, settings, candidates, run["validation_seed"], cfg.samples, ref)
    table = {m: val[m].estimate._asdict() for m in METHODS}
    horizon = cfg.n_steps * cfg.dt
    diffs = {
        f"tuned - {m}": paired_difference(settings, val["tuned"].metrics, val[m].metrics, horizon)
        for m in ("default", "random_search")
    }
    run.update(
        gradient_rollouts=int(grad.rollouts[-1]) if len(grad.rollouts) else 0,
        random_rollouts=int(rand.rollouts[-1]),
        gradient_seconds=t_grad,
        random_seconds=t_rand,
    )

    remove_on_failure(ctx, out)
    with atomic_h5(out) as fh:
        write_tune(fh, cfg, space, settings, run, grad, rand, val, diffs)
    try:
        tune_figure(out, fig)
    except OSError as err:  # the results file is removed again with it (`remove_on_failure`)
        raise results.WriteFailed(f"cannot write {str(fig)!r}: {results.io_reason(err)}") from None
    result = {
        "params": dict(zip(space.keys, candidates["tuned"])),
        "default": dict(zip(space.keys, space.default)),
        "validated": {m: table[m]["value"] for m in METHODS},
        "rollouts": run["gradient_rollouts"],
        "random_search_params": dict(zip(space.keys, candidates["random_search"])),
        "intervals": {m: [table[m]["lo"], table[m]["hi"]] for m in METHODS},
        "objective": _label(settings),
        "method": run["method"],
        "validation_samples": cfg.samples,
        "paired_differences": {k: [d.value, d.lo, d.hi] for k, d in diffs.items()},
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(format_table(space, settings, val, run))
        for k, d in diffs.items():
            print(f"{k}: {d.value:+.4f} [{d.lo:+.4f}, {d.hi:+.4f}] (paired bootstrap 95% on the same draws)")
        print(f"wrote {out} and {fig} in {time.perf_counter() - t0:.1f} s")
    return 0


def _label(settings):
    return label(settings)


def _values_text(space, values) -> str:
    return ", ".join(f"{k} = {float(v):.4g}" for k, v in zip(space.keys, values))


def format_table(space, settings, val: dict, run: dict) -> str:
    """The validation table: one row per method, its gains and the objective with its 95% interval."""
    head = f"{'':15s}" + "".join(f"{k:>18s}" for k in space.keys) + f"   {_label(settings)} [95% interval]"
    lines = [head, "-" * len(head)]
    for m in METHODS:
        v = val[m]
        e = v.estimate
        spent = {
            "default": "",
            "tuned": f"  ({run['gradient_rollouts']} rollouts)",
            "random_search": f"  ({run['random_rollouts']} rollouts)",
        }[m]
        lines.append(
            f"{m:15s}" + "".join(f"{x:18.4g}" for x in v.values) + f"   {e.value:.4f} [{e.lo:.4f}, {e.hi:.4f}]{spent}"
        )
    lines.append(
        f"validated on {val['default'].estimate.n} held-out samples (seed {run['validation_seed']}), "
        f"{val['default'].estimate.method} intervals"
    )
    return "\n".join(lines)


def write_tune(fh, cfg, space, settings, run, grad, rand, val, diffs=None) -> None:
    """Write a tuning run into an open, empty file (the layout of the module docstring)."""
    write_provenance(fh, cfg.to_json(), run["seed"])
    fh.attrs["kind"] = "tune"
    fh.attrs["identity"] = json.dumps(
        {
            "config": cfg.to_dict(),
            **{
                k: run[k]
                for k in (
                    "controller",
                    "keys",
                    "objective",
                    "alpha",
                    "cvar_of",
                    "temperature",
                    "estimator",
                    "method",
                    "budget",
                    "batch",
                    "learning_rate",
                    "warm_start",
                    "seed",
                    "validation_seed",
                )
            },
        },
        sort_keys=True,
    )
    for k, v in run.items():
        fh.attrs[k] = json.dumps(v) if isinstance(v, list) else v
    fh.attrs["label"] = _label(settings)
    fh.attrs["validated"] = json.dumps({m: val[m].estimate._asdict() for m in METHODS})
    fh.attrs["paired_differences"] = json.dumps({k: d._asdict() for k, d in (diffs or {}).items()})
    g = fh.create_group("space")
    g.attrs.update(
        keys=json.dumps(list(space.keys)),
        kinds=json.dumps(list(space.kinds)),
        lo=np.asarray(space.lo),
        hi=np.asarray(space.hi),
        default=np.asarray(space.default),
    )
    write_arrays(
        fh.create_group("gradient"),
        grad._asdict(),
        {
            "learning_rate": run["learning_rate"],
            "steps": len(grad.smooth),
            "batch": run["batch"],
            "method": run["method"],
        },
    )
    write_arrays(
        fh.create_group("random_search"),
        {k: v for k, v in rand._asdict().items() if k != "best"},
        {"best": rand.best, "batch": run["batch"]},
    )
    for m in METHODS:
        v = val[m]
        attrs = {**{k: v for k, v in v.estimate._asdict().items()}, **v.summary}
        write_arrays(fh.create_group(f"validation/{m}"), {"values": np.asarray(v.values), **v.metrics}, attrs)
