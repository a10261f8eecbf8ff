"""Tuning a controller's gains: stochastic gradients through the rollouts, random search at
the same budget, and validation of both (and of the defaults) on held-out draws.

Notation: z (P,) unconstrained variables, θ = space.to_values(z) (P,) the gains; B samples
per batch; step k of the gradient search uses samples [kB, (k+1)B) of the training study
(seed `seed`: the starts and noise keys `dubins-jax study` draws with that seed, through
`study.study_starts`), so every step sees fresh draws; validation uses samples [0, N) of
the study with `validation_seed`, which no search has seen.

Gradient search, two methods (`method`):

- "adam" (default): Adam (optax, cosine-decayed step) on the smooth objective of each
  batch, a fresh batch every step; the tuned gains are the last iterate.
- "bfgs": retrospective approximation (Chen & Schmeiser 1994; Pasupathy 2010), i.e. a
  sample-average problem solved on a fixed batch, then on a larger one.  Stage j minimises
  the smooth objective of samples [0, 2^j B) (the first stage's batch is random search's:
  both methods see the same draws), by BFGS (Nocedal & Wright, ch. 6) in the unit
  coordinates u = σ(z) of the box, each step projected onto it, with a backtracking line
  search that needs only values (B rollouts per trial; Armijo's condition on the gradient
  of the iterate).  On one batch the objective is deterministic, so curvature pairs are
  meaningful and the steps can follow a narrow curved valley, which Adam's diagonal scaling
  and the noise between fresh batches cannot; a fixed batch is also what the search
  over-fits, so a stage ends when its line search fails even along the gradient (the
  batch's resolution is reached) or when it has spent half of what was left (then the
  next, twice as large, batch can still take a step), and the next stage starts from its
  point with its curvature estimate.  Batches grow to MAX_GROWTH·B.  The tuned gains are
  the last point accepted.  The search stops when the next step (a trial and the gradient
  after it) would pass the budget, so it may leave a remainder unspent; its rollouts,
  gradients and trials alike, are counted.
  Why the box's unit coordinates: the best gains can lie near the edge of the box (the
  tracker's cost, K_y ≈ 0.2–0.25 in [0.2, 20]), where σ flattens the objective in z.

A pathwise key's component is `jax.grad` through the rollouts; a key with no pathwise
derivative (`space.KeySpec.pathwise`), or every key with `estimator="difference"`, gets a
central difference of the smooth objective in z, ±h, on the same batch (common random
numbers), which costs 2B rollouts per key and step, counted in the budget.  With
`warm_start` = n the search starts from the best of random search's first n points (nB
rollouts of its budget) instead of the config's values.
The search's batches run on one device (`batch_rollout`); the validation studies use all.
Notation of "bfgs": u = σ(z) (P,) in [1e-4, 1 − 1e-4]^P; stage batches b = B, 2B, 4B.

Why a difference estimator at all: the pathwise derivative is the derivative of each
sample's trajectory, and a tracker's trajectory jumps where its nearest-point index or
its "close" switch changes (integer decisions).  The derivative of the batch objective
then has a part the pathwise one misses (the jumps).  Measured on 1,024 paper-distribution
starts at the default mclf gains: for `cost` the pathwise gradient agrees with central
differences (∂/∂z (K_y, K_θ) = (0.34, −0.29) against (0.42, −0.37) at h = 0.2), but for the
final error's CVaR, a tail of a few dozen samples, it does not ((−0.13, −0.003) against
(−0.04, −0.05)): there the difference estimator is the one to use.  Nor does it for `cost`
in the valley of low gains where that objective's optimum lies (K_θ ≈ 2.7–4 K_y, K_y <
0.35): on the 512 samples [0, 512), along the line from (0.328, 1.181, 0.477) to (0.21,
0.5, 0.4), the batch's smooth objective falls from 8.1362 to 8.1293 at 3/4 of the way,
and the central differences' slope agrees (−0.013 … −0.005, then +0.009 past 0.7), but the
pathwise slope is positive from 1/4 of the way on (+0.007 … +0.085): a search on it stops
at (0.275, 0.99), 0.015 above the valley's best on 4,096 other draws.  The CLF has no
integer decisions and its pathwise gradient is exact (tests/test_tune.py).

Random search: n = budget // B points drawn uniformly over the same box (`Space.from_unit`),
every one scored on the same batch (samples [0, B) of the training study: the comparison
between points is paired, random search's best chance), by the exact objective with ties
broken by the smooth one.  Its best point is validated like the tuned one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..closed_loop import SimParams, noise_flag, rollout, with_gains
from ..config import Config, from_dict, group_name
from ..controllers import resolve
from ..disturbances import Features, StudyKeys, sample_keys, study_keys
from ..reference import Reference
from ..statistics import summarize
from ..study import controller_of, nominal_starts, run_samples, sim_params, study_starts
from .objectives import Estimate, Settings, estimate, exact_loss, smooth_loss
from .space import Space, config_override, with_values

FD_STEP = 0.2  # h in z of the central difference of a non-pathwise key
DEFAULT_LEARNING_RATE = 0.15
DEFAULT_BATCH = 512
METHODS = ("adam", "bfgs")
DEFAULT_METHOD = "adam"
FIRST_STEP = 0.2  # BFGS: the length of a trial step along the gradient, in the unit box
ARMIJO = 1e-4  # BFGS: sufficient decrease c₁ of the backtracking line search
MAX_HALVINGS = 6  # BFGS: trial steps of one line search (1, 1/2, …, 1/32) before H is reset
MAX_GROWTH = 4  # BFGS: its batches are B, 2B, 4B (memory: `largest_batch`)


class Problem(NamedTuple):
    """What a tuning run rolls out (arrays; built by `make_problem`).

    Attributes:
        controller: its `controllers` entry (a built-in's name or 'module:attr'); law: its
            `Controller`; cfg: the `Config`; params: the config's `SimParams`; ref: its
            `Reference`.
        n_steps: H; window; noisy (`closed_loop.noise_flag` of the config); noise_kind: as
            `rollout_batch` takes them.
        x_nom: (3,) nominal start; keys: the training study's `StudyKeys`.
        space: the `Space`; settings: the objective's `Settings`.
    """

    controller: str
    law: object
    cfg: Config
    params: SimParams
    ref: Reference
    n_steps: int
    window: int
    noisy: Features
    noise_kind: str
    x_nom: jnp.ndarray
    keys: StudyKeys
    space: Space
    settings: Settings


def make_problem(cfg, controller: str, space: Space, settings: Settings, seed: int, ref, dtype=jnp.float32) -> Problem:
    """The inputs of the search, drawn as `dubins-jax study` draws them with `seed`."""
    params = sim_params(cfg, dtype)
    # resolved here, on concrete parameters: under the search's jit they are traced
    noisy = noise_flag(params.disturbance, None)
    return Problem(
        controller,
        resolve(controller_of(cfg, controller)),
        cfg,
        params,
        ref,
        cfg.n_steps,
        cfg.tracker.window,
        noisy,
        cfg.disturbance.kind,
        nominal_starts(cfg, dtype),
        study_keys(seed),
        space,
        settings,
    )


def draw_batch(problem: Problem, first: int, size: int):
    """Starts (size, 3) and noise keys (size, 2) of samples [first, first + size) of the
    study with the problem's seed (`study.study_starts`, as `dubins-jax study` draws them)."""
    idx = np.arange(first, first + size)
    x0s = study_starts(problem.cfg, problem.keys.start, idx, problem.x_nom, problem.params)
    return x0s, sample_keys(problem.keys.noise, idx)


_AXIS = "tune_batch"


def batch_rollout(problem: Problem, params, x0s, keys):
    """`rollout` vmapped over a batch, trajectories kept: (S, H+1, 3) states, (S, H) rates.

    Not `rollout_batch`: its `shard_map` over several devices cannot be differentiated
    (JAX rejects the mesh of its gradient), and the search differentiates this.  On one
    device the two are the same program (`rollout_batch` vmaps `rollout` the same way).
    """
    ctrl, params = with_gains(problem.law, params)
    data = (
        ctrl.prepare(params.gains[ctrl.name], problem.ref, params.vehicle, params.dt)
        if ctrl.prepare is not None
        else None
    )  # once for the batch
    one = lambda x0, k: rollout(
        ctrl,
        params,
        x0,
        k,
        problem.ref,
        problem.n_steps,
        window=problem.window,
        noisy=problem.noisy,
        keep_trajectory=True,
        noise_kind=problem.noise_kind,
        batch_axis=_AXIS,
        data=data,
    )
    return jax.vmap(one, axis_name=_AXIS)(x0s, keys)


def batch_objectives(problem: Problem, values, x0s, keys):
    """(smooth, exact) objectives of gains `values` (P,) on one batch (scalars)."""
    params = with_values(problem.params, problem.space, values)
    out = batch_rollout(problem, params, x0s, keys)
    smooth = smooth_loss(problem.settings, out.states, out.controls, params, problem.n_steps)
    horizon = problem.n_steps * params.dt
    return smooth, exact_loss(problem.settings, out.metrics._asdict(), horizon)


def smooth_objective(problem: Problem, z, x0s, keys):
    """The smooth objective as a function of z (P,) on one batch: what `jax.grad` sees."""
    return batch_objectives(problem, problem.space.to_values(z), x0s, keys)


def gradient(problem: Problem, z, x0s, keys, fd_step: float = FD_STEP):
    """(smooth objective, exact objective, ∂/∂z (P,)) on one batch: pathwise where the key
    has a derivative, a central difference ±fd_step in z where it has none."""
    if any(problem.space.pathwise):
        (smooth, exact), g = jax.value_and_grad(lambda z: smooth_objective(problem, z, x0s, keys), has_aux=True)(z)
    else:  # every component is a difference: no reverse pass
        (smooth, exact), g = smooth_objective(problem, z, x0s, keys), jnp.zeros_like(z)
    for j, pathwise in enumerate(problem.space.pathwise):
        if not pathwise:
            e = jnp.zeros_like(z).at[j].set(fd_step)
            up = smooth_objective(problem, z + e, x0s, keys)[0]
            down = smooth_objective(problem, z - e, x0s, keys)[0]
            g = g.at[j].set((up - down) / (2.0 * fd_step))
    return smooth, exact, g


class GradientHistory(NamedTuple):
    """The gradient search, step by step (K steps; NumPy).

    Attributes:
        z: (K+1, P) and values: (K+1, P) the iterates (row 0 the defaults, or the warm start).
        smooth, exact: (K,) the objectives of each step's batch at the iterate before it.
        grad_norm: (K,) ‖∂/∂z‖; rollouts: (K,) cumulative rollouts after each step;
        seconds: (K,) cumulative wall time; batch: (K,) the samples of each step's batch.
    """

    z: np.ndarray
    values: np.ndarray
    smooth: np.ndarray
    exact: np.ndarray
    grad_norm: np.ndarray
    rollouts: np.ndarray
    seconds: np.ndarray
    batch: np.ndarray


def largest_batch(method: str, batch: int) -> int:
    """The most samples one step of `method` rolls out at once (B; bfgs: MAX_GROWTH·B)."""
    return batch * (MAX_GROWTH if method == "bfgs" else 1)


def rollouts_per_step(space: Space, batch: int) -> int:
    """B for the pathwise gradient plus 2B for each key without a pathwise derivative."""
    return batch * (1 + 2 * sum(not p for p in space.pathwise))


def gradient_search(
    problem: Problem,
    budget: int,
    batch: int = DEFAULT_BATCH,
    learning_rate: float = DEFAULT_LEARNING_RATE,
    warm_start: int = 0,
    seed: int = 0,
    progress: Callable | None = None,
    method: str = DEFAULT_METHOD,
) -> GradientHistory:
    """The gradient search until `budget` rollouts are spent (see module docstring).

    Args:
        problem: from `make_problem`.
        budget: total rollouts. adam: K = (budget − warm_start·B) // rollouts_per_step(space, B)
            steps, the budget spent to within a step; bfgs: gradients and line-search values
            until the next step (a trial and the gradient after it) would not fit, or until the
            line search fails on the largest batch; a remainder may be left.
        batch: B samples per step (adam: fresh ones each step; bfgs: the first stage's fixed
            batch, then 2B and 4B).
        learning_rate: Adam's initial step in z (cosine-decayed to a tenth); not used by bfgs.
        warm_start: start from the best of the first `warm_start` points of `random_search`
            (with `seed`; scored the same way, B rollouts each, counted in the budget) rather
            than from the config's values: a local method started in the right basin.
        progress: called with (step, smooth, values) after each step.
        method: "adam" or "bfgs".

    Returns:
        `GradientHistory`; the tuned gains are `values[-1]`.
    """
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: must be one of {METHODS}")
    space = problem.space
    spent = warm_start * batch
    start = space.default
    if warm_start:
        probe = random_search(problem, spent, batch, seed)
        start = tuple(probe.values[probe.best])
    z = jnp.asarray(space.to_z(start), problem.x_nom.dtype)
    run = _adam if method == "adam" else _bfgs
    zs, rows = run(problem, z, budget, spent, batch, learning_rate, progress)
    zs = np.asarray(zs, np.float64)
    values = np.asarray(jax.vmap(space.to_values)(jnp.asarray(zs, problem.x_nom.dtype)), np.float64)
    cols = np.asarray(rows, np.float64).reshape(-1, 6)
    return GradientHistory(
        zs,
        values,
        cols[:, 0],
        cols[:, 1],
        cols[:, 2],
        cols[:, 3].astype(np.int64),
        cols[:, 4],
        cols[:, 5].astype(np.int64),
    )


def _adam(problem, z, budget, spent, batch, learning_rate, progress):
    """Adam on fresh batches: (iterates, rows of (smooth, exact, ‖g‖, rollouts, seconds))."""
    space = problem.space
    per_step = rollouts_per_step(space, batch)
    n_steps = max(0, budget - spent) // per_step
    opt = optax.apply_if_finite(optax.adam(optax.cosine_decay_schedule(learning_rate, max(n_steps, 1), alpha=0.1)), 5)
    state = opt.init(z)

    @jax.jit
    def step(z, state, x0s, keys):
        smooth, exact, g = gradient(problem, z, x0s, keys)
        updates, state = opt.update(g, state, z)
        return optax.apply_updates(z, updates), state, smooth, exact, jnp.linalg.norm(g)

    zs, rows, t0 = [np.asarray(z)], [], time.perf_counter()
    for k in range(n_steps):
        z, state, smooth, exact, gn = step(z, state, *draw_batch(problem, k * batch, batch))
        rows.append(
            (float(smooth), float(exact), float(gn), spent + (k + 1) * per_step, time.perf_counter() - t0, batch)
        )
        zs.append(np.asarray(z))
        if progress:
            progress(k, float(smooth), np.asarray(space.to_values(z)))
    return zs, rows


def _bfgs(problem, z, budget, spent, batch, learning_rate, progress):
    """Retrospective approximation: BFGS on samples [0, b) of the training study, b = B, 2B,
    4B, …, each stage started where the last one stopped (module docstring).  Returns
    (iterates z, rows of (smooth, exact, ‖g‖, rollouts, seconds, batch)); step k is the
    gradient at iterate k and the line search from it, iterate k + 1 the point it accepted
    (iterate k if none)."""
    del learning_rate  # the step comes from the line search and the curvature pairs
    space = problem.space
    grad_fn = jax.jit(lambda z, x0s, keys: gradient(problem, z, x0s, keys))
    value_fn = jax.jit(lambda z, x0s, keys: smooth_objective(problem, z, x0s, keys)[0])
    step_cost = lambda b: 2 * rollouts_per_step(space, b) + b  # a gradient, a trial, the next gradient
    u = np.clip(1.0 / (1.0 + np.exp(-np.asarray(z, np.float64))), _U_MIN, 1.0 - _U_MIN)
    zs, rows, t0 = [_logit(u)], [], time.perf_counter()
    h, size = None, batch  # the inverse Hessian in u, carried from stage to stage: one function
    while True:
        left, grows = budget - spent, 2 * size <= MAX_GROWTH * batch
        # half of what is left, unless the next stage could not then take a step: then all of it
        last_stage = not grows or left // 2 < step_cost(2 * size)
        cap = budget if last_stage else spent + max(left // 2, step_cost(size))
        u, h, spent = _bfgs_stage(problem, grad_fn, value_fn, u, h, spent, cap, size, zs, rows, t0, progress)
        size *= 2
        if not grows or budget - spent < step_cost(size):
            return zs, rows


_U_MIN = 1e-4  # σ(z) is kept in [_U_MIN, 1 − _U_MIN]: z within ±9.2 of the middle of the box


def _logit(u):
    return np.log(u / (1.0 - u))


def _bfgs_stage(problem, grad_fn, value_fn, u, h, spent, cap, size, zs, rows, t0, progress):
    """One stage of `_bfgs`: BFGS in the unit coordinates u = σ(z) of the box, the steps
    projected onto it, on samples [0, size), until its line search fails from the gradient's
    own direction or the next step would pass `cap` rollouts.  Appends to zs and rows;
    returns (u, h, spent)."""
    space, dtype = problem.space, problem.x_nom.dtype
    x0s, keys = draw_batch(problem, 0, size)
    per_grad = rollouts_per_step(space, size)
    eye = np.eye(len(space.keys))
    last = None  # (u, g) of the previous step on this batch: a curvature pair needs one batch
    if spent + per_grad > cap:
        return u, h, spent
    while True:
        smooth, exact, gz = grad_fn(jnp.asarray(_logit(u), dtype), x0s, keys)
        s, g = float(smooth), np.asarray(gz, np.float64) / (u * (1.0 - u))  # ∂/∂u = ∂/∂z / σ'(z)
        spent += per_grad
        if last is not None:
            sv, yv = u - last[0], g - last[1]
            sy = float(sv @ yv)
            if sy > 1e-10 * np.linalg.norm(sv) * np.linalg.norm(yv):  # a usable curvature pair
                if h is None:  # the first pair sets the scale (Nocedal & Wright, eq. 6.20)
                    h = sy / float(yv @ yv) * eye
                r = 1.0 / sy
                h = (eye - r * np.outer(sv, yv)) @ h @ (eye - r * np.outer(yv, sv)) + r * np.outer(sv, sv)
        moved = None
        if np.isfinite(s) and np.all(np.isfinite(g)) and np.linalg.norm(g) > 0:
            for reset in (False, True):  # the quasi-Newton step, then (if it fails) the gradient's
                if reset or h is None or float(g @ h @ g) <= 0:
                    if reset and h is None:
                        break  # the gradient's direction failed too: this batch's resolution
                    h = None
                d = -(h @ g if h is not None else FIRST_STEP * g / np.linalg.norm(g))
                moved, used = _line_search(value_fn, u, s, g, d, x0s, keys, dtype, size, cap - spent - per_grad)
                spent += used
                if moved is not None or spent + size + per_grad > cap:
                    break
        rows.append((s, float(exact), float(np.linalg.norm(gz)), spent, time.perf_counter() - t0, size))
        if progress:
            progress(len(rows) - 1, s, np.asarray(space.to_values(jnp.asarray(_logit(u), dtype))))
        if moved is None:
            zs.append(_logit(u))
            return u, h, spent
        last, u = (u, g), moved
        zs.append(_logit(u))


def _line_search(value_fn, u, s, g, d, x0s, keys, dtype, size, room):
    """Projected backtracking from u along d: (the first of P(u + a·d), a = 1, 1/2, …, with
    Armijo's sufficient decrease s(u') ≤ s(u) + c₁ g·(u' − u), or None; rollouts spent),
    each trial `size` rollouts, never more than `room`."""
    a, used = 1.0, 0
    for _ in range(MAX_HALVINGS):
        if used + size > room:
            break
        trial = np.clip(u + a * d, _U_MIN, 1.0 - _U_MIN)
        st = float(value_fn(jnp.asarray(_logit(trial), dtype), x0s, keys))
        used += size
        if np.isfinite(st) and st <= s + ARMIJO * float(g @ (trial - u)):
            return trial, used
        a *= 0.5
    return None, used


class RandomHistory(NamedTuple):
    """Random search, point by point (n points; NumPy).

    Attributes:
        values: (n, P) the points; smooth, exact: (n,) their objectives on the common batch;
        best_so_far: (n,) the best exact objective among the first i + 1 points;
        rollouts: (n,) cumulative rollouts; seconds: (n,) cumulative wall time;
        best: index of the best point (exact objective, ties broken by the smooth one).
    """

    values: np.ndarray
    smooth: np.ndarray
    exact: np.ndarray
    best_so_far: np.ndarray
    rollouts: np.ndarray
    seconds: np.ndarray
    best: int


def random_search(
    problem: Problem, budget: int, batch: int = DEFAULT_BATCH, seed: int = 0, progress: Callable | None = None
) -> RandomHistory:
    """budget // batch uniform points of the box, scored on one common batch."""
    space = problem.space
    n = max(1, budget // batch)
    dtype = problem.x_nom.dtype
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 0x7475)  # "tu": random search's own key
    points = space.from_unit(jax.random.uniform(key, (n, len(space.keys)), dtype, 1e-6, 1 - 1e-6))
    x0s, keys = draw_batch(problem, 0, batch)
    score = jax.jit(lambda v: batch_objectives(problem, v, x0s, keys))
    rows, t0 = [], time.perf_counter()
    for i in range(n):
        smooth, exact = score(points[i])
        rows.append((float(smooth), float(exact), time.perf_counter() - t0))
        if progress:
            progress(i, float(exact), np.asarray(points[i]))
    cols = np.asarray(rows, np.float64)
    smooth, exact = cols[:, 0], cols[:, 1]
    best = int(np.lexsort((smooth, exact))[0])
    return RandomHistory(
        np.asarray(points, np.float64),
        smooth,
        exact,
        np.minimum.accumulate(exact),
        (np.arange(n) + 1) * batch,
        cols[:, 2],
        best,
    )


class Validation(NamedTuple):
    """One set of gains run as a full study on the held-out draws.

    Attributes:
        values: (P,) the gains; estimate: the `Estimate` of the objective;
        metrics: metric name → (N,) per-sample results; summary: `statistics.summarize`.
    """

    values: tuple
    estimate: Estimate
    metrics: dict
    summary: dict


def validate(
    cfg,
    controller: str,
    space: Space,
    settings: Settings,
    candidates: dict,
    validation_seed: int,
    n_samples: int,
    ref,
    chunk: int | None = None,
) -> dict:
    """Run `dubins-jax study` (seed `validation_seed`, N samples) at each set of gains.

    Args:
        candidates: name → (P,) gains (e.g. default, tuned, random_search).

    Returns:
        name → `Validation`, all on the same held-out draws.
    """
    horizon = cfg.n_steps * cfg.dt
    out = {}
    for name, values in candidates.items():
        c = from_dict(config_override(space, values), base=cfg)  # validated: a value out of range stops here
        res = run_samples(
            c, ref, study_keys(validation_seed), controllers=(controller,), n_samples=n_samples, chunk=chunk
        )
        res = res[group_name(controller)]
        out[name] = Validation(
            tuple(float(v) for v in values),
            estimate(settings, res.metrics, horizon),
            res.metrics,
            summarize(res.metrics),
        )
    return out
