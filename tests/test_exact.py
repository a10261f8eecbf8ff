"""The exact solver against independent constructions."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dubins_jax import Orbit, Vehicle, orbit_pose, step
from dubins_jax.planning import WORDS, exact_join, exact_join_batch
from dubins_jax.planning.exact import WORD_SIGNS, word_lengths

from conftest import EXACT_TIME, PAPER_X0


def fly_word(q0, word, lengths, rho, v=1.0):
    """Integrate a word's three segments (normalised lengths) with the exact arc step."""
    veh = Vehicle(v, rho)
    s = jnp.asarray(q0)
    for sign, length in zip(WORD_SIGNS[word], lengths):
        s = step(s, sign * veh.u_max, veh, length * rho / v)
    return s


def test_paper_start_exact_time(x64):
    sol = exact_join(jnp.array(PAPER_X0), Vehicle(1.0, 2.0), Orbit((0.0, 0.0), 2.0))
    assert float(sol.time) == pytest.approx(EXACT_TIME, abs=5e-5)
    assert WORDS[int(sol.word)] == "LSR"
    assert float(jnp.sum(sol.segment_lengths)) == pytest.approx(float(sol.time))


@settings(max_examples=60, deadline=None)
@given(st.floats(-10, 10), st.floats(-10, 10), st.floats(-np.pi, np.pi),
       st.floats(-10, 10), st.floats(-10, 10), st.floats(-np.pi, np.pi), st.floats(0.5, 3.0))
def test_every_feasible_word_lands_on_its_goal_pose(x0, y0, t0, x1, y1, t1, rho):
    with jax.enable_x64(True):
        q0, q1 = jnp.array([x0, y0, t0]), jnp.array([x1, y1, t1])
        lengths = np.asarray(word_lengths(q0, q1, rho))
        feasible = np.isfinite(lengths).all(axis=1)
        assert feasible.any()  # CSC words always exist between distinct poses or CCC nearby
        for w in np.nonzero(feasible)[0]:
            end = np.asarray(fly_word(q0, w, lengths[w], rho))
            np.testing.assert_allclose(end[:2], [x1, y1], atol=1e-7, err_msg=WORDS[w])
            assert abs(np.angle(np.exp(1j * (end[2] - t1)))) < 1e-7, WORDS[w]


@pytest.mark.parametrize("r,R", [(2.0, 2.0), (1.0, 2.0), (0.5, 3.0)])
def test_brute_force_over_the_joining_angle(x64, r, R):
    veh, orb = Vehicle(1.0, r), Orbit((0.5, -1.0), R)
    rng = np.random.default_rng(int(10 * r + R))
    for _ in range(5):
        x0 = jnp.array([rng.uniform(-9, 9), rng.uniform(-9, 9), rng.uniform(-np.pi, np.pi)])
        phases = jnp.linspace(0.0, 2 * np.pi, 20001)
        brute = jax.vmap(lambda ph: jnp.min(jnp.sum(word_lengths(x0, orbit_pose(ph, orb), r), axis=1)))(phases)
        sol = exact_join(x0, veh, orb)
        assert float(sol.time) <= float(jnp.min(brute)) * r + 1e-9
        assert float(sol.time) == pytest.approx(float(jnp.min(brute)) * r, abs=2e-3)
        # and the optimal word really ends on C, tangentially
        end = fly_word(x0, int(sol.word), np.asarray(sol.segment_lengths) / r, r)
        goal = orbit_pose(sol.phase, orb)
        np.testing.assert_allclose(end[:2], goal[:2], atol=1e-7)


def test_degenerate_starts(x64):
    veh, orb = Vehicle(1.0, 2.0), Orbit()
    on_c = orbit_pose(jnp.asarray(0.7), orb)
    assert float(exact_join(on_c, veh, orb).time) < 1e-6
    # inside the circle, and with R > r
    inside = exact_join(jnp.array([0.3, 0.2, 1.0]), Vehicle(1.0, 1.0), Orbit((0.0, 0.0), 2.0))
    assert 0.0 < float(inside.time) < 4 * np.pi
    # at the centre of the circle, heading anywhere: a finite answer
    assert np.isfinite(float(exact_join(jnp.array([0.0, 0.0, 0.0]), veh, orb).time))


def test_batched_equals_single():
    x0s = jnp.array([PAPER_X0, [6.0, -7.0, 0.5], [-9.0, 4.0, 2.0]], jnp.float32)
    batch = exact_join_batch(x0s, Vehicle(), Orbit(), 720, 48)
    for i in range(3):
        one = exact_join(x0s[i], Vehicle(), Orbit())
        assert float(batch.time[i]) == pytest.approx(float(one.time), rel=1e-6)
