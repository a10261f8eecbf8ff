"""Planning: switching-time shooting (`shooting`, the default), dense shooting (`dense`),
the exact Dubins solution (`exact`) and the gap measurement (`evaluate`).

`plan(x0, vehicle, orbit, dt, n_steps, options=options)` dispatches on `options.method`
(static) and returns a `Plan` on the rollout grid; `plan_jit` and `plan_batch` are its
jitted and vmapped forms.  A plan is a `Solution` (`solve`: the knots, independent of the
grid) put on the grid (`solution_on_grid`); `plan_jit` compiles the two apart, so that one
compiled solve serves every horizon.
"""

from .batch import BUCKETS, plan_gap, plan_grid_steps, plan_starts
from .dense import plan_dense, solve_dense
from .dispatch import (  # noqa: F401 (exact_plan_on_grid, exact_solution: reachable here, not in __all__)
    exact_plan_on_grid,
    exact_solution,
    plan,
    plan_batch,
    plan_exact,
    plan_jit,
    solve,
    solve_exact,
    solve_jit,
)
from .exact import WORDS, ExactSolution, exact_join, exact_join_batch
from .shooting import plan_shooting, solve_shooting
from .solution import METHODS, Plan, PlannerOptions, Solution, plan_on_grid, resample, solution_on_grid

__all__ = [
    "BUCKETS",
    "plan_gap",
    "plan_grid_steps",
    "plan_starts",
    "METHODS",
    "WORDS",
    "ExactSolution",
    "Plan",
    "PlannerOptions",
    "exact_join",
    "exact_join_batch",
    "plan",
    "plan_batch",
    "plan_dense",
    "plan_exact",
    "plan_jit",
    "plan_on_grid",
    "plan_shooting",
    "resample",
    "Solution",
    "solution_on_grid",
    "solve",
    "solve_dense",
    "solve_exact",
    "solve_jit",
    "solve_shooting",
]
