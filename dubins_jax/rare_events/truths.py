"""Two closed-loop failure cases with their brute-force failure probabilities.

Notation: z (n, D) standard normal (`limit_state`); a truth is plain Monte Carlo of the
package itself (`estimators.monte_carlo`, its device path: z = jax.random.normal of
fold_in(PRNGKey(seed), chunk index), chunks of `CHUNK` rows) at n ≥ 1e7 samples: k failures,
p = k/n and the Wilson 95% interval of (k, n).  A rare-event method run on a case's
`limit_state()` should hold p within its own interval.

    mclf_start  mclf, the default config (start offsets only, D = 3, H = 1200),
                final_error>1.85: the failures form a thin sliver of several disconnected
                clusters, the nearest at ‖z‖ ≈ 2.2.
    mclf_noise  mclf, horizon 15 s in steps of 0.1 s (H = 150) with per-step control noise
                σ_u = 0.1 (D = 3 + 150·4 = 603), final_error>1.75: failures both from starts
                that loop before they settle and from the noise.

    case        D     n      k       p         Wilson 95%                wall time
    mclf_start  3     1e7    87      8.70e-6   [7.05e-6, 1.07e-5]        1,700 s
    mclf_noise  603   1e7    14,277  1.428e-3  [1.404e-3, 1.451e-3]      1,142 s

(seed 0; wall times on a 2-core CPU shared with other jobs, load about 8.)  Plain Monte Carlo
on the host path (NumPy draws, trajectories kept) agrees: mclf_start 5 failures in 5·10⁵,
[4.3e-6, 2.3e-5]; mclf_noise 313 in 2·10⁵, [1.40e-3, 1.75e-3].

The truths were computed once by `brute_force` (float32 rollouts, XLA's default CPU pipeline);
a `slow` test recomputes them with the stored seed and n and checks that k is the same.  k is
reproducible bit for bit only by programs compiled alike: another XLA pipeline (the test
suite's cheap one, another jaxlib, another processor) draws z and rolls it out a few ulps
apart (up to ~1e-5 m in final_error), which can move a sample that lies that close to E across
it; p and its interval are not affected beyond that.
"""

from __future__ import annotations

from typing import NamedTuple

import jax

from ..config import from_dict
from ..statistics import wilson_interval
from .estimators import Estimate, monte_carlo
from .limit_state import LimitState, problem_from_config, rollout_limit_state
from .margins import parse_spec

CHUNK = 16384  # rows per chunk of the truths' runs (`monte_carlo`'s default)


class Truth(NamedTuple):
    """A brute-force failure probability.

    Attributes:
        seed: the PRNGKey seed of the run.
        n: samples.
        k: failures.
        p: k/n.
        ci: (lo, hi) the Wilson 95% interval of (k, n).
        seconds: the run's wall time (s), for the record.
    """

    seed: int
    n: int
    k: int
    p: float
    ci: tuple
    seconds: float


class Case(NamedTuple):
    """A closed-loop failure case.

    Attributes:
        name: the case's key in `CASES`.
        config: a dict for `config.from_dict`.
        controller: the controller's name.
        spec: the failure spec's text (`margins.parse_spec`).
        dim: D.
        truth: its `Truth`.
    """

    name: str
    config: dict
    controller: str
    spec: str
    dim: int
    truth: Truth


def _truth(seed: int, n: int, k: int, seconds: float) -> Truth:
    return Truth(seed=seed, n=n, k=k, p=k / n, ci=wilson_interval(k, n), seconds=seconds)


CASES = {
    "mclf_start": Case(
        name="mclf_start",
        config={"controllers": ["mclf"]},
        controller="mclf",
        spec="final_error>1.85",
        dim=3,
        truth=_truth(seed=0, n=10_000_000, k=87, seconds=1700.0),
    ),
    "mclf_noise": Case(
        name="mclf_noise",
        config={"controllers": ["mclf"], "horizon": 15.0, "dt": 0.1, "disturbance": {"control_sigma": 0.1}},
        controller="mclf",
        spec="final_error>1.75",
        dim=603,
        truth=_truth(seed=0, n=10_000_000, k=14_277, seconds=1142.0),
    ),
}


def limit_state(case: Case | str) -> LimitState:
    """The `LimitState` of a case (`problem_from_config` + `rollout_limit_state`).

    Args:
        case: a `Case` or its name in `CASES`.

    Returns:
        `LimitState` of dimension `case.dim`.

    Example:
        >>> limit_state("mclf_start").dim
        3
    """
    c = CASES[case] if isinstance(case, str) else case
    cfg = from_dict(c.config)
    return rollout_limit_state(problem_from_config(cfg, c.controller, parse_spec(c.spec)))


def brute_force(case: Case | str, n: int | None = None, seed: int | None = None, *, progress=None) -> Estimate:
    """Plain Monte Carlo of a case as its truth was computed (`monte_carlo`'s device path,
    chunks of `CHUNK` rows): with the stored seed and n it finds the stored k (see the module
    notes on how exactly).

    Args:
        case: a `Case` or its name in `CASES`.
        n, seed: samples and the PRNGKey seed (default: the truth's).
        progress: as in `monte_carlo`.

    Returns:
        `Estimate` of `monte_carlo`.
    """
    c = CASES[case] if isinstance(case, str) else case
    t = c.truth
    key = jax.random.PRNGKey(t.seed if seed is None else seed)
    return monte_carlo(limit_state(c), key, t.n if n is None else int(n), CHUNK, progress=progress)


__all__ = ["CHUNK", "Truth", "Case", "CASES", "limit_state", "brute_force"]
