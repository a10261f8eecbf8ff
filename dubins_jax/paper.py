"""The paper's Section VI as a batched study (computation only; `cli` writes it out).

Runs, for every controller of the config, on the same draws:
  * the nominal start x0 (no disturbance), trajectories kept   → /nominal/<c>
  * the paper's "10 alternate starts": 10 draws with the study's start σ from the
    `alternates` subkey, trajectories kept                      → /alternates/<c>
  * N disturbed starts, metrics only                            → /<c>
The paper does not list its 10 starts; these are a fixed, seeded stand-in.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .config import Config, DisturbanceConfig
from .disturbances import disturbed_starts, sample_keys, study_keys
from .planning import WORDS, Plan
from .statistics import summarize
from .study import centred, check_plan, nominal_plan, run_batch, run_samples, sim_params, world

N_ALTERNATES = 10


class PaperResults(NamedTuple):
    """Everything `reproduce` stores (NumPy arrays and plain dicts)."""

    plan: dict
    plan_attrs: dict
    disturbed: dict  # controller → {"x0": (S, 3), metric: (S,)}
    summaries: dict  # controller → summary attributes
    nominal: dict  # controller → {"states", "controls", metrics...}
    alternates: dict  # controller → {"x0", "states", "controls", metrics...}


def plan_record(p: Plan, dt: float, method: str = "shooting", check=None, cfg: Config | None = None):
    """The /plan datasets and attributes of a plan (with `check`, a `study.PlanCheck`, also
    its exact minimum time, gap and tolerance).

    With `cfg`, `p` is the study's orbit-centred plan (`study.nominal_plan`) and is written in
    world coordinates, in float64: x0 = start.nominal as configured, states + (c, 0)."""
    x0, states = np.asarray(p.x0), np.asarray(p.states)
    if cfg is not None:
        x0, states = np.asarray(cfg.start.nominal, np.float64), world(cfg, states)
    arrays = {
        "x0": x0,
        "controls": np.asarray(p.controls),
        "states": states,
        "knots_controls": np.asarray(p.knots_controls),
        "knots_durations": np.asarray(p.knots_durations),
        "loss_history": np.asarray(p.loss_history),
        "grad_norm_history": np.asarray(p.grad_norm_history),
    }
    attrs = {
        "dt": float(dt),
        "time_to_orbit": float(p.time_to_orbit),
        "join_index": int(p.join_index),
        "converged": bool(p.converged),
        "final_loss": float(p.final_loss),
        "direction": np.asarray(p.direction),
        "word": WORDS[int(p.word)] if int(p.word) >= 0 else "",
        "method": method,
    }
    if check is not None:
        attrs.update(
            exact_time=check.exact_time, gap=check.gap, gap_tolerance=check.tolerance, allow_unconverged=check.allowed
        )
    return arrays, attrs


def _trajectories(cfg, controller, params, ref, x0s, keys):
    out = run_batch(cfg, controller, params, ref, x0s, keys, keep_trajectory=True)
    rec = {k: np.asarray(v) for k, v in out.metrics._asdict().items()}
    # starts and trajectories leave in world coordinates (the rollouts ran centred)
    rec.update(x0=world(cfg, x0s), states=world(cfg, out.states), controls=np.asarray(out.controls))
    return rec


def _starts_only(dist: DisturbanceConfig) -> bool:
    """Whether a disturbance acts on the starts alone (every rollout-time value at its default
    of none, whatever its kind and scale, which then scale nothing but the start σ)."""
    return dataclasses.replace(dist, start_sigma=(0.0, 0.0, 0.0), kind="gaussian", scale=1.0) == DisturbanceConfig(
        start_sigma=(0.0, 0.0, 0.0)
    )


def run_paper(
    cfg: Config, progress: Callable[[str, int], None] | None = None, on_plan: Callable | None = None
) -> PaperResults:
    """Plan, then roll every controller out on the nominal, alternate and disturbed starts.

    Args:
        cfg: validated `Config` (the paper's defaults unless overridden).
        progress: called as progress(stage, n) with n samples just finished.
        on_plan: called with the plan's `study.PlanCheck` before any rollout (the command
            line stops there when the plan failed).
    """
    tick = (lambda stage, n: progress(stage, n)) if progress else (lambda stage, n: None)
    keys = study_keys(cfg.seed)
    p = nominal_plan(cfg)
    check = check_plan(cfg, p)
    if on_plan is not None:
        on_plan(check)
    tick("plan", 0)
    ref = p.reference()
    params = sim_params(cfg)
    x_nom = jnp.asarray(centred(cfg, cfg.start.nominal), jnp.float32)

    alt_start, alt_noise = jax.random.split(keys.alternates)
    alt_idx = np.arange(N_ALTERNATES)
    alt_x0 = disturbed_starts(alt_start, alt_idx, x_nom, params.disturbance, cfg.disturbance.kind)
    alt_keys = sample_keys(alt_noise, alt_idx)
    nominal, alternates = {}, {}
    if _starts_only(cfg.disturbance):
        # The rollouts see no disturbance but the starts' (the paper's case): the nominal start
        # flies with the alternates, in one program per controller, not two (per sample the
        # same numbers: results do not depend on the batch).
        for c in cfg.controllers:
            rec = _trajectories(
                cfg,
                c,
                params,
                ref,
                jnp.concatenate([x_nom[None], alt_x0]),
                jnp.concatenate([sample_keys(keys.noise, [0]), alt_keys]),
            )
            nominal[c] = {k: v[0] for k, v in rec.items()}
            alternates[c] = {k: v[1:] for k, v in rec.items()}
    else:
        quiet = dataclasses.replace(cfg, disturbance=DisturbanceConfig(start_sigma=(0.0, 0.0, 0.0)))
        for c in cfg.controllers:
            rec = _trajectories(quiet, c, sim_params(quiet), ref, x_nom[None], sample_keys(keys.noise, [0]))
            nominal[c] = {k: v[0] for k, v in rec.items()}
        alternates = {c: _trajectories(cfg, c, params, ref, alt_x0, alt_keys) for c in cfg.controllers}
    tick("nominal", 0)
    tick("alternates", 0)

    batches = run_samples(cfg, ref, keys, progress=lambda n: tick("samples", n))
    disturbed = {c: {"x0": b.x0, **b.metrics} for c, b in batches.items()}
    summaries = {c: summarize(b.metrics) for c, b in batches.items()}
    arrays, attrs = plan_record(p, cfg.dt, cfg.planner.method, check, cfg=cfg)
    return PaperResults(
        plan=arrays, plan_attrs=attrs, disturbed=disturbed, summaries=summaries, nominal=nominal, alternates=alternates
    )


def format_table(summaries: dict) -> str:
    """The per-controller table `reproduce` and `study` print: every row has the header's
    column boundaries, whatever the values (`format_cell`) and the controllers' names."""
    cols = [
        ("reached", "reached_rate", "{:.1%}"),
        ("captured", "captured_rate", "{:.1%}"),
        ("t_reach med", "t_reach_median", "{:.2f}"),
        ("t_reach p95", "t_reach_p95", "{:.2f}"),
        ("cost med", "control_cost_median", "{:.3f}"),
        ("cost p95", "control_cost_p95", "{:.3f}"),
        ("err med", "final_error_median", "{:.3f}"),
        ("err p95", "final_error_p95", "{:.3f}"),
    ]
    first = max([12, *(len(name) for name in summaries)])  # the next column starts with a space
    head = f"{'controller':<{first}}" + "".join(f"{c:>13}" for c, _, _ in cols)
    lines = [head, "-" * len(head)]
    for name, s in summaries.items():
        lines.append(f"{name:<{first}}" + "".join(format_cell(f, s[k], 13) for _, k, f in cols))
    return "\n".join(lines)


def format_cell(fmt: str, value, width: int) -> str:
    """`format_value(fmt, value)` right-aligned in `width` characters with at least one space
    before it: a value too wide for `fmt` (a cost of 1e20) is written with 3 significant
    digits, or in scientific notation with fewer, so that the columns never run together.

    Example:
        >>> format_cell("{:.3f}", 2.5, 8), format_cell("{:.3f}", 1.234e20, 8)
        ('   2.500', ' 1.2e+20')
    """
    text = format_value(fmt, value)
    for alt in ("{:.3g}", "{:.2e}", "{:.1e}", "{:.0e}"):
        if len(text) < width:
            break
        text = format_value(alt, value)
    return f"{text:>{width}}"


def format_value(fmt: str, value) -> str:
    """`fmt.format(value)`, or "—" for NaN (a quantile over no finite sample)."""
    return "—" if isinstance(value, float) and math.isnan(value) else fmt.format(value)
