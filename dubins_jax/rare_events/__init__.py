"""Rare failures: the most likely failure (`falsify`) and failure probabilities far below
1/samples (`estimators`: mc, is, ce, subset), on the rollout as a function of its
standard-normal disturbance vector z (`limit_state`), for a failure spec (`margins`).
"""
from .margins import SPECS, Margin, Spec, batch_margin, parse_spec, spec_failed, trajectory_margin
from .limit_state import (FailureProblem, LimitState, evaluate, linear_limit_state, problem_from_config,
                          rollout_limit_state)

__all__ = ["SPECS", "Margin", "Spec", "batch_margin", "parse_spec", "spec_failed", "trajectory_margin",
           "FailureProblem", "LimitState", "evaluate", "linear_limit_state", "problem_from_config",
           "rollout_limit_state"]
