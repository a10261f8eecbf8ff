"""The peer libraries (OpenTURNS) on our limit states: the wrapper counts every rollout, FORM is
exact on a linear limit state and SORM on a parabolic one, each peer method runs within its
budget, a failure is a result, and `bench rare --peers` refuses in one line without OpenTURNS.

The OpenTURNS tests skip where it is not installed (it is the optional `peers` extra)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from dubins_jax.bench.peers import MISSING, PEERS, BudgetSpent, Calls, openturns_missing, run_peer
from dubins_jax.bench.rare import compare_peers, format_peers
from dubins_jax.cli import main
from dubins_jax.rare_events.falsification import normal_sf
from dubins_jax.rare_events.limit_state import LimitState, linear_limit_state


@pytest.fixture
def ot():
    return pytest.importorskip("openturns")


def _counted(ls):
    """`ls` with its own count of the rows it was asked for: (limit state, counts)."""
    seen = {"rows": 0, "grad_rows": 0}

    def g(z):
        seen["rows"] += len(z)
        return ls.g(z)

    def vg(z):
        seen["grad_rows"] += len(z)
        return ls.value_and_grad(z)

    return ls._replace(g=g, value_and_grad=vg), seen


def _parabolic(beta, kappa, dim):
    """g = β − z₁ + κ/2 Σ_{i≥2} z_i²: design point β e₁, every curvature κ, so Breitung's
    formula is Φ(−β)·(1 + βκ)^(−(D−1)/2)."""

    def g(z):
        z = np.asarray(z, np.float64)
        return beta - z[:, 0] + 0.5 * kappa * (z[:, 1:] ** 2).sum(axis=1)

    def vg(z):
        z = np.asarray(z, np.float64)
        gr = kappa * z
        gr[:, 0] = -1.0
        return g(z), gr

    return LimitState(dim=dim, g=g, value_and_grad=vg, grad_cost=1.0, name="parabolic")


def test_the_wrapper_counts_every_row_and_gradient_row_at_its_cost(ot):
    from dubins_jax.bench.peers import openturns_function

    ls = linear_limit_state(3.0, 4)._replace(grad_cost=2.5)
    w = openturns_function(ls)
    out = np.asarray(w.function(np.eye(4)[:3] * 2.0))  # a Sample of 3 rows, one call
    np.testing.assert_allclose(out[:, 0], [1.0, 3.0, 3.0])
    assert float(w.function([0.0, 0.0, 0.0, 1.0])[0]) == 3.0  # one point
    grad = np.asarray(w.function.gradient([0.0] * 4))
    np.testing.assert_allclose(grad[:, 0], [-1.0, 0.0, 0.0, 0.0])
    assert (w.calls.evaluations, w.calls.gradient_rows) == (4, 1)
    assert w.calls.rollouts == 4 + 2.5


@pytest.mark.parametrize("method", sorted(PEERS))
def test_a_peer_runs_within_its_budget_and_counts_exactly(ot, method):
    # A small linear case, p = Φ(−3) = 1.35e-3: every method gets it, within the budget, and
    # its rollouts are exactly the rows (and gradient rows) the limit state was asked for.
    ls, seen = _counted(linear_limit_state(3.0, 3, np.ones(3)))
    p, budget = normal_sf(3.0), 20_000
    r = run_peer(method, ls, seed=1, budget=budget)
    assert not r.failed, r.message
    assert r.rollouts == seen["rows"] + seen["grad_rows"] <= budget
    assert r.seconds >= 0
    if method.startswith(("ot_form", "ot_sorm")) and method != "ot_form_is":
        assert r.ci is None
        assert r.p == pytest.approx(p, rel=2e-2)  # Cobyla's design point is within 1e-3 in β
    else:
        assert r.ci[0] <= p <= r.ci[1]
        assert r.p == pytest.approx(p, rel=0.3)


@pytest.mark.parametrize("solver", ["abdo", "sqp"])
def test_form_is_exact_on_a_linear_limit_state(ot, solver):
    # g = β − a·z with ‖a‖ = 1: β and Φ(−β) exactly, at the design point β a.
    a = np.array([1.0, -2.0, 0.5, 3.0, 1.0])
    r = run_peer(f"ot_form_{solver}", linear_limit_state(4.5, 5, a), seed=0)
    assert not r.failed, r.message
    assert r.info["beta"] == pytest.approx(4.5, abs=1e-9)
    assert r.p == pytest.approx(normal_sf(4.5), rel=1e-8)
    np.testing.assert_allclose(r.info["design_point"], 4.5 * (a / np.linalg.norm(a))[:3], atol=1e-7)


def test_sorm_is_breitungs_formula_on_a_parabolic_limit_state(ot):
    # Every curvature κ at β e₁, the Hessian from central differences of the gradient.
    beta, kappa, dim = 3.0, 0.4, 4
    r = run_peer("ot_sorm", _parabolic(beta, kappa, dim), seed=0)
    assert not r.failed, r.message
    assert r.info["form_p"] == pytest.approx(normal_sf(beta), rel=1e-8)
    assert r.p == pytest.approx(normal_sf(beta) * (1 + beta * kappa) ** (-(dim - 1) / 2), rel=1e-5)


def test_a_spent_budget_is_a_failed_result_not_a_crash(ot):
    calls = Calls(grad_cost=2.0, budget=10)
    calls.charge(rows=6, gradient_rows=2)
    with pytest.raises(BudgetSpent):
        calls.charge(rows=1)
    assert calls.rollouts == 10
    # FORM takes more than 10 rollouts here, so importance sampling around it never starts
    ls, seen = _counted(linear_limit_state(3.0, 3))
    r = run_peer("ot_form_is", ls, seed=0, budget=10)
    assert r.failed and "budget" in r.message and math.isnan(r.p) and r.ci is None
    assert r.rollouts == seen["rows"] + seen["grad_rows"] <= 10


def test_compare_peers_reports_every_method_over_the_seeds(ot):
    from dubins_jax.rare_events.bank import BankCase

    case = BankCase("lin", "linear, β = 3", 3, normal_sf(3.0), None, lambda: linear_limit_state(3.0, 3), 20_000)
    report = compare_peers(
        {"lin": case}, seeds=2, budget=10_000, ours=("mc", "subset"), peers=("ot_form_abdo", "ot_subset")
    )
    rows = report["cases"]["lin"]["rows"]
    assert list(rows) == ["mc", "subset", "ot_form_abdo", "ot_subset"]
    assert report["seeds"] == [0, 1] and report["cases"]["lin"]["budget"] == 10_000
    assert rows["ot_form_abdo"]["runs"] == 1 and rows["ot_form_abdo"]["covered"] is None  # FORM draws nothing
    assert rows["ot_form_abdo"]["log_error_worst"] == pytest.approx(0.0, abs=1e-9)
    for m in ("mc", "subset", "ot_subset"):
        assert rows[m]["runs"] == 2 and 0 <= rows[m]["covered"] <= 2
        assert rows[m]["rollouts"] <= 10_000
        assert rows[m]["log_error_median"] <= rows[m]["log_error_worst"] < 1.0
    assert rows["mc"]["untrusted"] is not None and rows["ot_subset"]["untrusted"] is None
    json.dumps(report)  # JSON-able
    text = format_peers(report)
    assert all(f"| {m} | " in text for m in rows)


def test_bench_rare_peers_refuses_in_one_line_without_openturns(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "openturns", None)  # `import openturns` now raises ImportError
    assert openturns_missing() == MISSING
    assert main(["bench", "rare", "--peers"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "dubins_jax[peers]" in err[0] and not captured.out
    with pytest.raises(ImportError, match="peers"):
        run_peer("ot_subset", linear_limit_state(3.0, 3), seed=0)


@pytest.mark.parametrize("argv", [["--seeds", "0"], ["--seeds", "x"]])
def test_bench_rare_refuses_a_bad_seeds_count(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "rare", "--peers", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seeds" in err[0]


def test_peers_is_refused_outside_bench_rare(capsys):
    assert main(["bench", "planner", "--peers"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--peers" in err[0]


def test_the_package_and_the_bench_import_without_openturns():
    code = (
        "import sys; sys.modules['openturns'] = None\n"
        "import dubins_jax, dubins_jax.bench.rare, dubins_jax.cli.bench\n"
        "from dubins_jax.bench.peers import openturns_missing\n"
        "assert openturns_missing() is not None\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.slow
def test_bench_rare_peers_runs_from_the_command_line(ot, capsys):
    assert main(["bench", "rare", "--peers", "--seeds", "2", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    for case in report["cases"].values():
        assert set(case["rows"]) >= {"mc", "is", "ce", "subset", *PEERS}


@pytest.mark.parametrize(("method", "name"), [("ot_form_sqp", "SQP"), ("ot_sorm", "SORM")])
def test_the_hessian_methods_are_skipped_above_their_dimension_as_a_result(ot, method, name):
    from dubins_jax.bench.peers import HESSIAN_MAX_DIM

    r = run_peer(method, linear_limit_state(3.0, HESSIAN_MAX_DIM + 1), seed=0)
    assert r.failed and r.message.startswith(f"skipped: {name} above") and r.rollouts == 0


def test_an_optimiser_stopped_by_the_budget_is_a_failed_result(ot):
    # Cobyla needs about 100 rollouts here; at 60 OpenTURNS finds no feasible point and raises.
    r = run_peer("ot_form_cobyla", linear_limit_state(3.0, 3), seed=0, budget=60)
    assert r.failed and "feasible" in r.message and r.rollouts <= 60 and math.isnan(r.p)


def test_a_run_past_the_time_limit_is_a_failed_result(ot, monkeypatch):
    import dubins_jax.bench.peers as peers

    monkeypatch.setattr(peers, "MAX_SECONDS", 0.0)
    r = run_peer("ot_subset", linear_limit_state(3.0, 3), seed=0, budget=2000)
    assert r.failed and "time limit" in r.message
