"""Planning: the shooting planner (`shooting`)."""
from .shooting import Plan, PlannerOptions, plan, plan_batch, plan_jit, resample

__all__ = ["Plan", "PlannerOptions", "plan", "plan_batch", "plan_jit", "resample"]
