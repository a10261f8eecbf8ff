"""Closed-loop rollouts: one `lax.scan` over time, `vmap` over samples, `jit` outside.

Notation: H = n_steps steps of length dt; state s_i (3,); batch of S samples.
A reference (see `reference`) of M ≥ H + k + 2 points is needed by `open_loop` and
the trackers; the loiter CLF ignores it (pass any `Reference`, e.g. `dummy_reference`).

Static settings (hashable Python values): controller name, n_steps, window,
noisy (whether per-step noise is drawn), noise_kind, keep_trajectory.  Everything numeric lives
in the `SimParams` pytree, so sweeping a gain or a radius does not recompile.

How the batched rollout is laid out for speed (none of it changes a result; see
`dubins-jax bench` and the docs' Benchmarks page):
  * the scan carries x, y and θ as three scalars, so that vmapped they are three
    contiguous (S,) arrays rather than one (S, 3) array read with stride 3;
  * the batch is cut into tiles of `tile` samples (`lax.map`), the device's
    (`devices.rollout_settings`: 16,384 on a CPU, 4,096 for a tracker; a whole shard on a GPU);
  * the top-level programs are compiled with `COMPILER_OPTIONS` (512-bit vectors on a CPU
    that has them);
  * the band test of s_i is made at the start of step i, from the carried state, so that
    it does not recompute the step that wrote it (`metrics.band_update`);
  * a controller without a reference, or one that opts in (`Controller.carry_command`), has
    step i + 1's command computed at the end of step i and carried (`closed_loop_step`'s
    `pipelined` form), so that the fusions of the state and the metrics read it instead of
    each recomputing the controller;
  * with several devices (one per core: XLA host devices on a CPU) each device runs
    the tiles of its own shard (`shard_map`), with no communication during the loop;
  * `unroll` steps are fused into one loop iteration, amortising the loop's overhead.
"""

from __future__ import annotations

import functools
import inspect
from types import MappingProxyType
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.core import concrete_or_error as _concrete_or_error
from jax.sharding import Mesh, PartitionSpec

from .controllers import BUILTINS, Controller, Observation, checked_act, identity, no_lag, resolve, time_lag
from .devices import SETTINGS, platform, rollout_settings
from .disturbances import Disturbance, Features, features, sample_draws, split_draws, step_draws
from .dynamics import Vehicle, clip_rate, step
from .frames import Orbit
from .metrics import Metrics, band_update, metrics_finalize, metrics_init, metrics_unseen, metrics_update, step_update
from .reference import DEFAULT_WINDOW, Reference, time_index

DEFAULT_GAINS = {name: c.gains for name, c in BUILTINS.items()}  # SimParams().gains


class SimParams(NamedTuple):
    """Every numeric parameter of a rollout.

    Attributes:
        vehicle: the nominal `Vehicle`; orbit: the `Orbit` to join.
        disturbance: the `Disturbance` parameters.
        dt: the step (s); delta: the capture tolerance δ of the metrics.
        gains: controller name → its gains pytree, for built-ins and user controllers alike
            (`Controller.name` is the key; every built-in's defaults unless replaced).  A
            controller that has no entry runs with its own default gains (`Controller.gains`).
            Replace the mapping, never change it in place: the default is shared.
    """

    vehicle: Vehicle = Vehicle()
    orbit: Orbit = Orbit()
    disturbance: Disturbance = Disturbance()
    dt: float = 0.05
    delta: float = 0.5
    gains: dict = DEFAULT_GAINS


class Rollout(NamedTuple):
    """Result of one rollout.

    Attributes:
        metrics: `Metrics` (scalars; (S,) when batched).
        states: (H+1, 3) states, or None unless keep_trajectory.
        controls: (H,) applied rates, or None unless keep_trajectory.
    """

    metrics: Metrics
    states: jnp.ndarray | None
    controls: jnp.ndarray | None


_PIPELINE = True  # see `rollout`; False only to compare the two forms (tests, benchmarks)


def dummy_reference(n_points: int = 2, dtype=jnp.float32) -> Reference:
    """A placeholder reference for controllers that use none (the CLF)."""
    return Reference(states=jnp.zeros((n_points, 3), dtype), controls=jnp.zeros((n_points,), dtype))


def _cast_leaf(path, x, dtype):
    if path and getattr(path[-1], "name", None) == "lookahead":
        return jnp.asarray(x, jnp.int32)
    return jnp.asarray(x, dtype)


def as_params(params: SimParams, dtype=jnp.float32) -> SimParams:
    """Cast every leaf of `params` to an array of `dtype` (a tracker's lookahead stays int32)."""
    return jax.tree_util.tree_map_with_path(lambda path, x: _cast_leaf(path, x, dtype), params)


def with_gains(controller, params: SimParams):
    """(controller, params): the `Controller` of `controller` (a built-in's name or a
    `Controller`, see `controllers.resolve`) named by its identity, and `params` whose
    `gains` hold an entry under that name: the one there already (from a config, or a sweep
    over a gain), else the controller's own default gains, cast to the vehicle's dtype."""
    ctrl = resolve(controller)
    name = identity(ctrl, params.gains)
    if name not in params.gains:
        dtype = next((jnp.result_type(x) for x in jax.tree_util.tree_leaves(params.vehicle)), jnp.float32)
        own = jax.tree_util.tree_map_with_path(lambda path, x: _cast_leaf(path, x, dtype), ctrl.gains)
        params = params._replace(gains={**params.gains, name: own})
    return ctrl._replace(name=name), params


def _static(controller: Controller):
    """What a jitted rollout keys its cache on: the controller without its gains (they travel
    in `params.gains`), so equal functions find one compiled program."""
    return controller._replace(gains=())


DEFAULT_TILE = None  # samples per device per tile of `rollout_batch`: None, the device's (`devices.SETTINGS`)
DEFAULT_UNROLL = 1


def rollout(
    controller,
    params: SimParams,
    x0,
    key,
    ref: Reference,
    n_steps: int,
    *,
    window: int = DEFAULT_WINDOW,
    noisy=None,
    keep_trajectory: bool = False,
    noise_kind: str = "gaussian",
    unroll: int = DEFAULT_UNROLL,
    batch_axis=None,
    data=None,
    z_sample=None,
    z_steps=None,
) -> Rollout:
    """Simulate one closed loop for `n_steps` steps and return its metrics.

    Args:
        controller: a built-in's name in `BUILTINS` ("clf", "open_loop", "mclf", "mclf_paper",
            "tvlqr", "vector_field", "pure_pursuit", "kanayama_v") or a `Controller` (see
            `controllers.contract`); its gains are `params.gains[name]` (see `with_gains`).
        params: `SimParams` (numeric leaves).
        x0: (3,) start state (already disturbed).
        key: this sample's noise key (used only when some disturbance draws per step or
            per sample and no z is given).
        ref: `Reference` with M points.
        n_steps: H (static).
        window: nearest-point search half-width (static).
        noisy: which disturbances run (static): a `Features`, or a bool for the control and
            process noise with the rest following `params.disturbance`.  Left out (None),
            all of it follows `params.disturbance`, which needs concrete parameters; False
            while control_sigma or process_sigma is not 0 is refused (`ValueError`) rather
            than dropping the noise.  Under an outer jit or vmap, pass a `Features`.
        keep_trajectory: also return states (H+1, 3) and controls (H,) (static).
        noise_kind: "gaussian" or "uniform" per-step noise (static).
        unroll: steps per loop iteration (static; speed only).
        batch_axis: the vmap axis name when batched (lets controllers skip work that
            no sample of the batch needs; see `reference.lookahead_target`).
        data: the controller's `prepare(params, ref)`, if the caller computed it already
            (`rollout_batch` does, once for the whole batch); else computed here.
        z_sample, z_steps: the per-sample (n_sample,) and per-step (H, n_step) standardised
            draws, instead of drawing them from `key` (see `latent`; shapes from `Features`).

    Returns:
        `Rollout`.
    """
    ctrl, params = with_gains(controller, params)
    feats = noise_flag(params.disturbance, noisy)
    # Step i + 1's command computed at the end of step i, from the state just written, and
    # carried (`Controller.carry_command`; by default for a controller without a reference):
    # the state's fusions then read the command instead of each recomputing the controller.
    carry = (not ctrl.uses_reference) if ctrl.carry_command is None else ctrl.carry_command
    pipelined = _PIPELINE and carry and not feats.measurement
    parts = closed_loop_step(
        ctrl,
        params,
        ref,
        key,
        n_steps,
        window=window,
        noisy=feats,
        noise_kind=noise_kind,
        batch_axis=batch_axis,
        data=data,
        z_sample=z_sample,
        band_first=True,
        pipelined=pipelined,
    )
    first, body = parts if pipelined else ((lambda carry: carry), parts)

    def scan_body(carry, xs):
        carry, out = body(carry, xs)
        return carry, (out if keep_trajectory else None)

    xyt, c, _, a = initial_carry(ctrl, params, x0, feats, key=key, z_sample=z_sample)
    init = first((xyt, c, metrics_unseen(x0), a))  # s_0 is accounted for by step 0 (band_first)
    idx = jnp.arange(n_steps, dtype=jnp.int32)
    xs = idx if z_steps is None else (idx, z_steps)
    (xyt, _, m, *_), traj = jax.lax.scan(scan_body, init, xs, unroll=max(1, min(unroll, n_steps)))
    s_final = jnp.stack(xyt)
    m = band_update(m, n_steps, s_final, params.orbit, params.delta)
    metrics = metrics_finalize(m, s_final, params.orbit, params.delta, params.dt, n_steps)
    if keep_trajectory:
        return Rollout(metrics, jnp.concatenate([x0[None], traj[0]], axis=0), traj[1])
    return Rollout(metrics, None, None)


class ActuatorCarry(NamedTuple):
    """The disturbance model's own state between steps (fields () when switched off)."""

    delayed: Any  # (d,) the last d commands, oldest first
    lagged: Any  # the actuator lag's output u_l
    gust: Any  # (2,) the gust velocity g_i


def _sample_draws(feats: Features, key, z_sample, dtype):
    if not feats.n_sample:
        return None
    return sample_draws(key, feats, dtype) if z_sample is None else z_sample


def initial_carry(controller: Controller, params: SimParams, x0, feats: Features, *, key=None, z_sample=None):
    """The carry before step 0: ((x, y, θ), controller carry, `MetricsCarry`, `ActuatorCarry`)."""
    dtype = x0.dtype
    dist = params.disturbance
    act: tuple = ()
    if feats.delay or feats.lag or feats.gusts:
        zs = _sample_draws(feats, key, z_sample, dtype)
        gust = ()
        if feats.gusts:
            j = 2 * feats.mismatch + 2 * feats.wind
            gust = jnp.asarray(dist.gust_sigma, dtype) * zs[j : j + 2]
        act = ActuatorCarry(
            delayed=jnp.zeros((feats.delay,), dtype) if feats.delay else (),
            lagged=jnp.zeros((), dtype) if feats.lag else (),
            gust=gust,
        )
    return ((x0[0], x0[1], x0[2]), controller.init(), metrics_init(x0, params.orbit, params.delta), act)


def closed_loop_step(
    controller,
    params: SimParams,
    ref: Reference,
    key,
    n_steps: int,
    *,
    window: int = DEFAULT_WINDOW,
    noisy=False,
    noise_kind: str = "gaussian",
    batch_axis=None,
    data=None,
    z_sample=None,
    band_first: bool = False,
    pipelined: bool = False,
):
    """The rollout's loop body: step i of one closed loop, as a function of the carry; with
    `pipelined`, (first, body) of the pipelined form.

    The order within a step is the disturbance model's (see `disturbances`): measure,
    command, control noise, delay, lag, clip to the true limit, exact arc at the true
    speed, then wind, gusts and process noise.

    Returns:
        body(carry, i) -> (carry, (s_{i+1}, u_i)), with carry = `initial_carry`'s; with
        explicit draws body(carry, (i, z_i)), z_i (n_step,).  `rollout` scans it; `bench`
        also applies it elementwise, without a scan, to measure the ceiling of the same
        arithmetic.  With `band_first` (static), step i accounts for s_i's place in the band
        (`metrics.band_update`) at its start, from the carried state, and not for s_{i+1}'s:
        the carry's metrics then start from `metrics.metrics_unseen` and the caller accounts
        for s_H after the last step, as `rollout` does.  The metrics are bitwise the same; the
        band test reads the state the previous step wrote instead of recomputing the step.

        With `pipelined` (static; no measurement noise, band_first implied): first(carry)
        adds step 0's command to `initial_carry`'s carry, and body computes step i from the
        carried command (its lag metric from the carried state), then step i + 1's command
        from the state it wrote (after the last step one command is computed that nothing
        uses).  The same operations on the same values as the plain body, with the controller
        computed once per step instead of once in every fusion that needs the command: bitwise
        the same results for the CLF and `kanayama_v` under every disturbance in float32 and
        float64 and for the vector field in float32 (tested); the vector field in float64
        differs in its last bits (up to 7e-15 in final_error), as XLA compiles the new fusions.
    """
    ctrl, params = with_gains(controller, params)
    gains = params.gains[ctrl.name]
    feats = noisy if isinstance(noisy, Features) else Features(step_noise=bool(noisy))
    vehicle, orbit, dist, dt = params.vehicle, params.orbit, params.disturbance, params.dt
    if data is None and ctrl.prepare is not None:
        data = ctrl.prepare(gains, ref, vehicle, dt)
    lag_of = (
        ctrl.lag
        if ctrl.lag is not None
        else ((lambda g, obs, c: time_lag(obs)) if ctrl.uses_reference else (lambda g, obs, c: no_lag(obs)))
    )
    true_vehicle, scale = vehicle, None
    wind = jnp.asarray(dist.drift) + jnp.asarray(dist.wind_mean)  # + 0 leaves the drift bitwise as is
    if feats.n_sample or feats.mismatch or feats.wind:
        zs = _sample_draws(feats, key, z_sample, jnp.asarray(vehicle.speed).dtype)
        if feats.mismatch:
            scale = 1 + dist.speed_bias + dist.speed_sigma * zs[0]
            true_vehicle = vehicle._replace(
                speed=vehicle.speed * scale,
                turn_radius=vehicle.turn_radius * (1 + dist.turn_radius_bias + dist.turn_radius_sigma * zs[1]),
            )
        if feats.wind:
            j = 2 * feats.mismatch
            wind = wind + jnp.asarray(dist.wind_sigma) * zs[j : j + 2]  # the mean is in `wind` already
    band_first = band_first or pipelined  # the pipelined body accounts for s_i at its start
    must_clip = (not ctrl.clipped) or feats.step_noise or feats.mismatch or feats.delay or feats.lag
    limit = true_vehicle.u_max  # once, outside the loop (at a commanded speed: per step)

    def command(s, c, i, z):
        """The controller's part of step i: (u_cmd, its carry after)."""
        seen = s
        if feats.measurement:
            extra = z[4:] if feats.step_noise else z
            seen = s + jnp.asarray(dist.measurement_sigma, s.dtype) * extra[:3]
        obs = observe(ctrl, params, seen, ref, i, window, batch_axis, data)
        return checked_act(ctrl, gains, obs, c)  # the contract, checked as it is traced

    def lag_at(s, i, c):
        """The lag metric of step i: of the true state s_i, with the carry after step i's act."""
        return lag_of(gains, observe(ctrl, params, s, ref, i, window, batch_axis, data), c)

    def advance(s, m, a, u_cmd, lag, i, z):
        """The rest of step i from the command: (the state after as three scalars, m, a, (s_{i+1}, u_i))."""
        extra = z[4:] if feats.step_noise else z
        u, speed = (
            (jnp.asarray(u_cmd[0], s.dtype), jnp.asarray(u_cmd[1], s.dtype))
            if ctrl.commands_speed
            else (jnp.asarray(u_cmd, s.dtype), None)
        )
        if feats.step_noise:
            u = u + dist.control_sigma * z[0]
            ds = jnp.asarray(dist.process_sigma) * jnp.sqrt(dt) * z[1:4]
        else:
            ds = jnp.zeros((3,), s.dtype)
        if feats.delay:
            u, delayed = a.delayed[0], jnp.concatenate([a.delayed[1:], u[None]])
            a = a._replace(delayed=delayed)
        if feats.lag:
            u = a.lagged + (1 - jnp.exp(-dt / jnp.maximum(dist.actuator_tau, 1e-30))) * (u - a.lagged)
            a = a._replace(lagged=u)
        if scale is not None and speed is not None:
            speed = speed * scale
        if must_clip:
            u = clip_rate(u, true_vehicle, speed, limit if speed is None else None)
        s1 = step(s, u, true_vehicle, dt, speed)
        w0, w1 = wind[0], wind[1]
        if feats.gusts:
            w0, w1 = w0 + a.gust[0], w1 + a.gust[1]
            e = jnp.exp(-dt / dist.gust_tau)
            g = a.gust * e + jnp.asarray(dist.gust_sigma) * jnp.sqrt(1 - e * e) * extra[-2:]
            a = a._replace(gust=g)
        # Component by component: adding a (3,) vector would make XLA materialise the state
        # as an (S, 3) array every step (5x slower on a CPU).
        xyt = (s1[0] + (w0 * dt + ds[0]), s1[1] + (w1 * dt + ds[1]), s1[2] + ds[2])
        s1 = jnp.stack(xyt)
        if band_first:
            m = step_update(m, i, u, lag, dt, n_steps)
        else:
            m = metrics_update(m, i, s1, u, lag, orbit, params.delta, dt, n_steps)
        return xyt, m, a, (s1, u)

    def draws(i, z, dtype):
        return step_draws(key, i, feats, noise_kind, dtype) if feats.n_step and z is None else z

    def body(carry, xs):
        i, z = xs if isinstance(xs, tuple) else (xs, None)
        xyt, c, m, a = carry
        s = jnp.stack(xyt)
        if band_first:
            m = band_update(m, i, s, orbit, params.delta)
        z = draws(i, z, s.dtype)
        u_cmd, c = command(s, c, i, z)
        xyt, m, a, out = advance(s, m, a, u_cmd, lag_at(s, i, c), i, z)
        return (xyt, c, m, a), out

    if not pipelined:
        return body

    def first(carry):
        """The carry of the pipelined body: step 0's command computed before the loop."""
        xyt, c, m, a = carry
        u_cmd, c = command(jnp.stack(xyt), c, jnp.asarray(0, jnp.int32), None)
        return (xyt, c, m, a, u_cmd)

    def pipelined_body(carry, xs):
        # step i's command was computed at the end of step i - 1, from the state it wrote: the
        # state's fusions read the command instead of recomputing the controller (on a CPU,
        # XLA recomputes a step's elementwise work in every fusion that needs it)
        i, z = xs if isinstance(xs, tuple) else (xs, None)
        xyt, c, m, a, u_cmd = carry
        s = jnp.stack(xyt)
        m = band_update(m, i, s, orbit, params.delta)
        z = draws(i, z, s.dtype)
        xyt, m, a, out = advance(s, m, a, u_cmd, lag_at(s, i, c), i, z)
        u_cmd, c = command(jnp.stack(xyt), c, i + 1, None)
        return (xyt, c, m, a, u_cmd), out

    return first, pipelined_body


def observe(
    controller: Controller,
    params: SimParams,
    state,
    ref: Reference,
    i,
    window: int = DEFAULT_WINDOW,
    batch_axis=None,
    data=None,
) -> Observation:
    """The `Observation` of step i (the plan's fields zero and `ref` None for a controller
    without a reference: nothing it could read by mistake)."""
    dtype = state.dtype
    if controller.uses_reference:
        k = time_index(ref, i)
        ref_state, ref_u, seen_ref = ref.states[k], ref.controls[k], ref
    else:
        ref_state, ref_u, seen_ref = jnp.zeros((3,), dtype), jnp.zeros((), dtype), None
    return Observation(
        state=state,
        t=i * params.dt,
        i=i,
        vehicle=params.vehicle,
        orbit=params.orbit,
        ref_state=ref_state,
        ref_u=ref_u,
        dt=params.dt,
        ref=seen_ref,
        window=window,
        batch_axis=batch_axis,
        data=data,
    )


_STATIC = ("controller", "n_steps", "window", "noisy", "keep_trajectory", "noise_kind", "unroll")


def noise_flag(dist: Disturbance, noisy=None) -> Features:
    """The static `Features` of a rollout (its `noisy` argument): derived from `dist` when
    None; a bool sets the control/process switch (checked against `dist`: a False that would
    silently drop per-step noise is a `ValueError`) with the rest derived; a `Features` is
    used as given.

    With traced parameters (under jit or vmap) nothing can be derived: pass a `Features`
    (a bool then switches the control/process noise only, every other disturbance off).
    """
    if isinstance(noisy, Features):
        return noisy
    try:  # concrete values pass through grad's tracers, not through jit's or vmap's
        concrete = jax.tree_util.tree_map(lambda v: np.asarray(_concrete_or_error(None, v)), dist)
    except jax.errors.ConcretizationTypeError:
        if noisy is None:
            raise ValueError(
                "noisy: cannot follow traced disturbance parameters (under jit or vmap); "
                "pass noisy=disturbances.Features(...) (or True/False for the control and "
                "process noise alone)"
            ) from None
        return Features(step_noise=bool(noisy))
    feats = features(concrete)
    if noisy is None:
        return feats
    if feats.step_noise and not noisy:
        raise ValueError(
            f"noisy = False, but params.disturbance has per-step noise (control_sigma = "
            f"{float(dist.control_sigma):g}, process_sigma = "
            f"{tuple(float(v) for v in dist.process_sigma)}), which would be dropped: "
            "pass noisy=True, or leave noisy out to follow the parameters"
        )
    return feats._replace(step_noise=bool(noisy))


SMALL_BATCH = 128  # a batch of fewer starts is padded to this many (see `padded_rows`)
_SMALL_BATCH_STEPS = 2**22  # ... while that costs at most this many extra sample-steps


def padded_rows(s: int, n_steps, keep_trajectory: bool = False) -> int:
    """The rows `rollout_batch` runs a batch of s starts with: fewer than `SMALL_BATCH` are
    padded to `SMALL_BATCH` (copies of the first start, cut off again), so that every small
    batch of one rollout shares one compiled program, at a cost of at most 2^22 sample-steps
    (~30 ms); more, longer horizons, or kept trajectories (whose memory grows with the rows),
    run as they are.  Results do not depend on it."""
    if (
        not keep_trajectory
        and isinstance(n_steps, (int, np.integer))
        and 1 <= s < SMALL_BATCH
        and SMALL_BATCH * n_steps <= _SMALL_BATCH_STEPS
    ):
        return SMALL_BATCH
    return s


def _batch_size(arguments):
    """S when x0s and keys (or z) are 2-D batches of S ≥ 1 rows, else None (no padding: the
    jitted function's `check_batch_inputs` then reports the shapes as given)."""
    rows = {
        np.shape(arguments[n])[0] if np.ndim(arguments[n]) == 2 else -1
        for n in ("x0s", "keys", "z")
        if arguments.get(n) is not None
    }
    return rows.pop() if len(rows) == 1 and min(rows) >= 1 else None


def _pad_batch(a, pad: int):
    """A small batch (fewer than `SMALL_BATCH` rows) padded on the host, where copying rows
    needs no eager device program per shape (about 30 ms each to compile); a traced array
    (under an outer jit), a weakly typed one, an array of typed keys or one spread over other
    processes' devices (`jax.distributed`) is padded by jnp."""
    if (
        isinstance(a, jax.Array)
        and not isinstance(a, jax.core.Tracer)
        and a.is_fully_addressable
        and not getattr(a, "weak_type", False)
        and not jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key)
    ):
        a = np.asarray(a)
    if isinstance(a, np.ndarray):
        return np.concatenate([a, np.broadcast_to(a[:1], (pad,) + a.shape[1:])])
    return _pad_rows(a, pad)


# XLA's options for the rollouts' programs (`devices.SETTINGS`): the CPU's, fixed when this module is
# imported (before JAX picks its devices); they are options of XLA's CPU code generator, which the
# other backends' compilers do not read.  An outer `jax.jit` around a rollout may pass them too.
COMPILER_OPTIONS = MappingProxyType(dict(SETTINGS["cpu"].compiler_options))


def _tracing() -> bool:
    """Whether JAX is tracing (an outer jit, vmap or grad), where a jit with compiler options
    is refused: only a top-level jit may carry them."""
    try:
        from jax._src.core import trace_state_clean  # JAX has no public name for it
    except ImportError:  # pragma: no cover - then the options are left out
        return True
    return not trace_state_clean()


# XLA's CPU code generator in jaxlib 0.10 miscompiles `atan` (`jnp.arctan`, and `jnp.arctan2(a, 1)`,
# which it simplifies to it) for 512-bit vectors: wrong beyond the first vector of an array (errors
# of 2.9 rad).  Of 25 elementwise functions checked, only it differs at all.  So the options are
# used for a program with no atan or atan2 in it, unless XLA passes `_atan_ok`'s check.
_ATAN = frozenset({"atan", "atan2"})
_OPTIONS_OK: dict = {}  # a call's static arguments and argument types → whether it may carry them


@functools.cache
def _atan_ok() -> bool:
    """Whether XLA computes atan alike with and without `COMPILER_OPTIONS` (on 4,096 elements)."""
    x = np.linspace(-5.0, 5.0, 4096, dtype=np.float32)
    with_options = jax.jit(jnp.arctan, compiler_options=dict(COMPILER_OPTIONS))(x)
    return bool(np.array_equal(np.asarray(with_options), np.asarray(jax.jit(jnp.arctan)(x))))


def _primitives(jaxpr) -> set:
    """The names of the primitives of a jaxpr and of every jaxpr inside it (scan, cond, ...)."""
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for v in eqn.params.values():
            for sub in v if isinstance(v, tuple | list) else (v,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    names |= _primitives(inner)
    return names


def _options_ok(fn, bound, static_argnames) -> bool:
    """Whether the call `bound` of `fn` may be compiled with `COMPILER_OPTIONS` (see `_ATAN`):
    decided once per static arguments and argument types, from the call's jaxpr."""
    if _atan_ok():
        return True
    static = {k: v for k, v in bound.arguments.items() if k in static_argnames}
    dynamic = {k: v for k, v in bound.arguments.items() if k not in static_argnames}
    leaves, tree = jax.tree_util.tree_flatten(dynamic)
    key = (tuple(sorted(static.items())), tree, tuple((np.shape(x), jnp.result_type(x)) for x in leaves))
    if key not in _OPTIONS_OK:
        jaxpr = jax.make_jaxpr(lambda d: fn(**static, **d))(dynamic)
        _OPTIONS_OK[key] = not (_primitives(jaxpr.jaxpr) & _ATAN)
    return _OPTIONS_OK[key]


def _follow_noise(fn, static_argnames, pad_small: bool = False):
    """`fn` (a rollout) jitted, with its static `noisy` resolved by `noise_flag` and a
    user's `Controller` by `_with_gains`, at the Python boundary, before the cache lookup;
    `lower` and `_cache_size` as on the jitted function.  With `pad_small` (a batch rollout), a
    small batch runs padded to `padded_rows` and is cut back to its own rows.  Called at the top
    level it is compiled with `COMPILER_OPTIONS`; under an outer trace, without them (the outer
    program's options are then the ones that count)."""
    top = jax.jit(fn, static_argnames=static_argnames, compiler_options=dict(COMPILER_OPTIONS))
    nested = jax.jit(fn, static_argnames=static_argnames)
    sig = inspect.signature(fn)

    def resolve(args, kwargs, defaults=True):
        bound = sig.bind(*args, **kwargs)
        if defaults:  # every argument passed, so that a call that spells a default out and one
            bound.apply_defaults()  # that leaves it out find one program (jit keys on them as passed)
        controller = bound.arguments["controller"]
        ctrl, params = with_gains(controller, bound.arguments["params"])
        bound.arguments["controller"] = controller if isinstance(controller, str) else _static(ctrl)
        bound.arguments["params"] = params
        bound.arguments["noisy"] = noise_flag(params.disturbance, bound.arguments.get("noisy"))
        return bound

    @functools.wraps(fn)
    def call(*args, **kwargs):
        bound = resolve(args, kwargs)
        jitted = nested if _tracing() or not _options_ok(fn, bound, static_argnames) else top
        s = _batch_size(bound.arguments) if pad_small else None
        if s is None:
            return jitted(*bound.args, **bound.kwargs)
        rows = padded_rows(s, bound.arguments["n_steps"], bool(bound.arguments.get("keep_trajectory")))
        if rows == s:
            return jitted(*bound.args, **bound.kwargs)
        # checked as the caller gave them, so that an error quotes the caller's S, not the padded one
        a = bound.arguments
        check_batch_inputs(
            a["controller"], a["params"], a["x0s"], a["keys"], a["ref"], a["n_steps"], window=a["window"], z=a["z"]
        )
        for name in ("x0s", "keys", "z"):
            if bound.arguments.get(name) is not None:
                bound.arguments[name] = _pad_batch(bound.arguments[name], rows - s)
        return jax.tree_util.tree_map(lambda a: a[:s], jitted(*bound.args, **bound.kwargs))

    def lower(*args, **kwargs):
        # as given: the compiled program is then called with the same dynamic arguments
        bound = resolve(args, kwargs, defaults=False)
        plain = _tracing() or not _options_ok(fn, resolve(args, kwargs), static_argnames)
        return (nested if plain else top).lower(*bound.args, **bound.kwargs)

    # the jitted function's own attributes, on its wrapper (functools.wraps types it as a plain callable)
    call.lower, call._cache_size, call.jitted = lower, top._cache_size, top  # type: ignore[attr-defined]
    return call


rollout_jit = _follow_noise(rollout, _STATIC)
rollout_jit.__doc__ = "`rollout`, jitted (static: " + ", ".join(_STATIC) + ")."

_MESH_AXIS = "samples"
_TILE_AXIS = "tile"


def _pad_rows(a, pad: int):
    """`a` with `pad` copies of its first row appended (cut off again by the caller)."""
    if not pad:
        return a
    return jnp.concatenate([a, jnp.broadcast_to(a[:1], (pad,) + a.shape[1:])])


def check_batch_inputs(controller, params, x0s, keys, ref, n_steps, *, window=DEFAULT_WINDOW, z=None) -> None:
    """The public boundary of `rollout_batch`: shapes, lengths and dtypes, checked on the
    static shapes (at trace time, so a compiled call pays nothing); a bad argument raises
    `ValueError` (a value) or `TypeError` (a type) saying what was expected."""
    law = resolve(controller)
    for name, v, lo in (("n_steps", n_steps, 1), ("window", window, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name} = {v!r}: must be a Python int ≥ {lo} (a static argument)")
        if v < lo:
            raise ValueError(f"{name} = {v}: must be an integer ≥ {lo}")
    shape = tuple(np.shape(x0s))
    if len(shape) != 2 or shape[1] != 3:
        raise ValueError(f"x0s has shape {shape}: expected (S, 3) start states (x, y, theta)")
    if shape[0] == 0:
        raise ValueError("x0s has 0 samples: expected (S, 3) with S ≥ 1")
    kshape = tuple(np.shape(keys))
    typed = jax.dtypes.issubdtype(getattr(keys, "dtype", None), jax.dtypes.prng_key)
    if z is not None:
        if tuple(np.shape(z))[:1] != shape[:1] or np.ndim(z) != 2:
            raise ValueError(
                f"z has shape {tuple(np.shape(z))}: expected ({shape[0]}, dim), one row per start "
                "(see latent.latent_layout)"
            )
    elif kshape[:1] != shape[:1] or (not typed and kshape[1:] != (2,)):
        raise ValueError(
            f"keys has shape {kshape}: expected ({shape[0]}, 2), one key per start (see disturbances.sample_keys)"
        )
    dtype = jnp.result_type(x0s)
    if not jnp.issubdtype(dtype, jnp.floating):
        raise TypeError(f"x0s has dtype {dtype}: expected a floating dtype (float32, or float64 under x64)")

    def same_dtype(path, leaf):
        if path and getattr(path[-1], "name", None) == "lookahead":
            return
        if getattr(leaf, "weak_type", False) or isinstance(leaf, (int, float)):
            return  # a Python scalar adapts to the starts' dtype
        d = jnp.result_type(leaf)
        if jnp.issubdtype(d, jnp.floating) and d != dtype:
            raise TypeError(
                f"params{jax.tree_util.keystr(path)} has dtype {d} but x0s has dtype {dtype}: "
                f"cast them alike, e.g. as_params(params, x0s.dtype)"
            )

    jax.tree_util.tree_map_with_path(same_dtype, params)
    if law.uses_reference:
        m = tuple(np.shape(ref.states))
        if len(m) != 2 or m[1] != 3 or tuple(np.shape(ref.controls)) != m[:1]:
            raise ValueError(
                f"ref has states {m} and controls {tuple(np.shape(ref.controls))}: expected (M, 3) and (M,)"
            )
        if m[0] < n_steps + 2:
            raise ValueError(
                f"ref has {m[0]} points but {law.key} needs at least n_steps + 2 = "
                f"{n_steps + 2} (plus the lookahead k: M ≥ H + k + 2; see "
                "study.reference_steps)"
            )
        if jnp.result_type(ref.states) != dtype:
            raise TypeError(
                f"ref.states has dtype {jnp.result_type(ref.states)} but x0s has dtype {dtype}: cast them alike"
            )


def rollout_batch(
    controller,
    params: SimParams,
    x0s,
    keys,
    ref: Reference,
    n_steps: int,
    *,
    window: int = DEFAULT_WINDOW,
    noisy: bool | Features | None = None,
    keep_trajectory: bool = False,
    noise_kind: str = "gaussian",
    unroll: int = DEFAULT_UNROLL,
    tile: int | None = DEFAULT_TILE,
    z=None,
) -> Rollout:
    """`rollout` vmapped over starts and keys, jitted, spread over every device.

    Args:
        x0s: (S, 3) start states, any S (padded internally; fewer than `SMALL_BATCH` run
            padded to it unless trajectories are kept, so that small batches of any size share
            one program: `padded_rows`).
        keys: (S, 2) per-sample noise keys (see `disturbances.sample_keys`).
        unroll, tile: steps per loop iteration and samples per device per tile (static;
            speed only, results do not depend on them); tile None is the device's
            (`devices.rollout_settings`: on a CPU 16,384, or 4,096 for a controller that uses a
            reference; a whole shard on a GPU).
        noisy: per-step noise; left out it follows `params.disturbance` (see `rollout`).
        z: (S, dim) explicit standard-normal draws instead of `keys` (which may then be
            None): see `latent.rollout_z`, which also maps z's start columns onto x0s.
        (the rest as in `rollout`; params and ref are shared by all samples.)

    Returns:
        `Rollout` whose metrics are (S,) arrays (trajectories (S, H+1, 3), (S, H)).

    Raises:
        ValueError, TypeError: see `check_batch_inputs` (S = 0, starts not (S, 3), keys not
        (S, 2), n_steps < 1, a reference shorter than n_steps + 2 for a controller that
        uses one, params of another float dtype than the starts).

    Example:
        >>> x0s = jnp.tile(jnp.array([10.0, 1.0, jnp.pi - 0.2]), (4, 1))
        >>> keys = sample_keys(jax.random.PRNGKey(0), jnp.arange(4))
        >>> out = rollout_batch("clf", as_params(SimParams()), x0s, keys, dummy_reference(), 400)
        >>> float(out.metrics.captured.mean())
        1.0
    """
    check_batch_inputs(controller, params, x0s, keys, ref, n_steps, window=window, z=z)
    ctrl, params = with_gains(controller, params)
    data = (
        ctrl.prepare(params.gains[ctrl.name], ref, params.vehicle, params.dt) if ctrl.prepare is not None else None
    )  # once for all samples

    feats = noisy if isinstance(noisy, Features) else Features(step_noise=bool(noisy))
    if z is not None:
        keys = z  # cut into tiles and shards like keys; split per sample below

    def one(x0, k, data):
        options = dict(
            window=window,
            noisy=noisy,
            keep_trajectory=keep_trajectory,
            noise_kind=noise_kind,
            unroll=unroll,
            batch_axis=_TILE_AXIS,
            data=data,
        )
        if z is None:
            return rollout(ctrl, params, x0, k, ref, n_steps, **options)
        _, per_sample, steps = split_draws(k, feats, n_steps, noise_kind)  # x0 has its start already
        return rollout(
            ctrl,
            params,
            x0,
            None,
            ref,
            n_steps,
            **options,
            z_sample=per_sample if feats.n_sample else None,
            z_steps=steps if feats.n_step else None,
        )

    def local(x0_local, keys_local, data):
        tile_fn = jax.vmap(lambda x0, k: one(x0, k, data), axis_name=_TILE_AXIS)
        n = x0_local.shape[0]
        settings = rollout_settings(platform())
        size = min(tile or (settings.reference_tile if ctrl.uses_reference else settings.tile), n)
        n_tiles = -(-n // size)
        cut = lambda a: _pad_rows(a, n_tiles * size - n).reshape((n_tiles, size) + a.shape[1:])
        out = jax.lax.map(lambda a: tile_fn(*a), (cut(x0_local), cut(keys_local)))
        return jax.tree_util.tree_map(lambda a: a.reshape((n_tiles * size,) + a.shape[2:])[:n], out)

    s = x0s.shape[0]
    devices = jax.devices()
    if len(devices) == 1:
        return local(x0s, keys, data)
    pad = -s % len(devices)
    x0s, keys = _pad_rows(x0s, pad), _pad_rows(keys, pad)
    mesh = Mesh(np.asarray(devices), (_MESH_AXIS,))
    spec = PartitionSpec(_MESH_AXIS)
    out = jax.shard_map(local, mesh=mesh, in_specs=(spec, spec, PartitionSpec()), out_specs=spec, check_vma=False)(
        x0s, keys, data
    )
    return jax.tree_util.tree_map(lambda a: a[:s], out) if pad else out


rollout_batch = _follow_noise(rollout_batch, _STATIC + ("tile",), pad_small=True)
