"""The nominal plan's check, the same for every command that plans: the line saying how it
did, and the one refusal when it did not succeed (unless `planner.allow_unconverged`)."""

from __future__ import annotations

import sys

from .. import study
from .errors import Refused


def refusal(check, label: str = "plan") -> Refused:
    return Refused(
        f"{label} from start.nominal did not succeed: {check.describe()}; the run stops "
        "(set planner.allow_unconverged = true to use it anyway)"
    )


def report_plan(check, label: str = "plan") -> None:
    """Print how the plan did; refuse it unless it is good or allowed (with a warning)."""
    if check.ok:
        print(f"{label}: {check.describe()}", flush=True)
        return
    if not check.allowed:
        raise refusal(check, label)
    print(f"{label}: {check.describe()}", flush=True)
    print(
        f"dubins-jax: warning: {label} failed its check and is used anyway (planner.allow_unconverged = true)",
        file=sys.stderr,
    )


def plan_checked(cfg, plan, label: str = "plan", quiet: bool = False):
    """Measure the plan against the exact time, print the line (not when `quiet`), and stop
    unless it is good (or `planner.allow_unconverged`); returns the check."""
    check = study.check_plan(cfg, plan)
    if not quiet:
        report_plan(check, label)
    elif not check.ok and not check.allowed:
        raise refusal(check, label)
    return check
