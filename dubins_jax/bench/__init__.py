"""Benchmarks (not tests): ratios measured side by side in one run.

rollouts.py   `dubins-jax bench [rollouts]`: closed-loop steps/s of the JAX controllers
              against the same loiter-CLF loop in NumPy, Numba and one fused XLA step
baselines.py  those NumPy and Numba versions
planner.py    `dubins-jax bench planner`: the shooting planner against IPOPT
"""

from .planner import bench_planner, format_planner, random_starts
from .rollouts import bench_rollouts, format_rollouts

__all__ = ["bench_planner", "format_planner", "random_starts", "bench_rollouts", "format_rollouts"]
