"""Rare failures (issue 14): the most likely failure (`falsify`) and failure probabilities far
below 1/samples (`estimators`: mc, is, ce, subset), on the rollout as a function of its
standard-normal disturbance vector z (`limit_state`, over `dubins_jax.latent`), for a failure
spec (`margins`).  The command line is `dubins_jax.cli.falsify` and `dubins_jax.cli.failure`;
the figures are `figures` (through `dubins-jax plot`).

Example:
    >>> cfg = from_dict({"horizon": 20.0, "controllers": ["vector_field"]})
    >>> ls = rollout_limit_state(problem_from_config(cfg, "vector_field", parse_spec("t_reach>13")))
    >>> subset_simulation(ls, jax.random.PRNGKey(0), n_per_level=10_000).line()
    'p_fail = 2.1e-06  [...]  cov 0.1  (55000 rollouts, subset)'
"""
from .margins import SPECS, Margin, Spec, batch_margin, parse_spec, spec_failed, trajectory_margin
from .limit_state import (FailureProblem, LimitState, evaluate, linear_limit_state, problem_from_config,
                          rollout_limit_state)
from .falsify import Falsification, FalsifyOptions, design_points, falsify, normal_sf
from .estimators import (METHODS, Estimate, cross_entropy, estimate, importance_sampling, monte_carlo,
                         subset_simulation)

__all__ = ["SPECS", "Margin", "Spec", "batch_margin", "parse_spec", "spec_failed", "trajectory_margin",
           "FailureProblem", "LimitState", "evaluate", "linear_limit_state", "problem_from_config",
           "rollout_limit_state", "Falsification", "FalsifyOptions", "design_points", "falsify", "normal_sf",
           "METHODS", "Estimate", "cross_entropy", "estimate", "importance_sampling", "monte_carlo",
           "subset_simulation"]
