"""The exact solver against independent constructions, in float64.

Known answers: the lengths below were computed with the classic C implementation of the six
Dubins words (A. Walker's dubins.c, not part of this package), minimised over the joining
phase by a 200,001-point scan and six 2,000-fold zooms around every near-best local minimum.
Over 2,340 further starts (far away, inside C, near C, 1e-9 to 1e-5 off C, on C, at the
centre; r = R = 2, r = 1 < R = 2, a shifted centre with v = 1.7) that reference was never
lower than this solver by more than 2.3e-10, and higher (it missed narrow pieces, or took a
start on C to be a full loop) in 146 of them.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import EXACT_TIME, PAPER_X0
from hypothesis import given, settings
from hypothesis import strategies as st

from dubins_jax import Orbit, PlannerOptions, Vehicle, plan_jit, step
from dubins_jax.planning import WORDS, ExactSolution, exact_join, exact_join_batch
from dubins_jax.planning.exact import WORD_SIGNS, _Model, breakpoint_phases, orbit_pose_np, word_lengths

WALKER = [  # (start, r, R, minimum length over the joining phase by the reference above)
    ((10.0, 1.0, 2.9415926535897931), 2.0, 2.0, 8.6895193162893989),
    ((1.98010, -0.28148, 1.42959), 2.0, 2.0, 2.0681588967855169),
    ((-1.95775, -1.09688, -0.89578), 1.0, 2.0, 0.86448245875020691),
]


def fly_word(q0, word, lengths, rho, v=1.0):
    """Integrate a word's three segments (arc lengths) with the exact arc step, in float64."""
    with jax.enable_x64(True):
        veh = Vehicle(v, rho)
        s = jnp.asarray(q0, jnp.float64)
        for sign, length in zip(WORD_SIGNS[word], lengths):
            s = step(s, sign * veh.u_max, veh, length / v)
        return np.asarray(s)


def brute_force(x0, vehicle, orbit, n=20001):
    """min over phases of min over words: a dense grid, every closed-form breakpoint with
    offsets down to 1e-13 on both sides, then three 1,000-fold zooms around the best."""
    model = _Model(np.asarray(orbit.center, float), float(orbit.radius), float(vehicle.turn_radius))
    x0 = np.asarray(x0, float)
    offsets = np.concatenate([-np.geomspace(1e-13, 0.1, 60), [0.0], np.geomspace(1e-13, 0.1, 60)])
    ph = np.concatenate(
        [np.linspace(-np.pi, np.pi, n), (breakpoint_phases(x0[None], model)[0][:, None] + offsets).ravel()]
    )

    def lengths(p):
        return word_lengths(x0[None], orbit_pose_np(p, orbit.center, orbit.radius), model.rho).sum(-1).min(-1)

    vals = lengths(ph)
    best = vals.min()
    for i in np.argsort(vals)[:5]:
        lo, h = ph[i], 2 * np.pi / n
        for _ in range(3):
            loc = lo + np.linspace(-h, h, 2001)
            lv = lengths(loc)
            lo, h = loc[np.argmin(lv)], h / 1000
            best = min(best, lv.min())
    return best * model.rho / vehicle.speed


def check_solution(x0, vehicle, orbit, sol):
    """The returned word is a real path: flown, it ends on C at g(phase), tangentially."""
    if sol.time == 0.0:
        return
    end = fly_word(x0, int(sol.word), sol.segment_lengths, vehicle.turn_radius, vehicle.speed)
    goal = orbit_pose_np(sol.phase, orbit.center, orbit.radius)
    np.testing.assert_allclose(end[:2], goal[:2], atol=1e-8)
    assert abs(np.angle(np.exp(1j * (end[2] - goal[2])))) < 1e-8
    assert sol.time == pytest.approx(np.sum(sol.segment_lengths) / vehicle.speed, rel=1e-12, abs=1e-12)


def within(t, truth, tol=1e-9):
    """1e-9 relative, or absolute below 1 s."""
    return abs(t - truth) <= tol * max(1.0, abs(truth))


@pytest.mark.parametrize("x0,r,R,length", WALKER)
def test_known_answers_of_an_independent_implementation(x0, r, R, length):
    veh, orb = Vehicle(1.0, r), Orbit((0.0, 0.0), R)
    sol = exact_join(x0, veh, orb)
    assert within(float(sol.time), length)
    check_solution(x0, veh, orb, sol)


def test_paper_start_exact_time():
    sol = exact_join(PAPER_X0, Vehicle(1.0, 2.0), Orbit((0.0, 0.0), 2.0))
    assert float(sol.time) == pytest.approx(EXACT_TIME, abs=5e-5)
    assert WORDS[int(sol.word)] == "LSR"
    assert sol.time.dtype == np.float64


# Each property test runs a few examples by default and many under `-m slow` (the same body).
_POSES = given(
    st.floats(-10, 10),
    st.floats(-10, 10),
    st.floats(-np.pi, np.pi),
    st.floats(-10, 10),
    st.floats(-10, 10),
    st.floats(-np.pi, np.pi),
    st.floats(0.5, 3.0),
)


def _every_feasible_word_lands_on_its_goal_pose(x0, y0, t0, x1, y1, t1, rho):
    q0, q1 = np.array([x0, y0, t0]), np.array([x1, y1, t1])
    lengths = word_lengths(q0, q1, rho)
    feasible = np.isfinite(lengths).all(axis=1)
    assert feasible[:4].any()  # CSC words always exist
    for w in np.nonzero(feasible)[0]:
        end = fly_word(q0, w, lengths[w] * rho, rho)
        np.testing.assert_allclose(end[:2], [x1, y1], atol=1e-7, err_msg=WORDS[w])
        assert abs(np.angle(np.exp(1j * (end[2] - t1)))) < 1e-7, WORDS[w]


test_every_feasible_word_lands_on_its_goal_pose = settings(max_examples=25, deadline=None)(
    _POSES(_every_feasible_word_lands_on_its_goal_pose)
)


test_every_feasible_word_lands_on_its_goal_pose_thorough = pytest.mark.slow(
    settings(max_examples=240, deadline=None)(_POSES(_every_feasible_word_lands_on_its_goal_pose))
)


_MODELS = [
    (Vehicle(1.0, 2.0), Orbit((0.0, 0.0), 2.0)),
    (Vehicle(1.0, 1.0), Orbit((0.0, 0.0), 2.0)),
    (Vehicle(1.7, 2.0), Orbit((3.5, -1.25), 2.0)),
    (Vehicle(1.0, 0.5), Orbit((0.5, -1.0), 3.0)),
]


_STARTS = given(
    st.sampled_from(range(len(_MODELS))),
    st.floats(0.0, 6.0),
    st.floats(-np.pi, np.pi),
    st.floats(-np.pi, np.pi),
    st.sampled_from([0.0, 1.0]),
)


def _never_above_a_dense_brute_force(m, radius, bearing, heading, snap):
    """Starts anywhere, and (snap) within 1e-9..1e-3 of C, where the pieces are narrow."""
    veh, orb = _MODELS[m]
    c = np.asarray(orb.center)
    rad = radius if not snap else orb.radius * (1 + np.sign(radius - 3) * 10 ** -(3 + radius))
    x0 = np.array([c[0] + rad * np.cos(bearing), c[1] + rad * np.sin(bearing), heading])
    sol = exact_join(x0, veh, orb)
    assert float(sol.time) <= brute_force(x0, veh, orb) + 1e-9 * max(1.0, float(sol.time))
    check_solution(x0, veh, orb, sol)


test_never_above_a_dense_brute_force = settings(max_examples=15, deadline=None)(
    _STARTS(_never_above_a_dense_brute_force)
)


test_never_above_a_dense_brute_force_thorough = pytest.mark.slow(
    settings(max_examples=160, deadline=None)(_STARTS(_never_above_a_dense_brute_force))
)


@pytest.mark.parametrize("offset", [1e-6, -1e-6])
def test_starts_just_off_the_circle(offset):
    veh, orb = Vehicle(1.0, 2.0), Orbit()
    rng = np.random.default_rng(3)
    for _ in range(6):
        b, h = rng.uniform(-np.pi, np.pi, 2)
        x0 = np.array([(2.0 + offset) * np.cos(b), (2.0 + offset) * np.sin(b), h])
        sol = exact_join(x0, veh, orb)
        assert float(sol.time) <= brute_force(x0, veh, orb) + 1e-9
        check_solution(x0, veh, orb, sol)
        # far from the tangent heading, joining takes a real turn, not "already there"
        if abs(np.angle(np.exp(1j * (h - b - np.pi / 2)))) > 0.5:
            assert float(sol.time) > 0.1


def test_on_the_circle_with_the_tangent_heading_is_zero():
    veh, orb = Vehicle(1.0, 2.0), Orbit((3.5, -1.25), 2.0)
    for b in np.linspace(-3, 3, 7):
        x0 = orbit_pose_np(b, orb.center, orb.radius)
        sol = exact_join(x0, veh, orb)
        assert float(sol.time) == 0.0
        np.testing.assert_array_equal(sol.segment_lengths, 0.0)


def test_start_at_the_centre():
    veh, orb = Vehicle(1.0, 1.0), Orbit((0.0, 0.0), 2.0)
    for h in (0.0, 1.0, -2.5):
        x0 = np.array([0.0, 0.0, h])
        sol = exact_join(x0, veh, orb)
        assert within(float(sol.time), brute_force(x0, veh, orb))
        check_solution(x0, veh, orb, sol)


def test_batched_equals_single_and_is_float64_whatever_the_input():
    x0s = np.array([PAPER_X0, [6.0, -7.0, 0.5], [-9.0, 4.0, 2.0]])
    batch = exact_join_batch(jnp.asarray(x0s, jnp.float32), Vehicle(), Orbit())
    assert batch.time.dtype == np.float64
    for i in range(3):
        one = exact_join(x0s[i].astype(np.float32), Vehicle(), Orbit())
        assert float(batch.time[i]) == float(one.time)


def test_exact_planner_inside_jit_uses_the_float64_solution():
    x0 = jnp.asarray(PAPER_X0, jnp.float32)
    p = plan_jit(x0, Vehicle(), Orbit(), 0.05, 256, options=PlannerOptions(method="exact"))
    truth = exact_join(np.asarray(x0, np.float64), Vehicle(), Orbit()).time
    assert float(p.time_to_orbit) == pytest.approx(float(truth), rel=1e-6)
    assert bool(p.converged)


def _mixed_starts(n, orbit, seed):
    """n starts of every kind: far, inside C, 1e-9..1e-3 off C on both sides, on C with the
    tangent heading (time 0), and the centre."""
    rng = np.random.default_rng(seed)
    c, big_r = np.asarray(orbit.center, float), float(orbit.radius)
    kind = rng.integers(0, 5, n)
    bearing, heading = rng.uniform(-np.pi, np.pi, (2, n))
    rad = np.select(
        [kind == 0, kind == 1, kind == 2, kind == 3],
        [
            rng.uniform(big_r, 7 * big_r, n),
            rng.uniform(0.0, big_r, n),
            big_r * (1 + rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-9, -3, n)),
            np.full(n, big_r),
        ],
        0.0,
    )
    heading = np.where(kind == 3, bearing + np.pi / 2, heading)
    return np.column_stack([c[0] + rad * np.cos(bearing), c[1] + rad * np.sin(bearing), heading])


def _fast_equals_reference(n, seed):
    for m, (veh, orb) in enumerate(_MODELS):
        x0s = _mixed_starts(n, orb, seed + m)
        ref = exact_join(x0s, veh, orb, reference=True)
        for threads in (1, 2):
            fast = exact_join(x0s, veh, orb, threads=threads)
            for name in ExactSolution._fields:
                np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)


def test_the_fast_path_gives_the_reference_numbers_to_the_bit(monkeypatch):
    """The block solver (dense stage in sub-blocks, bisections and golden sections at once,
    fixed points leaving the loops, blocks on threads) against the original chunk-of-128
    code; small blocks here, so that several run on the threads."""
    monkeypatch.setattr("dubins_jax.planning.exact._BLOCK", 8)
    _fast_equals_reference(10, 11)


@pytest.mark.slow
def test_the_fast_path_gives_the_reference_numbers_to_the_bit_thorough():
    _fast_equals_reference(1200, 101)
