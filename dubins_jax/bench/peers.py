"""The established tools on our limit states: OpenTURNS's reliability methods, side by side.

Notation: z (S, D) standard normal, g (S,) the margins of a `LimitState`, failure ⇔ g ≤ 0;
β = ‖z*‖ the distance of the design point z* (the most likely failure); Φ the standard-normal
CDF; a "rollout" is one row of g, a gradient row costs `LimitState.grad_cost` of them.

`openturns_function` wraps a `LimitState` as an OpenTURNS function of standard-normal inputs:
g is evaluated a whole `Sample` at a time (`func_sample`), every row is counted (`Calls`), the
gradient is the limit state's `value_and_grad` where it has one (else OpenTURNS's finite
differences, whose rows are counted as rollouts), and the Hessian that SORM needs is the central
difference of that gradient (2D gradient rows in one batch).  The event is g(Z) ≤ 0 with
Z ~ N(0, I_D), so OpenTURNS's standard space is our z.

The peer methods (`PEERS`), each on a rollout budget (default 1e5, as ours) and a seed:

    ot_subset       SubsetSampling (Au & Beck 2001): N = budget/8 per level (8 levels fit, down
                    to p ≈ 1e-8 at p₀ = 0.1, as ours), random-walk Metropolis with OpenTURNS's
                    default proposal (a uniform step of range 2 on every coordinate at once);
                    its 95% interval from the asymptotic normal law OpenTURNS reports (its CoV).
    ot_form_abdo    FORM with AbdoRackwitz (the default: OpenTURNS's HL-RF-type solver, the
    ot_form_sqp     documented choice for FORM), SQP or Cobyla (no gradient), started at z = 0:
    ot_form_cobyla  p̂ = Φ(−β), no interval (SQP skipped above D = `HESSIAN_MAX_DIM`: see there).
    ot_sorm         SORM at FORM's design point (AbdoRackwitz), Breitung's formula; no interval
                    (skipped above D = `HESSIAN_MAX_DIM`).
    ot_form_is      importance sampling from N(z*, I) around FORM's (AbdoRackwitz) design point
                    with the rest of the budget (ProbabilitySimulationAlgorithm with an
                    ImportanceSamplingExperiment); the interval from OpenTURNS's variance.

FORM and SORM start at z = 0 and draw nothing, so a seed does not change them (`DETERMINISTIC`).
A method that raises, or that the budget stops, gives a `PeerResult` with `failed` True and the
message: failure is data, and the benchmark goes on.  OpenTURNS is an optional dependency (the
`peers` extra), imported only when a method runs; so the examples of this module are in its tests
(tests/test_bench_peers.py), which skip without it, not doctests, which run everywhere.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ..rare_events.limit_state import LimitState

EXTRA = "peers"
MISSING = (
    "bench rare --peers needs OpenTURNS, which is not installed: pip install 'dubins_jax[peers]' (the peers extra)"
)
DEFAULT_BUDGET = 100_000
SUBSET_LEVELS = 8  # levels a subset run's budget plans for (p₀⁸ = 1e-8)
# OpenTURNS's Hessian-based methods, SQP and SORM, grow like D⁴ on these limit states, inside
# OpenTURNS (SQP: 1.3 s at D = 100, 32 s at D = 200; SORM: 0.09 s at D = 50, 1.1 s at D = 100 for
# one Hessian; OpenTURNS 1.28, measured), so above this D they are recorded as skipped, not run.
HESSIAN_MAX_DIM = 100
MAX_SECONDS = 120.0  # each OpenTURNS algorithm's own time limit (it checks between iterations)
HESSIAN_STEP = 1e-3  # central-difference step of the gradient (times max(1, ‖z‖)): rollouts are float32


def openturns_missing() -> str | None:
    """None when OpenTURNS imports, else the one line that says which extra installs it."""
    try:
        import openturns  # noqa: F401  (optional: the peers extra)
    except ImportError:
        return MISSING
    return None


def _ot():
    try:
        import openturns as ot
    except ImportError:
        raise ImportError(MISSING) from None
    return ot


class BudgetSpent(RuntimeError):
    """The wrapped limit state refused a batch that would spend more than its budget."""


@dataclass
class Calls:
    """What a wrapped limit state has been asked for (mutable: OpenTURNS calls it back).

    Attributes:
        evaluations: rows of g evaluated.
        gradient_rows: rows of `value_and_grad` evaluated (gradients and Hessian columns).
        grad_cost: rollout-equivalents of one gradient row.
        budget: rollouts the wrapper allows (None: no limit); a batch beyond it raises `BudgetSpent`.
    """

    evaluations: int = 0
    gradient_rows: int = 0
    grad_cost: float = 1.0
    budget: float | None = None

    @property
    def rollouts(self) -> float:
        """Rollouts spent: evaluations plus gradient rows at their cost."""
        return self.evaluations + self.grad_cost * self.gradient_rows

    def charge(self, rows: int = 0, gradient_rows: int = 0) -> None:
        after = self.rollouts + rows + self.grad_cost * gradient_rows
        if self.budget is not None and after > self.budget + 1e-9:
            raise BudgetSpent(f"budget of {self.budget:.0f} rollouts spent ({self.rollouts:.0f} used)")
        self.evaluations += rows
        self.gradient_rows += gradient_rows


class Wrapped(NamedTuple):
    """A `LimitState` as OpenTURNS sees it.

    Attributes:
        function: `ot.Function`, R^D → R, z ↦ g(z) (batched, counted).
        event: `ot.ThresholdEvent` g(Z) ≤ 0, Z ~ N(0, I_D).
        calls: the `Calls` counter that every evaluation goes through.
    """

    function: Any
    event: Any
    calls: Calls


def openturns_function(ls: LimitState, *, budget: float | None = None, hessian: bool = True) -> Wrapped:
    """Wrap a `LimitState` as a counted OpenTURNS function and its failure event.

    Args:
        ls: the `LimitState` (z (S, D) → g (S,)).
        budget: rollouts allowed in all (None: no limit); beyond it a call raises `BudgetSpent`.
        hessian: give SORM the central difference of `value_and_grad` (2D rows per Hessian);
            else, or without `value_and_grad`, OpenTURNS's finite differences of g.

    Returns:
        `Wrapped(function, event, calls)`.
    """
    ot = _ot()
    d = int(ls.dim)
    calls = Calls(grad_cost=float(ls.grad_cost), budget=budget)

    def g_sample(x):
        z = np.asarray(x, np.float64).reshape(-1, d)
        calls.charge(rows=z.shape[0])
        return np.asarray(ls.g(z), np.float64).reshape(-1, 1)

    kwargs: dict[str, Callable] = {}
    vg = ls.value_and_grad
    if vg is not None:

        def gradient(x):  # OpenTURNS's layout: (D, outputs)
            calls.charge(gradient_rows=1)
            _, gr = vg(np.asarray(x, np.float64).reshape(1, d))
            return np.asarray(gr, np.float64).reshape(d, 1)

        kwargs["gradient"] = gradient
        if hessian:

            def hess(x):  # (D, D, outputs): the central difference of the gradient, one batch
                z0 = np.asarray(x, np.float64).reshape(1, d)
                h = HESSIAN_STEP * max(1.0, float(np.linalg.norm(z0)))
                steps = h * np.eye(d)
                calls.charge(gradient_rows=2 * d)
                _, gr = vg(np.concatenate([z0 + steps, z0 - steps]))
                gr = np.asarray(gr, np.float64)
                m = (gr[:d] - gr[d:]) / (2 * h)  # row j: ∂∇g/∂z_j
                return (0.5 * (m + m.T)).reshape(d, d, 1)

            kwargs["hessian"] = hess
    function = ot.PythonFunction(d, 1, func_sample=g_sample, **kwargs)
    z = ot.RandomVector(ot.Normal(d))
    event = ot.ThresholdEvent(ot.CompositeRandomVector(function, z), ot.LessOrEqual(), 0.0)
    return Wrapped(function, event, calls)


class PeerResult(NamedTuple):
    """One peer method's answer on one limit state.

    Attributes:
        method: its name in `PEERS`.
        p: p̂ (nan when it failed).
        ci: (lo, hi) its 95% interval, or None where the method gives none (FORM, SORM).
        rollouts: rollouts spent (evaluations plus gradient rows at their cost), counted.
        seconds: wall time.
        failed: whether it raised or was stopped (by the budget, the time limit, or its FORM
            optimiser short of convergence: then p̂ is what it had).
        message: why it failed ("" when it did not).
        info: method-specific details (β, the design point's first coordinates, levels, ...).
    """

    method: str
    p: float
    ci: tuple | None
    rollouts: float
    seconds: float
    failed: bool = False
    message: str = ""
    info: dict = {}  # noqa: RUF012 (a NamedTuple default; never mutated)


def _interval(result) -> tuple:
    """A simulation result's 95% interval, from the asymptotic normal law OpenTURNS reports
    (cut at 0 below: a probability's interval cannot start lower, and coverage is unchanged)."""
    box = result.getProbabilityDistribution().computeBilateralConfidenceInterval(0.95)
    return (max(0.0, float(box.getLowerBound()[0])), float(box.getUpperBound()[0]))


_SOLVERS = {"abdo": "AbdoRackwitz", "sqp": "SQP", "cobyla": "Cobyla"}


def _solver(ot, w: Wrapped, solver: str, start=None):
    algo = getattr(ot, _SOLVERS[solver])()
    left = w.calls.budget - w.calls.rollouts if w.calls.budget is not None else DEFAULT_BUDGET
    algo.setMaximumCallsNumber(max(1, int(left)))
    algo.setMaximumTimeDuration(MAX_SECONDS)
    d = w.function.getInputDimension()
    algo.setStartingPoint(ot.Point([0.0] * d if start is None else [float(v) for v in start]))
    return algo


def _design(result) -> dict:
    """β, the design point's first coordinates, and (as "unsolved") the optimiser's own message
    when it stopped short of convergence (at its call or time limit): its p̂ is kept, flagged."""
    u = np.asarray(result.getStandardSpaceDesignPoint(), np.float64)
    opt = result.getOptimizationResult()
    out = {"beta": float(result.getHasoferReliabilityIndex()), "design_point": u[:3].tolist()}
    if opt.getStatus() != opt.SUCCESS:
        out["unsolved"] = str(opt.getStatusMessage()).strip() or "the optimiser did not converge"
    return out


def _form_result(ot, w: Wrapped, solver: str):
    algo = ot.FORM(_solver(ot, w, solver), w.event)
    algo.run()
    return algo.getResult()


def _form(solver: str):
    def run(ot, w: Wrapped, seed: int) -> tuple[float, tuple | None, dict]:
        if solver == "sqp":
            _hessian_dim(w, "SQP")
        r = _form_result(ot, w, solver)
        return float(r.getEventProbability()), None, _design(r)

    return run


def _hessian_dim(w: Wrapped, name: str) -> None:
    d = w.function.getInputDimension()
    if d > HESSIAN_MAX_DIM:
        raise Skipped(f"skipped: {name} above D = {HESSIAN_MAX_DIM} (D = {d}); OpenTURNS's Hessian path grows like D⁴")


def _sorm(ot, w: Wrapped, seed: int):
    _hessian_dim(w, "SORM")
    form = _form_result(ot, w, "abdo")
    start = np.asarray(form.getStandardSpaceDesignPoint(), np.float64)
    algo = ot.SORM(_solver(ot, w, "abdo", start), w.event)
    algo.run()
    r = algo.getResult()
    return float(r.getEventProbabilityBreitung()), None, {**_design(r), "form_p": float(form.getEventProbability())}


def _subset(ot, w: Wrapped, seed: int):
    ot.RandomGenerator.SetSeed(int(seed))  # OpenTURNS's generator is global
    budget = int(w.calls.budget if w.calls.budget is not None else DEFAULT_BUDGET)
    n = max(10, budget // SUBSET_LEVELS // 10 * 10)
    algo = ot.SubsetSampling(w.event)
    p0 = algo.getConditionalProbability()
    block = max(1, int(round(n * p0)))
    algo.setBlockSize(block)
    algo.setMaximumOuterSampling(n // block)
    algo.setMinimumProbability(p0**SUBSET_LEVELS)
    algo.setMaximumTimeDuration(MAX_SECONDS)
    algo.run()
    r = algo.getResult()
    thresholds = [float(t) for t in algo.getThresholdPerStep()]
    if not thresholds or thresholds[-1] > 0:
        last = thresholds[-1] if thresholds else math.nan
        raise NotConverged(f"stopped after {len(thresholds)} levels with the threshold at {last:.3g} > 0")
    info = {"levels": len(thresholds), "n_per_level": n, "cov": float(r.getCoefficientOfVariation())}
    return float(r.getProbabilityEstimate()), _interval(r), info


def _form_is(ot, w: Wrapped, seed: int):
    ot.RandomGenerator.SetSeed(int(seed))  # OpenTURNS's generator is global
    form = _form_result(ot, w, "abdo")
    d = w.function.getInputDimension()
    budget = int(w.calls.budget if w.calls.budget is not None else DEFAULT_BUDGET)
    rest = int(budget - w.calls.rollouts)
    if rest < 1:
        raise BudgetSpent(f"FORM spent the budget ({w.calls.rollouts:.0f} of {budget} rollouts)")
    block = max(1, rest // 100)
    u = ot.Point(form.getStandardSpaceDesignPoint())
    experiment = ot.ImportanceSamplingExperiment(ot.Normal(u, ot.Point(d, 1.0), ot.CorrelationMatrix(d)))
    algo = ot.ProbabilitySimulationAlgorithm(ot.StandardEvent(w.event), experiment)
    algo.setBlockSize(block)
    algo.setMaximumOuterSampling(rest // block)
    algo.setMaximumCoefficientOfVariation(-1.0)  # spend the whole budget, as ours do
    algo.setMaximumTimeDuration(MAX_SECONDS)
    algo.run()
    r = algo.getResult()
    info = {**_design(form), "form_p": float(form.getEventProbability()), "cov": float(r.getCoefficientOfVariation())}
    return float(r.getProbabilityEstimate()), _interval(r), info


class NotConverged(RuntimeError):
    """A peer method stopped without reaching the failure domain."""


class Skipped(RuntimeError):
    """A peer method not run on this case (its message says why)."""


# name → run(ot, wrapped, seed) → (p̂, interval or None, info)
PEERS: dict[str, Callable[..., tuple]] = {
    "ot_subset": _subset,
    "ot_form_abdo": _form("abdo"),
    "ot_form_sqp": _form("sqp"),
    "ot_form_cobyla": _form("cobyla"),
    "ot_sorm": _sorm,
    "ot_form_is": _form_is,
}
DETERMINISTIC = frozenset({"ot_form_abdo", "ot_form_sqp", "ot_form_cobyla", "ot_sorm"})


def _one_line(err) -> str:
    """The exception's last line; with its type's name unless it is one of this module's."""
    text = [line for line in str(err).strip().splitlines() if line.strip()]
    last = text[-1] if text else ""
    return last if isinstance(err, BudgetSpent | NotConverged | Skipped) and last else f"{type(err).__name__}: {last}"


def run_peer(method: str, ls: LimitState, seed: int, budget: int = DEFAULT_BUDGET) -> PeerResult:
    """Run one of `PEERS` on `ls` within `budget` rollouts, timed and counted.

    An exception (OpenTURNS's, the budget's `BudgetSpent`, `NotConverged`, `Skipped`) becomes a
    failed `PeerResult` with its message and the rollouts spent until then: failure is data; so
    is a run that reached `MAX_SECONDS`, OpenTURNS's own time limit.

    Args:
        method: a name of `PEERS`.
        ls: the `LimitState`.
        seed: OpenTURNS's seed (`ot.RandomGenerator.SetSeed`; FORM and SORM draw nothing).
        budget: rollouts allowed, gradient rows at `ls.grad_cost`.

    Returns:
        `PeerResult`.

    Raises:
        ImportError: OpenTURNS is not installed (its message names the extra).
        ValueError: an unknown method.
    """
    if method not in PEERS:
        raise ValueError(f"peer method = {method!r}: must be one of {', '.join(PEERS)}")
    ot = _ot()
    w = openturns_function(ls, budget=budget)
    t = time.perf_counter()
    try:
        p, ci, info = PEERS[method](ot, w, seed)
    except Exception as err:  # failure is data: the message is the result
        return PeerResult(method, math.nan, None, w.calls.rollouts, time.perf_counter() - t, True, _one_line(err))
    seconds = time.perf_counter() - t
    if seconds >= MAX_SECONDS:
        return PeerResult(
            method, p, ci, w.calls.rollouts, seconds, True, f"stopped at the time limit, {MAX_SECONDS:.0f} s", info
        )
    if "unsolved" in info:
        return PeerResult(method, p, ci, w.calls.rollouts, seconds, True, f"FORM: {info['unsolved']}", info)
    return PeerResult(method, p, ci, w.calls.rollouts, seconds, info=info)


__all__ = [
    "EXTRA",
    "MISSING",
    "DEFAULT_BUDGET",
    "openturns_missing",
    "BudgetSpent",
    "Calls",
    "Wrapped",
    "openturns_function",
    "PeerResult",
    "NotConverged",
    "Skipped",
    "PEERS",
    "DETERMINISTIC",
    "run_peer",
]
