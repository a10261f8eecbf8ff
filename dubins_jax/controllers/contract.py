"""The controller contract: what a controller is, for the built-ins and for a user's own.

Notation: state s = (x, y, θ), shape (3,); u the yaw rate (rad/s); time index i, t = i·dt.

A user writes a pure JAX function and its gains (any pytree of floats):

    class Gains(NamedTuple):
        k: float = 1.5

    def act(gains, obs, carry):            # obs: Observation; carry: the controller's own state
        u = -gains.k * wrap_angle(obs.state[2] - heading_to(obs.orbit.center))
        return u, carry                    # the harness clips u to the vehicle's true limit

    heading_p = Controller(act=act, gains=Gains(), init=lambda: (), uses_reference=False)

and passes `heading_p` wherever a controller name goes (`rollout_batch(heading_p, ...)`,
`controllers = ["clf", "my_module:heading_p"]` in a study's TOML).  The harness traces `act`
once, vmaps and jits it, and runs it exactly like a built-in: the same draws, the same
disturbances (the controller sees the *measured* state and the *nominal* vehicle), the same
metrics.

Internally every controller, built-in or not, is a `Law` (the richer interface the rollout
dispatches on); `law_of` wraps a `Controller` into one without loss: its gains travel in
`SimParams.gains[name]` (so a sweep over a gain does not recompile), its carry is the law's
carry, and the along-track lag metric is measured against the time-synchronous reference
point when it `uses_reference` (NaN otherwise).
"""
from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from ..dynamics import Vehicle
from ..frames import Orbit, error_coordinates
from ..reference import Reference, time_index


class Observation(NamedTuple):
    """What a controller sees at step i (each field a scalar or a (3,) array).

    Attributes:
        state: (3,) the measured state ŝ_i (the true state unless measurement noise is on).
        t: time i·dt (s).
        i: the step index (int32).
        vehicle: the nominal `Vehicle` the controller is designed for (the true one may differ).
        orbit: the `Orbit` to join.
        ref_state: (3,) the plan's pose at the time index i (zeros when `uses_reference` is false).
        ref_u: the plan's feed-forward rate at i (0 when `uses_reference` is false).
        dt: the step (s).
        ref: the whole `Reference` (M points), for a law that searches it; None when
            `uses_reference` is false.
    """

    state: Any
    t: Any
    i: Any
    vehicle: Vehicle
    orbit: Orbit
    ref_state: Any
    ref_u: Any
    dt: Any
    ref: Optional[Reference] = None


def _no_carry():
    return ()


class Controller(NamedTuple):
    """A controller: a pure function, its gains and its carry (the public contract).

    Attributes:
        act: act(gains, obs: Observation, carry) -> (u, carry), pure JAX on scalars; u the
            commanded yaw rate (clipped by the harness to the true limit).
        gains: any pytree of floats (a NamedTuple with defaults, so every field can be set
            from TOML as `[gains.NAME] field = value`).
        init: init() -> the carry before the first step (any pytree; () for none).
        uses_reference: whether `act` reads the plan (obs.ref_state, obs.ref_u, obs.ref).
        name: the name of its results group and of its `[gains.NAME]` table (a study takes
            the attribute name it was imported by; from Python it defaults to act's name).
    """

    act: Callable
    gains: Any = ()
    init: Callable = _no_carry
    uses_reference: bool = False
    name: Optional[str] = None

    @property
    def key(self) -> str:
        """The name it goes by: `name`, or the qualified name of `act`."""
        return self.name or getattr(self.act, "__name__", "controller")


class Law(NamedTuple):
    """A controller as the rollout dispatches on it (built-ins and wrapped `Controller`s).

    Attributes:
        init: init() -> carry.
        act: act(params, carry, state, ref, i, window, batch_axis, data) -> (u, carry, lag):
            u the rate, or (rate, speed) when `commands_speed`; lag the along-track error
            (NaN without a reference).  `batch_axis` names the vmap axis (only for skipping
            work, never for changing a result).
        uses_reference: whether the rollout must be given a plan.
        prepare: optional prepare(params, ref) -> data, computed once per batch.
        commands_speed: whether u is (rate, speed).
        clipped: whether act's rate is already clipped to the nominal limit (every built-in);
            a user's rate is clipped by the harness.
        name: the gains key in `SimParams.gains` of a wrapped `Controller` (None for built-ins).
    """

    init: Callable
    act: Callable
    uses_reference: bool
    prepare: Optional[Callable] = None
    commands_speed: bool = False
    clipped: bool = True
    name: Optional[str] = None


@functools.lru_cache(maxsize=None)
def _wrap(act: Callable, init: Callable, uses_reference: bool, name: str) -> Law:
    """One `Law` per (act, init, uses_reference, name): the same object every call, so the
    jit cache of a rollout keyed on it hits again for the same user function."""

    def law_act(params, carry, state, ref, i, window, batch_axis=None, data=None):
        dtype = state.dtype
        if uses_reference:
            k = time_index(ref, i)
            ref_state, ref_u = ref.states[k], ref.controls[k]
            lag = error_coordinates(state, ref_state)[0]
        else:
            ref_state, ref_u, lag = jnp.zeros((3,), dtype), jnp.zeros((), dtype), jnp.asarray(jnp.nan, dtype)
        obs = Observation(state=state, t=i * params.dt, i=i, vehicle=params.vehicle, orbit=params.orbit,
                          ref_state=ref_state, ref_u=ref_u, dt=params.dt,
                          ref=ref if uses_reference else None)
        u, carry = act(params.gains[name], obs, carry)
        return jnp.asarray(u, dtype), carry, lag

    return Law(init=init, act=law_act, uses_reference=bool(uses_reference), clipped=False, name=name)


def law_of(controller: Controller) -> Law:
    """The `Law` of a user's `Controller` (its gains read from `SimParams.gains[controller.key]`)."""
    if not isinstance(controller, Controller):
        raise TypeError(f"{controller!r} is not a dubins_jax.Controller")
    if not callable(controller.act) or not callable(controller.init):
        raise TypeError(f"controller {controller.key!r}: act and init must be callables")
    return _wrap(controller.act, controller.init, bool(controller.uses_reference), controller.key)


def check_gains(controller: Controller) -> None:
    """Raise TypeError unless the gains are a pytree of numbers (what TOML can set)."""
    for leaf in jax.tree_util.tree_leaves(controller.gains):
        if isinstance(leaf, bool) or not isinstance(leaf, (int, float)) and not hasattr(leaf, "dtype"):
            raise TypeError(f"controller {controller.key!r}: gains must be a pytree of numbers, "
                            f"got a leaf {leaf!r}")
