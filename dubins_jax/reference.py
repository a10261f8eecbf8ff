"""Reference trajectories and the lookahead rule of Algorithm 1.

Notation: a reference of M points has poses `states` (M, 3) and feed-forward rates
`controls` (M,), sampled every dt; controls[i] is held from states[i] to states[i+1].
Time index i of the rollout; tracker index j.

Reading of Algorithm 1 implemented here (the paper's pseudo-code is ambiguous):
  * The tracker keeps a latched flag `close` and an index j of the nearest reference
    point.  Until close, j is updated each step by a search over the window
    [j − W, j + W] only (W static), never the whole reference, so a rollout is O(N·W).
  * While not close: aim at states[i + k] with u_ref = controls[i + k − 1] (time-indexed
    lookahead k).  The step at which the nearest distance first drops below
    `closeness`: set j to the nearest index, aim at states[j + 1] with controls[j].
  * Once close (latched, never unset): aim at states[j + 1] with controls[j], then j += 1.
  * The "synchronous" reference point, used for the along-track lag, is states[i]
    before the switch and states[j] after it.
Indices are clamped to [0, M − 1]; build references long enough (`extend_on_orbit`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .dynamics import Vehicle, step
from .frames import Orbit, orbit_pose, tangent_heading_error
from .window_search import nearest

DEFAULT_WINDOW = 20


class Reference(NamedTuple):
    """A reference trajectory on the rollout's time grid.

    Attributes:
        states: (M, 3) poses.
        controls: (M,) feed-forward yaw rates.
    """

    states: jnp.ndarray
    controls: jnp.ndarray


class LookaheadState(NamedTuple):
    """Carry of the lookahead rule: latched `close` flag and tracker index j."""

    close: jnp.ndarray
    j: jnp.ndarray


class Target(NamedTuple):
    """What the tracker aims at on one step."""

    pose: jnp.ndarray  # (3,)
    u_ref: jnp.ndarray  # ()
    sync_index: jnp.ndarray  # () int


def lookahead_init() -> LookaheadState:
    """The rule's state at i = 0: not close, j = 0."""
    return LookaheadState(close=jnp.asarray(False), j=jnp.asarray(0, jnp.int32))


def time_index(ref: Reference, i):
    """The time index i clamped to the reference [0, M − 1] (the time-synchronous point)."""
    return jnp.clip(i, 0, ref.states.shape[0] - 1)


def pose_at(ref: Reference, index):
    """The reference pose at `index` (int scalar, in range), shape (3,).

    Three scalar lookups rather than one row: vmapped with per-sample indices, a row
    lookup is a gather of slices, several times slower on a CPU.
    """
    return jnp.stack([ref.states[:, 0][index], ref.states[:, 1][index], ref.states[:, 2][index]])


def nearest_in_window(ref: Reference, pos, center, window: int, *, skip=None):
    """Nearest reference point to `pos` among indices [center − W, center + W].

    The window is shifted to stay inside [0, M − 1]; ties go to the lower index (as
    `argmin`).  On a CPU this runs a compiled kernel that reads each sample's window with
    vector loads, elsewhere (or without a C++ compiler) the same search in jax.numpy, with
    the same bits (`window_search.nearest`; `window_search.kernel_status()` says which).

    Args:
        ref: the `Reference` (M points).
        pos: (2,) or (3,) position (x, y, ...) of the vehicle.
        center: the window's centre index (int scalar).
        window: W (static int).
        skip: bool scalar or None: True where the result is not needed (it is then (center,
            +inf), found without searching: vmapped, the kernel searches the other samples only).

    Returns:
        (index, distance) scalars (int32, the positions' dtype).
    """
    return nearest(ref.states[:, 0], ref.states[:, 1], pos[0], pos[1], center, window, skip=skip)


def lookahead_target(
    ref: Reference, la: LookaheadState, state, i, lookahead, closeness, window: int = DEFAULT_WINDOW, batch_axis=None
):
    """One step of Algorithm 1: the aim point, its u_ref and the rule's next state.

    Args:
        ref: the `Reference`.
        la: current `LookaheadState`.
        state: (3,) vehicle state.
        i: time index (int scalar).
        lookahead: k (int scalar, may be traced).
        closeness: closeness threshold (scalar).
        window: half-width W of the nearest-point search (static int).
        batch_axis: name of the vmap axis this runs under, or None.  With a name, the
            search is skipped (a real `lax.cond`, not a select) on the steps where every
            sample of the batch is already close: its result is used only before the
            switch, so skipping it changes nothing but the time (the search is most of
            the tracker's cost per step; see the docs' Benchmarks page).

    Returns:
        (`Target`, next `LookaheadState`).
    """
    m = ref.states.shape[0]
    clamp = lambda n: jnp.clip(n, 0, m - 1)
    # a close sample's search result is never used: the kernel skips it (same bits: see `skip`)
    search = lambda: nearest_in_window(ref, state, la.j, window, skip=la.close)
    if batch_axis is None:
        jn, dist = search()
    else:
        searching = jax.lax.psum((~la.close).astype(jnp.int32), batch_axis) > 0
        skip = lambda: (la.j, jnp.asarray(jnp.inf, ref.states.dtype))
        jn, dist = jax.lax.cond(searching, search, skip)
    becomes_close = (~la.close) & (dist < closeness)
    close = la.close | becomes_close
    j_now = jnp.where(la.close, la.j, jn)
    aim = jnp.where(close, j_now + 1, i + lookahead)
    u_idx = jnp.where(close, j_now, i + lookahead - 1)
    sync = jnp.where(close, j_now, i)
    nxt = LookaheadState(close=close, j=jnp.where(close, j_now + 1, jn).astype(jnp.int32))
    target = Target(pose=pose_at(ref, clamp(aim)), u_ref=ref.controls[clamp(u_idx)], sync_index=clamp(sync))
    return target, nxt


def extend_on_orbit(states, controls, join_index, n_points: int, orbit: Orbit, vehicle: Vehicle, dt):
    """A reference of `n_points` points: the plan up to `join_index`, then the orbit.

    From the join index on, the pose is projected onto C (same bearing, tangent
    heading) and advanced along C at u = v/R, which keeps it exactly on C.

    Args:
        states: (N+1, 3) planned states on the dt grid.
        controls: (N,) planned controls.
        join_index: int scalar, index of the state at which the plan joins C.
        n_points: M, length of the output (static).
        orbit, vehicle, dt: model.

    Returns:
        `Reference` with states (M, 3) and controls (M,).
    """
    n = controls.shape[0]
    omega = vehicle.speed / orbit.radius
    join_index = jnp.clip(join_index, 0, n)
    s_join = states[join_index]
    phase0 = s_join[2] - tangent_heading_error(s_join, orbit)
    idx = jnp.arange(n_points)
    on_orbit = jax.vmap(lambda t: orbit_pose(phase0 + omega * dt * t, orbit))((idx - join_index).astype(states.dtype))
    plan_states = states[jnp.clip(idx, 0, n)]
    plan_controls = controls[jnp.clip(idx, 0, n - 1)]
    before = idx < join_index
    ref_states = jnp.where(before[:, None], plan_states, on_orbit)
    ref_controls = jnp.where(before, plan_controls, omega)
    return Reference(states=ref_states, controls=ref_controls)


def simulate_controls(x0, controls, vehicle: Vehicle, dt):
    """States (N+1, 3) from replaying `controls` (N,) with the exact step."""

    def body(s, u):
        s1 = step(s, u, vehicle, dt)
        return s1, s1

    _, traj = jax.lax.scan(body, x0, controls)
    return jnp.concatenate([x0[None], traj], axis=0)
