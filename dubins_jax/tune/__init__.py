"""Tuning a controller's gains for robustness by differentiating through its rollouts
(`dubins-jax tune`, the docs' Tuning guide).

  space.py       the tunable keys, their boxes and the sigmoid reparameterisation
  objectives.py  smooth objectives (for the gradient) paired with exact ones (for evaluation)
  search.py      gradient search (Adam on fresh batches, or BFGS on growing fixed ones), random
                 search, held-out validation

The command line, `dubins-jax tune`, is `dubins_jax.cli.tune`.
"""

from .objectives import OBJECTIVES, Estimate, Settings, estimate, exact_loss, smooth_loss
from .search import (
    GradientHistory,
    Problem,
    RandomHistory,
    Validation,
    gradient,
    gradient_search,
    make_problem,
    random_search,
    validate,
)
from .space import TUNABLE, Space, make_space, parse_keys, with_values

__all__ = [
    "OBJECTIVES",
    "Estimate",
    "Settings",
    "estimate",
    "exact_loss",
    "smooth_loss",
    "GradientHistory",
    "Problem",
    "RandomHistory",
    "Validation",
    "gradient",
    "gradient_search",
    "make_problem",
    "random_search",
    "validate",
    "TUNABLE",
    "Space",
    "make_space",
    "parse_keys",
    "with_values",
]
