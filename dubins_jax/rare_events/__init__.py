"""Rare failures: the most likely failure (`falsify`) and failure probabilities far
below 1/samples (`methods`: auto, mc, is, ce, subset; `auto_estimate` the staged default,
`trust` the checks that say when an interval cannot be believed), on the rollout as a
function of its standard-normal disturbance vector z (`limit_state`, over
`dubins_jax.latent`), for a failure spec (`margins`); limit states with known answers and the
harness that measures each estimator's honesty on them (`bank`; `truths` the two rollout
cases with brute-force answers).  The command line is `dubins_jax.cli.falsify` and
`dubins_jax.cli.failure`; the figures are `figures` (through `dubins-jax plot`).

Example:
    A known answer first: the linear limit state g(z) = 4 − z₁ fails with p = Φ(−4) = 3.17e-5.

    >>> est = subset_simulation(linear_limit_state(4.0, 3), jax.random.PRNGKey(0), n_per_level=2000)
    >>> est.ci[0] < 3.17e-5 < est.ci[1]
    True

    A closed loop's (`rollout_limit_state`; what `dubins-jax failure` runs):

    >>> cfg = from_dict({"horizon": 20.0, "samples": 16, "controllers": ["vector_field"]})
    >>> ls = rollout_limit_state(problem_from_config(cfg, "vector_field", parse_spec("t_reach>13")))
    >>> ls.g(np.zeros((1, ls.dim))).shape   # the margin of the nominal start: it reaches in time
    (1,)
"""

from .auto_estimate import auto
from .bank import BANK, BankCase, bank_cases, format_bank, run_bank
from .estimators import Estimate, cross_entropy, importance_sampling, monte_carlo, subset_simulation
from .falsification import Falsification, FalsifyOptions, Regions, design_points, falsify, normal_sf
from .limit_state import (
    ChunkFailures,
    FailureProblem,
    LimitState,
    evaluate,
    linear_limit_state,
    problem_from_config,
    rollout_limit_state,
)
from .margins import SPECS, Margin, Spec, batch_margin, metrics_margin, parse_spec, spec_failed, trajectory_margin
from .methods import METHODS, estimate

__all__ = [
    "BANK",
    "BankCase",
    "bank_cases",
    "format_bank",
    "run_bank",
    "SPECS",
    "Margin",
    "Spec",
    "batch_margin",
    "metrics_margin",
    "parse_spec",
    "spec_failed",
    "trajectory_margin",
    "ChunkFailures",
    "FailureProblem",
    "LimitState",
    "evaluate",
    "linear_limit_state",
    "problem_from_config",
    "rollout_limit_state",
    "Falsification",
    "FalsifyOptions",
    "Regions",
    "design_points",
    "falsify",
    "normal_sf",
    "METHODS",
    "auto",
    "Estimate",
    "cross_entropy",
    "estimate",
    "importance_sampling",
    "monte_carlo",
    "subset_simulation",
]
