"""TVLQR: its Riccati gains against the discrete algebraic Riccati equation, and tracking the plan."""

import jax
import jax.numpy as jnp
import numpy as np
from conftest import PAPER_X0

from dubins_jax import rollout_jit
from dubins_jax.controllers import riccati_gains


def _dare(a, b, q, r):
    """Stabilising solution of the discrete algebraic Riccati equation, from the stable
    eigenvectors of the symplectic matrix (independent of the recursion under test)."""
    n = a.shape[0]
    ait = np.linalg.inv(a).T
    g = np.outer(b, b) / r
    z = np.block([[a + g @ ait @ q, -g @ ait], [-ait @ q, ait]])
    w, v = np.linalg.eig(z)
    stable = v[:, np.abs(w) < 1]
    p = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    return p, (b @ p @ a) / (r + b @ p @ b)


def test_tvlqr_gains_on_an_lti_system_converge_to_the_dare_solution(x64):
    rng = np.random.default_rng(0)
    a = np.eye(3) + 0.1 * rng.normal(size=(3, 3))
    b = rng.normal(size=3)
    q, r, qf = np.diag([1.0, 2.0, 0.5]), 0.7, np.diag([5.0, 5.0, 5.0])
    m = 400
    ks = np.asarray(riccati_gains(jnp.tile(a, (m, 1, 1)), jnp.tile(b, (m, 1)), jnp.asarray(q), r, jnp.asarray(qf)))
    _, k_dare = _dare(a, b, q, r)
    np.testing.assert_allclose(ks[0], k_dare, rtol=1e-8, atol=1e-10)
    assert not np.allclose(ks[-1], k_dare, rtol=1e-3)  # the end of the horizon still feels Q_f


def test_tvlqr_tracks_the_plan_undisturbed(plan_cfg):
    cfg, params, ref = plan_cfg
    m = rollout_jit(
        "tvlqr",
        params,
        jnp.asarray(PAPER_X0, jnp.float32),
        jax.random.PRNGKey(0),
        ref,
        cfg.n_steps,
        keep_trajectory=True,
    )
    assert float(m.metrics.final_error) < 0.05
    # it stays on the plan all the way, not just at the end
    dev = np.hypot(*(np.asarray(m.states[:, :2]) - np.asarray(ref.states[: cfg.n_steps + 1, :2])).T)
    assert dev.max() < 0.05
