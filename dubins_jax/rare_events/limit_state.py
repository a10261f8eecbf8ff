"""The limit state z ↦ g(z): a rollout of the closed loop as a function of its standard-normal z.

Notation: z (S, D) standard normal, one row per sample (D = `latent_layout(...).dim`: the
3 start offsets first, then whatever else is random in the config, e.g. the per-step
noise); g (S,) the margin of a failure `Spec` (`margins`), g ≤ 0 exactly when the sample
failed.  Every estimator sees the limit state only through `LimitState`: a batched g
(NumPy in, NumPy out) and, for `falsify`, its value and gradient.  A linear limit state
with a known answer (`linear_limit_state`) is built the same way, for the tests.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..closed_loop import Rollout, with_gains
from ..controllers import Controller
from ..latent import LatentLayout, latent_layout, rollout_z
from ..study import centred, nominal_plan, sim_params
from .margins import DEFAULT_TAU, Spec, batch_margin, metrics_margin, spec_failed

GRAD_COST = 3.0  # rollout-equivalents of one sample's value and gradient (reverse mode; measured in bench rare)


class LimitState(NamedTuple):
    """A batched limit state and what one evaluation costs.

    Attributes:
        dim: D, the length of z.
        g: z (S, D) NumPy → g (S,) NumPy float64 (the exact-sign margin; S rollouts).
        value_and_grad: z (S, D) → (g (S,), ∂g/∂z (S, D)), or None (then falsify cannot run).
        grad_cost: rollout-equivalents of one row of `value_and_grad`.
        name: a label for reports.
        failures: plain Monte Carlo's streamed kernel, or None (then `monte_carlo` draws z
            on the host and calls g): `failures(key, index, chunk, n)` → `ChunkFailures` of
            the rows z = jax.random.normal(fold_in(key, index), (chunk, D)) float32, drawn
            on the device, of which the first n count.
    """

    dim: int
    g: Callable
    value_and_grad: Callable | None = None
    grad_cost: float = GRAD_COST
    name: str = ""
    failures: Callable | None = None


class ChunkFailures(NamedTuple):
    """One chunk of plain Monte Carlo, reduced on the device (C = chunk, K = `keep_rows(C)`).

    Attributes:
        failed: (C,) bool, the spec's verdict of each row (False past the n rows that count).
        n_failed: () int32, the failures.
        min_norm: () float32, the smallest ‖z‖ among them (inf if none).
        rows: (K, D) float32, the first K failing rows in row order (zeros past `n_failed`).
        row_index: (K,) int32, their row numbers in the chunk (C past `n_failed`).
    """

    failed: jnp.ndarray
    n_failed: jnp.ndarray
    min_norm: jnp.ndarray
    rows: jnp.ndarray
    row_index: jnp.ndarray


def keep_rows(chunk: int) -> int:
    """K, the failing rows a `ChunkFailures` of `chunk` rows carries: all of them up to a
    failure rate of 1/16 (at least 64), so that the (K, D) block stays small beside z."""
    return min(chunk, max(64, chunk // 16))


def mc_normal(key, index, chunk: int, dim: int):
    """The z (chunk, D) float32 of chunk `index` of plain Monte Carlo's device path:
    jax.random.normal(fold_in(key, index), (chunk, D)) (not jitted: `failures` draws the same
    inside its own program)."""
    return jax.random.normal(jax.random.fold_in(key, index), (chunk, dim), jnp.float32)


def linear_limit_state(beta: float, dim: int, direction=None) -> LimitState:
    """g(z) = β − a·z with ‖a‖ = 1: P(g ≤ 0) = Φ(−β) exactly, design point z* = β a.

    Args:
        beta: the reliability index β.
        dim: D.
        direction: (D,) a (normalised here); default the first axis.
    """
    a = np.zeros(dim) if direction is None else np.asarray(direction, np.float64)
    if direction is None:
        a[0] = 1.0
    a = a / np.linalg.norm(a)

    def g(z):
        return beta - np.asarray(z, np.float64) @ a

    def vg(z):
        z = np.asarray(z, np.float64)
        return beta - z @ a, np.broadcast_to(-a, z.shape).copy()

    return LimitState(dim=dim, g=g, value_and_grad=vg, grad_cost=1.0, name=f"linear beta={beta:g}")


# ---------------------------------------------------------------- rollouts


class FailureProblem(NamedTuple):
    """A config's closed loop and a failure spec, as the arguments of the z-rollout.

    Attributes:
        controller, n_steps (H), window, noise_kind: static settings of the rollout (a
            `Controller` is kept without its gains, which travel in `params.gains[name]`);
        noisy: the rollout's static noise `Features` (what z holds beyond the starts).
        spec: the failure `Spec`.
        params: `SimParams` (float32).
        x0: (3,) the nominal start (the start offsets are start_sigma ⊙ z[:, :3]), in the
            study's orbit-centred coordinates (`study.centred`; `study.world` converts back).
        ref: the `Reference` (the nominal plan; any for the CLF).
        layout: the `LatentLayout` of z.
        tau: the soft margin's width (m).
    """

    controller: str | Controller
    spec: Spec
    params: object
    x0: jnp.ndarray
    ref: object
    n_steps: int
    window: int
    noisy: object
    noise_kind: str
    layout: LatentLayout
    tau: float = DEFAULT_TAU

    @property
    def dim(self) -> int:
        return int(self.layout.dim)


def problem_from_config(cfg, controller: str, spec: Spec, tau: float = DEFAULT_TAU, plan=None) -> FailureProblem:
    """The `FailureProblem` of a `Config`: its parameters, nominal start, plan and latent layout.

    Args:
        cfg: `Config` (its horizon, disturbance, gains).
        controller: a built-in's name, or a `Controller` (its gains are `params.gains[name]`, so a
            user controller is best passed as `study.controller_of(cfg, entry)` gives it).
        spec: the failure `Spec`.
        plan: the nominal plan, if already computed (else `study.nominal_plan(cfg)`).
    """
    params = sim_params(cfg)
    if isinstance(controller, Controller):  # hashed as a static setting: its gains go in params
        controller, params = with_gains(controller, params)
        controller = controller._replace(gains=())
    layout = latent_layout(params, cfg.n_steps)
    noisy = layout.features
    if plan is None:
        plan = nominal_plan(cfg)
    return FailureProblem(
        controller=controller,
        spec=spec,
        params=params,
        x0=jnp.asarray(centred(cfg, cfg.start.nominal), jnp.float32),
        ref=plan.reference(),
        n_steps=cfg.n_steps,
        window=cfg.tracker.window,
        noisy=noisy,
        noise_kind=cfg.disturbance.kind,
        layout=layout,
        tau=tau,
    )


def _rollout(problem: FailureProblem, params, x0, ref, z, keep_trajectory: bool = True):
    return rollout_z(
        problem.controller,
        params,
        x0,
        z,
        ref,
        problem.n_steps,
        window=problem.window,
        noisy=problem.noisy,
        noise_kind=problem.noise_kind,
        keep_trajectory=keep_trajectory,
    )


def _static(problem):
    return (
        problem.controller,
        problem.spec,
        problem.n_steps,
        problem.window,
        problem.noisy,
        problem.noise_kind,
        problem.layout,
        problem.tau,
    )


class Evaluation(NamedTuple):
    """What a batch of z gives: margins, the exact verdicts and the rollout's own metrics.

    Attributes:
        margin: `Margin` of (S,) arrays.
        metrics_failed: (S,) `spec_failed` on the rollout's `Metrics` (equals margin.failed).
        rollout: the `Rollout` (trajectories (S, H+1, 3), controls (S, H)).
    """

    margin: object
    metrics_failed: jnp.ndarray
    rollout: Rollout


@partial(jax.jit, static_argnums=0)
def _evaluate(static, params, x0, ref, z) -> Evaluation:
    problem = FailureProblem(static[0], static[1], params, x0, ref, *static[2:])
    out = _rollout(problem, params, x0, ref, z)
    m = batch_margin(problem.spec, out.states, params.orbit, params.delta, params.dt, problem.n_steps, problem.tau)
    return Evaluation(m, spec_failed(problem.spec, out.metrics, problem.n_steps, params.dt), out)


@partial(jax.jit, static_argnums=0)
def _value_and_grad(static, params, x0, ref, z):
    f = lambda zz: _evaluate.__wrapped__(static, params, x0, ref, zz).margin.value
    g, vjp = jax.vjp(f, z)
    return g, vjp(jnp.ones_like(g))[0]  # rows are independent: one VJP gives every row's gradient


@partial(jax.jit, static_argnums=0)
def _metrics_value(static, params, x0, ref, z):
    """g of a final_error spec from a metrics-only rollout (`margins.metrics_margin`)."""
    problem = FailureProblem(static[0], static[1], params, x0, ref, *static[2:])
    out = _rollout(problem, params, x0, ref, z, keep_trajectory=False)
    return metrics_margin(problem.spec, out.metrics, problem.n_steps, params.dt)


@partial(jax.jit, static_argnums=(0, 1))
def _failures(static, chunk: int, params, x0, ref, key, index, n) -> ChunkFailures:
    """Draw chunk `index` on the device, roll it out without trajectories, reduce it."""
    problem = FailureProblem(static[0], static[1], params, x0, ref, *static[2:])
    z = mc_normal(key, index, chunk, problem.dim)
    out = _rollout(problem, params, x0, ref, z, keep_trajectory=False)
    rows = jnp.arange(chunk, dtype=jnp.int32)
    failed = spec_failed(problem.spec, out.metrics, problem.n_steps, params.dt) & (rows < n)
    norm = jnp.sqrt(jnp.sum(z * z, axis=1))
    (where,) = jnp.nonzero(failed, size=keep_rows(chunk), fill_value=chunk)
    kept = jnp.where((where < chunk)[:, None], z[jnp.minimum(where, chunk - 1)], 0.0)
    return ChunkFailures(
        failed=failed,
        n_failed=jnp.sum(failed, dtype=jnp.int32),
        min_norm=jnp.min(jnp.where(failed, norm, jnp.inf)),
        rows=kept,
        row_index=where.astype(jnp.int32),
    )


def _bucket(n: int, chunk: int) -> int:
    """Padded batch size: `chunk`, or the smallest power of two ≥ n (≥ 256, or ≥ 16 for a
    chunk below 256) below it, so that a few compilations serve every batch size."""
    if n >= chunk:
        return chunk
    b = 256 if chunk >= 256 else 16
    while b < n:
        b *= 2
    return min(b, chunk)


def _chunked(fn, z, chunk: int):
    z = np.asarray(z, np.float32)
    outs = []
    for lo in range(0, z.shape[0], chunk):
        part = z[lo : lo + chunk]
        n = part.shape[0]
        size = _bucket(n, chunk)
        if size > n:
            part = np.concatenate([part, np.zeros((size - n, z.shape[1]), np.float32)])
        res = fn(jnp.asarray(part))
        outs.append(jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], res))  # noqa: B023 (applied at once)
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a), *outs)


def evaluate(problem: FailureProblem, z, chunk: int = 1024) -> Evaluation:
    """Roll out the samples z (S, D) with their trajectories; NumPy arrays back."""
    st = _static(problem)
    return _chunked(lambda zz: _evaluate(st, problem.params, problem.x0, problem.ref, zz), z, chunk)


def rollout_limit_state(problem: FailureProblem, chunk: int = 1024, grad_chunk: int = 64) -> LimitState:
    """The `LimitState` of a `FailureProblem`: g from batched rollouts (chunks of `chunk`,
    padded to a few fixed sizes so that each compiles once), its gradient, and plain Monte
    Carlo's streamed kernel (`LimitState.failures`: z drawn, rolled out without trajectories
    and reduced on the device).

    For a final_error spec g comes from metrics-only rollouts (`margins.metrics_margin`, the
    same values as the trajectory's margin); the other specs, and the gradient, keep the
    trajectories.
    """
    st = _static(problem)
    args = (problem.params, problem.x0, problem.ref)

    if problem.spec.kind == "final_error":

        def value(zz):
            return _metrics_value(st, *args, zz)

    else:

        def value(zz):  # the same compiled program as `evaluate`, its margins kept
            return _evaluate(st, *args, zz).margin.value

    def g(z):
        return _chunked(value, z, chunk).astype(np.float64)

    def failures(key, index, mc_chunk, n):
        return _failures(st, int(mc_chunk), *args, key, jnp.asarray(index, jnp.uint32), jnp.asarray(n, jnp.int32))

    def vg(z):
        v, gr = _chunked(lambda zz: _value_and_grad(st, problem.params, problem.x0, problem.ref, zz), z, grad_chunk)
        return v.astype(np.float64), gr.astype(np.float64)

    return LimitState(
        dim=problem.dim,
        g=g,
        value_and_grad=vg,
        grad_cost=GRAD_COST,
        name=f"{problem.controller} {problem.spec.text}",
        failures=failures,
    )


__all__ = [
    "GRAD_COST",
    "LimitState",
    "ChunkFailures",
    "keep_rows",
    "mc_normal",
    "linear_limit_state",
    "FailureProblem",
    "problem_from_config",
    "Evaluation",
    "evaluate",
    "rollout_limit_state",
]
