"""The controller contract: what a controller is, for the built-ins and for a user's own.

Notation: state s = (x, y, θ), shape (3,); u the yaw rate (rad/s); time index i, t = i·dt.

One type, `Controller`, is what every controller is: the eight built-ins are values of it
(each defined in its own file, registered by name in `registry.BUILTINS`), and a user's is
built with the same constructor:

    class Gains(NamedTuple):
        k: float = 1.5

    def act(gains, obs, carry):            # obs: Observation; carry: the controller's own state
        u = -gains.k * wrap_angle(obs.state[2] - heading_to(obs.orbit.center))
        return u, carry                    # the harness clips u to the vehicle's true limit

    heading_p = Controller(act=act, gains=Gains(), name="heading_p")

and passes `heading_p` wherever a controller name goes (`rollout_batch(heading_p, ...)`,
`controllers = ["clf", "my_module:heading_p"]` in a study's TOML).  The harness traces `act`
once, vmaps and jits it, and runs it exactly like a built-in: the same draws, the same
disturbances (the controller sees the *measured* state and the *nominal* vehicle), the same
metrics (measured from the *true* state).

Its gains travel in `SimParams.gains[name]`, so a sweep over a gain does not recompile; a
controller's `name` is its one identity, in the config, the results file and the API.

Beyond `act`, `gains` and `init`, the optional parts of the contract are what some
built-ins need and any user may use (as optax's richer transformations keep the one type):
`uses_reference` (obs carries the plan), `prepare` (computed once per batch, seen as
`obs.data`), `commands_speed` (act returns (rate, speed)), `clipped` (act's rate is already
within the nominal limit, so the harness need not clip it again) and `lag` (the along-track
error the `lag` metric records).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..dynamics import Vehicle
from ..frames import Orbit, error_coordinates
from ..reference import Reference, time_index


class Observation(NamedTuple):
    """What a controller sees at step i (each field a scalar or a (3,) array).

    Attributes:
        state: (3,) the measured state ŝ_i (the true state unless measurement noise is on;
            in `Controller.lag`, the true state s_i).
        t: time i·dt (s).
        i: the step index (int32).
        vehicle: the nominal `Vehicle` the controller is designed for (the true one may differ):
            `vehicle.speed` v (m/s), `vehicle.turn_radius` r (m), `vehicle.u_max` = v / r, the
            largest yaw rate (rad/s), and `vehicle.v_min`, `vehicle.v_max`, the speed range of a
            controller that commands a speed (NaN without speed authority; see
            `Vehicle.speed_range`).
        orbit: the `Orbit` to join: `orbit.center` (2,) c and `orbit.radius` R (m).
        ref_state: (3,) the plan's pose at the time index i (zeros when `uses_reference` is false).
        ref_u: the plan's feed-forward rate at i (0 when `uses_reference` is false).
        dt: the step (s).
        ref: the whole `Reference` (M points), for a law that searches it; None when
            `uses_reference` is false.
        window: the half-width W of a nearest-point search of the reference (a static int).
        batch_axis: the vmap axis name of a batched rollout (None unbatched); a controller may
            use it only to skip work that no sample needs, never to change a result.
        data: what `Controller.prepare` computed for this batch (None without `prepare`).
    """

    state: Any
    t: Any
    i: Any
    vehicle: Vehicle
    orbit: Orbit
    ref_state: Any
    ref_u: Any
    dt: Any
    ref: Reference | None = None
    window: int = 20
    batch_axis: Any = None
    data: Any = None


def no_carry():
    """The carry of a controller that keeps none: ()."""
    return ()


class Controller(NamedTuple):
    """A controller: a pure function, its gains and its carry (the one public contract).

    Attributes:
        act: act(gains, obs: Observation, carry) -> (u, carry), pure JAX on scalars; u the
            commanded yaw rate, or (rate, speed) when `commands_speed`.
        gains: any pytree of numbers (a NamedTuple with defaults, so every field can be set
            from TOML as `[gains.NAME] field = value`); the defaults the controller runs with
            when `SimParams.gains` has no entry for it.
        init: init() -> the carry before the first step (any pytree; () for none).
        uses_reference: whether `act` reads the plan (obs.ref_state, obs.ref_u, obs.ref).
        name: its identity: the results group, the `[gains.NAME]` table and the key of
            `SimParams.gains` (a study takes the attribute name it was imported by).
        prepare: optional prepare(gains, ref, vehicle, dt) -> data, computed once per batch
            (not per sample) from the reference, and passed to `act` as `obs.data`.
        commands_speed: whether `act` returns (rate, speed): a vehicle with speed authority.
        clipped: whether act's rate is already within the nominal limit ±v/r (the harness
            clips it anyway whenever a disturbance can move it off).
        lag: optional lag(gains, obs, carry) -> the along-track error x̃ recorded by the `lag`
            metric, given the *true* state and the carry `act` returned.  Without it: x̃
            against the time-synchronous plan point when `uses_reference`, else NaN.
        carry_command: speed only, never a result: whether the rollout computes step i + 1's
            command at the end of step i and carries it (`closed_loop.closed_loop_step`'s
            pipelined form).  None (the default): when the controller reads no reference.
            It pays when `act` costs more than the step (the CLF 1.3-1.7x faster), and not for
            a cheap law (`tvlqr` 0.84x).
    """

    act: Callable
    gains: Any = ()
    init: Callable = no_carry
    uses_reference: bool = False
    name: str | None = None
    prepare: Callable | None = None
    commands_speed: bool = False
    clipped: bool = False
    lag: Callable | None = None
    carry_command: bool | None = None

    @property
    def key(self) -> str:
        """The name it goes by: `name`, or the name of `act` for an unnamed controller."""
        return self.name or getattr(self.act, "__name__", "controller")


def time_lag(obs: Observation):
    """x̃ of `obs.state` against the time-synchronous reference point (the default `lag`)."""
    # only controllers with a reference use it, so obs.ref is set
    return error_coordinates(obs.state, obs.ref.states[time_index(obs.ref, obs.i)])[0]  # type: ignore[union-attr, arg-type]


def no_lag(obs: Observation):
    """NaN: a controller without a reference has no along-track error."""
    return jnp.asarray(jnp.nan, obs.state.dtype)


def check_gains(controller: Controller) -> None:
    """Raise TypeError unless the gains are a pytree of numbers (what TOML can set)."""
    for leaf in jax.tree_util.tree_leaves(controller.gains):
        if isinstance(leaf, bool) or (not isinstance(leaf, (int, float)) and not hasattr(leaf, "dtype")):
            raise TypeError(f"controller {controller.key!r}: gains must be a pytree of numbers, got a leaf {leaf!r}")


def check_controller(controller: Controller) -> None:
    """Raise TypeError unless `controller` is a `Controller` with callable parts."""
    if not isinstance(controller, Controller):
        raise TypeError(f"{controller!r} is not a dubins_jax.Controller")
    for part in ("act", "init"):
        if not callable(getattr(controller, part)):
            raise TypeError(f"controller {controller.key!r}: {part} must be a callable")
    for part in ("prepare", "lag"):
        if getattr(controller, part) is not None and not callable(getattr(controller, part)):
            raise TypeError(f"controller {controller.key!r}: {part} must be a callable or None")
    if controller.carry_command not in (None, True, False):
        raise TypeError(f"controller {controller.key!r}: carry_command must be True, False or None")
    check_gains(controller)


class ControllerError(TypeError):
    """A controller broke the contract when it was first traced: its `act` raised, or returned
    something other than (u, carry) with u a scalar (a (rate, speed) pair when
    `commands_speed`) and carry shaped like the one it was given.  `str(err)` is one line
    naming the controller, what it returned and what was expected."""


def _describe(x) -> str:
    """A value as the contract's messages show it: float32[3], (float32[], ()), None, ..."""
    if isinstance(x, tuple | list):
        inner = ", ".join(_describe(v) for v in x)
        return f"({inner},)" if isinstance(x, tuple) and len(x) == 1 else f"({inner})"
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        return f"{jnp.dtype(x.dtype).name}[{', '.join(str(d) for d in x.shape)}]"
    if isinstance(x, bool | int | float | complex):
        return f"a Python {type(x).__name__}"
    return "None" if x is None else f"a {type(x).__name__}"


def _weak(x) -> bool:
    """Whether `x` is weakly typed (a Python number, or an array made from one), which the
    rollout's scan promotes to the dtype `act` returns."""
    return isinstance(x, int | float) or bool(getattr(getattr(x, "aval", None), "weak_type", False))


def _leaves_like(new, old) -> bool:
    """Whether pytree `new` has the structure of `old` and leaves of its shapes and dtypes (a
    weakly typed leaf of `old` takes any dtype)."""
    leaves_new, tree_new = jax.tree_util.tree_flatten(new)
    leaves_old, tree_old = jax.tree_util.tree_flatten(old)
    return bool(tree_new == tree_old) and all(  # type: ignore[operator]  # jaxlib's PyTreeDef has no stub
        jnp.shape(x) == jnp.shape(y) and (_weak(y) or jnp.result_type(x) == jnp.result_type(y))
        for x, y in zip(leaves_new, leaves_old)
    )


def checked_act(controller: Controller, gains, obs: Observation, carry):
    """`controller.act(gains, obs, carry)`, checked against the contract as it is traced.

    The checks are on shapes and dtypes, at trace time: the compiled rollout is the same
    program as without them.

    Raises:
        ControllerError: `act` raised, or returned something other than (u, carry) with u a
            scalar ((rate, speed) when `commands_speed`) and carry like `carry`.
    """
    name = controller.key
    what = "a pair (rate, speed) of scalars" if controller.commands_speed else "a scalar yaw rate"
    expected = f"(u, carry) with u {what}"
    try:
        out = controller.act(gains, obs, carry)
    except ControllerError:
        raise
    except Exception as err:
        text = str(err).strip().splitlines()
        raise ControllerError(
            f"controller {name!r}: act raised {type(err).__name__}"
            + (f": {text[0]}" if text else "")
            + f"; expected it to return {expected}"
        ) from err
    if not isinstance(out, tuple | list) or len(out) != 2:
        raise ControllerError(f"controller {name!r}: act returned {_describe(out)}; expected {expected}")
    u, new_carry = out
    if controller.commands_speed:
        ok = isinstance(u, tuple | list) and len(u) == 2 and all(jnp.shape(v) == () for v in u)
    else:
        ok = not isinstance(u, tuple | list) and u is not None and jnp.shape(u) == ()
    if not ok:
        raise ControllerError(f"controller {name!r}: act returned u = {_describe(u)}; expected {what}")
    if not _leaves_like(new_carry, carry):
        raise ControllerError(
            f"controller {name!r}: act returned the carry {_describe(new_carry)}; expected one like "
            f"the carry it was given, {_describe(carry)} (from init())"
        )
    return out
