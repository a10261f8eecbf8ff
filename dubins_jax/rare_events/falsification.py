"""The most likely failure: min ‖z‖² subject to g(z) ≤ 0, from a screen, gradients through the
rollout, and a derivative-free refinement along the failure set.

Notation: z (D,) the standard-normal disturbance vector of one sample (`limit_state`), g its
margin (g ≤ 0: failed); M screening samples (M, D); R gradient restarts optimised side by
side as one batch (R, D); K refinement chains (K, D), each proposing P moves per step; the
distinct failure regions found (K', D).

The design point z* (Hasofer–Lind; the first-order reliability method) is the failure
closest to the origin of z-space, so the most likely one: its density is φ(z*) ∝ e^{−β²/2}
with β = ‖z*‖, the reliability index.  Φ(−β) is the first-order (FORM) estimate of the
failure probability: exact when g is linear in z, and otherwise only a guide (a curved or
multi-modal failure set can make it wrong by orders of magnitude either way), which is why
`estimators.importance_sampling` samples around every region rather than trusting Φ(−β).

The search, every evaluation counted in `rollouts` and every failure kept:

1. The nominal z = 0 (if it fails, β = 0 and the search stops).
2. A screen: M samples of screen_scale·N(0, I) (or the caller's already-evaluated
   candidates, at no cost). A gradient cannot cross a discontinuity of g (a controller that
   switches, a loop taken or not), so a failure mode whose basin no start lies in is never
   found by it; the inflated screen puts starts inside the basins of modes that plain
   sampling would almost never visit.
   Then conditional levels (as in subset simulation): N(0, I) samples, and while fewer than
   a tenth fail, pCN chains from the tenth of smallest g, conditioned on g below that tenth's
   threshold. Their failures fall where φ puts the failure probability, so they reach a
   region that holds much of p but that no screen sample lands in.
3. Gradient restarts from the screen's distinct failures and its samples of smallest g: an
   augmented Lagrangian for c(z) = g(z) + ε ≤ 0 (Nocedal & Wright, §17.4),

       L(z; λ, μ) = ½‖z‖² + (max(0, λ + μ c(z))² − λ²) / (2μ),

   minimised by Adam (optax) for `inner` steps, then λ ← max(0, λ + μ c), μ ← min(γμ, μ_max).
   Each step evaluates g exactly, so every iterate with g ≤ 0 is a failure.
4. A refinement that needs no gradient, from the smallest failure of each region found so
   far (the chains shared round the regions, best first): batched chains that move only to a
   smaller failure. Half of each chain's moves are local, from a (1+P) evolution strategy on
   ‖z‖ that accepts a move only where g ≤ 0 (Arnold & Hansen, "A (1+1)-CMA-ES for constrained
   optimisation", GECCO 2012): its step shape narrows along moves that left the failure set
   and widens along those inside it, so that a chain converges onto the nearest point of a
   thin band (where a gradient step overshoots the band). The other half hop towards the
   origin at lengths from 0.03 to 0.9: a failure set made of many thin sheets close together
   is left by every local move but crossed by a hop. The steps come in two rounds; the second
   starts afresh (new step sizes) from the regions the first reached.

The result is the smallest-‖z‖ failure among everything evaluated, and the distinct regions
(`Regions`): the connected components of the failures (closer than `separation`) that a
local search explored, each represented by its smallest failure.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .host_rng import rng
from .limit_state import LimitState

_LINK_MAX = 6000  # failures linked into regions (an S × S boolean matrix)
# the refinement's step shape: narrower by (1 − C_NEG) along a move out of the failure set, wider
# by (1 + C_POS) along one inside it (chosen on thin bands and slabs: larger rates stall chains)
C_NEG, C_POS = 0.1, 0.2
_P0 = 0.1  # the conditional levels' fraction kept
_ADAPT_MAX_DIM = 200  # above this the refinement's step shape stays isotropic (A is D × D per chain)


def normal_sf(beta: float) -> float:
    """Φ(−β), accurate far in the tail (erfc, not 1 − Φ)."""
    return 0.5 * math.erfc(beta / math.sqrt(2.0))


class FalsifyOptions(NamedTuple):
    """Settings of `falsify` (defaults: a screen of 2,000, up to 6 levels of 1,000, 8 restarts ×
    200 gradient steps, 8 refinement chains × 8 moves × up to 150 steps: at most 22,809
    rollout-equivalents)."""

    restarts: int = 8
    steps: int = 200
    learning_rate: float = 0.08
    inner: int = 20  # Adam steps between multiplier updates
    mu0: float = 10.0
    mu_growth: float = 2.0
    mu_max: float = 1e4
    epsilon: float = 1e-3  # aim at g ≤ −ε, so that the exact sign is on the failure side
    init_scale: float = 1.0  # restarts start at init_scale · N(0, I) when there is no screen
    screen: int = 2000  # samples of screen_scale · N(0, I) that the restarts start from
    screen_scale: float = 2.5
    levels: int = 6  # conditional levels at most (0: none) ...
    level_size: int = 1000  # ... of this many samples each
    refine_chains: int = 8  # regions refined without gradients (0: none)
    refine_moves: int = 8  # P, moves proposed per chain and step (half local, half hops)
    refine_steps: int = 150
    refine_sigma: float = 0.25  # the first local move's length, in units of z
    refine_hop: float = 0.3  # the hops' typical length
    refine_patience: int = 20  # steps without a smaller failure before a chain stops
    separation: float = 1.0  # failures closer than this belong to one region
    region_window: float = 2.0  # regions kept: β within this of the smallest

    def max_rollouts(self, grad_cost: float = 3.0) -> float:
        """An upper bound on the rollout-equivalents of `falsify` with these options."""
        kept = int(round(self.level_size * _P0))
        return (
            1
            + self.screen
            + (self.level_size + self.levels * (self.level_size - kept) if self.levels else 0)
            + self.restarts * (self.steps * grad_cost + 1)
            + self.refine_chains * self.refine_moves * self.refine_steps
        )


class Regions(NamedTuple):
    """The distinct failure regions found, sorted by β.

    Attributes:
        z: (K, D) each region's smallest failure found.
        beta: (K,) their norms.
        g: (K,) their margins (≤ 0).
        counts: (K,) the evaluated failures nearest to each (every failure counted once).
        refined: (K,) whether the region's point came out of a refinement chain.
    """

    z: np.ndarray
    beta: np.ndarray
    g: np.ndarray
    counts: np.ndarray
    refined: np.ndarray


class Falsification(NamedTuple):
    """The result of `falsify`.

    Attributes:
        z: (D,) the most likely failure found (NaN if none was found).
        beta: ‖z‖ (inf if none).
        form_p: Φ(−β).
        g: g(z) (≤ 0 when found).
        found: whether any evaluated sample failed.
        rollouts: rollout-equivalents spent (one value-and-gradient row counts `grad_cost`;
            candidates passed in cost nothing).
        evaluated: the samples whose g was evaluated (candidates included).
        failures: how many of them failed.
        nominal_fails: whether z = 0 fails (then β = 0 and nothing else ran).
        screen_p: the screen's estimate of P(g ≤ 0) (self-normalised importance weights for
            its own inflated screen; the failing fraction of candidates, taken as N(0, I)
            draws); NaN without a screen.
        warning: "" or why Φ(−β) means nothing here (the evidence says p > 0.5).
        regions: `Regions`.
        restarts_z: (R, D) each gradient restart's best failure (NaN rows where it found none).
        restarts_beta: (R,) their norms (inf where none).
        history_g, history_norm: (steps, R) g and ‖z‖ of every gradient iterate.
        refine_norm: (refine_steps, K) each chain's ‖z‖ after each step (NaN once stopped).
    """

    z: np.ndarray
    beta: float
    form_p: float
    g: float
    found: bool
    rollouts: float
    evaluated: int
    failures: int
    nominal_fails: bool
    screen_p: float
    warning: str
    regions: Regions
    restarts_z: np.ndarray
    restarts_beta: np.ndarray
    history_g: np.ndarray
    history_norm: np.ndarray
    refine_norm: np.ndarray


class _Pool:
    """Every evaluated failure (z, g) and the count of evaluations."""

    def __init__(self, d: int):
        self.z: list[np.ndarray] = [np.zeros((0, d))]
        self.g: list[np.ndarray] = [np.zeros(0)]
        self.evaluated = 0

    def add(self, z, g) -> None:
        f = g <= 0
        self.evaluated += len(g)
        if f.any():
            self.z.append(np.asarray(z, np.float64)[f])
            self.g.append(np.asarray(g, np.float64)[f])

    def arrays(self):
        z, g = np.concatenate(self.z), np.concatenate(self.g)
        order = np.argsort(np.linalg.norm(z, axis=1), kind="stable")
        return z[order], g[order]


def falsify(ls: LimitState, key, options: FalsifyOptions = FalsifyOptions(), *, candidates=None) -> Falsification:
    """Search for the most likely failure of `ls`, and every distinct failure region found.

    Args:
        ls: the `LimitState` (needs `value_and_grad` when options.restarts > 0).
        key: a JAX PRNG key (the screen, the restarts' starts, the refinement's moves).
        options: `FalsifyOptions`.
        candidates: optional already-evaluated samples (z (M, D), g (M,)), used as the
            screen instead of drawing one (they cost no rollouts; their failures count).

    Returns:
        `Falsification`.

    Example:
        >>> from dubins_jax.rare_events import linear_limit_state
        >>> res = falsify(linear_limit_state(4.0, 3), jax.random.PRNGKey(0))
        >>> round(res.beta, 3)   # z* = (4, 0, 0)
        4.0
    """
    o = options
    r, d = int(o.restarts), int(ls.dim)
    if r and ls.value_and_grad is None:
        raise ValueError(f"limit state {ls.name!r} has no gradient: falsify needs one (or restarts=0)")
    gen = rng(key)
    k_screen, k_start, k_refine, k_levels = (np.random.default_rng(s) for s in gen.integers(0, 2**63, 4))
    pool = _Pool(d)
    g0 = float(ls.g(np.zeros((1, d)))[0])
    pool.add(np.zeros((1, d)), np.array([g0]))
    rollouts = 1.0
    if g0 <= 0:
        return _nominal_failure(d, g0, r, o)
    # 2. the screen
    screen_p = math.nan
    if candidates is not None:
        zs, gs = (np.asarray(a, np.float64) for a in candidates)
        if zs.ndim != 2 or zs.shape[1] != d or gs.shape != (zs.shape[0],):
            raise ValueError(f"candidates: need z (M, {d}) and g (M,), got {zs.shape} and {gs.shape}")
        screen_p = float(np.mean(gs <= 0)) if len(gs) else math.nan
    elif o.screen:
        zs = o.screen_scale * k_screen.standard_normal((int(o.screen), d))
        gs = ls.g(zs)
        rollouts += len(gs)
        screen_p = _weighted_fraction(zs, gs, o.screen_scale)
    else:
        zs, gs = np.zeros((0, d)), np.zeros(0)
    pool.add(zs, gs)
    if o.levels and o.level_size:
        rollouts += _levels(ls, o, k_levels, pool, d)
    # 3. gradient restarts
    hist_g, hist_n = np.zeros((o.steps, r)), np.zeros((o.steps, r))
    best_z, best_n = np.full((r, d), np.nan), np.full(r, np.inf)
    if r:
        z = _starts(zs, gs, r, o, k_start, d)
        rollouts += _gradient(ls, z, o, pool, hist_g, hist_n, best_z, best_n)
    # 4. refinement from the smallest failure of each region found so far
    fz, fg = pool.arrays()
    seeds = _regions(fz, fg, o)
    # the chains go round the regions, best first: a region with several chains gets several
    # tries at the sheets between its samples and the origin
    # tries at the sheets between its samples and the origin; a second round starts afresh
    # (new step sizes) from the regions the first one reached
    k = int(o.refine_chains) if len(seeds.beta) else 0
    half = o.refine_steps // 2
    refine_norm = np.full((o.refine_steps, k), np.nan)
    ends = np.zeros((0, d))
    for lo, hi in ((0, half), (half, o.refine_steps)):
        pick = np.arange(k) % max(1, len(seeds.beta))
        if not (k and hi > lo and o.refine_moves):
            break
        step_o = o._replace(refine_steps=hi - lo)
        out, _, spent = _refine(ls, seeds.z[pick], seeds.g[pick], step_o, k_refine, pool, refine_norm[lo:hi])
        rollouts += spent
        ends = np.concatenate([ends, out])
        fz, fg = pool.arrays()
        seeds = _regions(fz, fg, o, ends=ends, anchors=ends)
    fz, fg = pool.arrays()
    anchors = np.concatenate([ends, best_z[np.isfinite(best_n)]])
    regions = _regions(fz, fg, o, ends=ends, anchors=anchors)
    found = len(fg) > 0
    beta = float(regions.beta[0]) if found else math.inf
    warning = ""
    if screen_p > 0.5:
        warning = (
            f"the screen's estimate of the failure probability is {screen_p:.2f} (> 0.5): failure is "
            "the typical outcome, and Phi(-beta) says nothing about it"
        )
    return Falsification(
        z=regions.z[0] if found else np.full(d, np.nan),
        beta=beta,
        form_p=normal_sf(beta) if found else 0.0,
        g=float(regions.g[0]) if found else math.nan,
        found=found,
        rollouts=rollouts,
        evaluated=pool.evaluated,
        failures=len(fg),
        nominal_fails=False,
        screen_p=screen_p,
        warning=warning,
        regions=regions,
        restarts_z=best_z,
        restarts_beta=best_n,
        history_g=hist_g,
        history_norm=hist_n,
        refine_norm=refine_norm,
    )


def _nominal_failure(d: int, g0: float, r: int, o: FalsifyOptions) -> Falsification:
    zero = np.zeros((1, d))
    return Falsification(
        z=zero[0],
        beta=0.0,
        form_p=0.5,
        g=g0,
        found=True,
        rollouts=1.0,
        evaluated=1,
        failures=1,
        nominal_fails=True,
        screen_p=math.nan,
        warning="the nominal (z = 0) fails: failure is the typical outcome, and Phi(-beta) says nothing about it",
        regions=Regions(zero, np.zeros(1), np.array([g0]), np.ones(1, np.int64), np.zeros(1, bool)),
        restarts_z=np.full((r, d), np.nan),
        restarts_beta=np.full(r, np.inf),
        history_g=np.zeros((0, r)),
        history_norm=np.zeros((0, r)),
        refine_norm=np.zeros((0, 0)),
    )


def _weighted_fraction(z, g, scale: float) -> float:
    """P(g ≤ 0) under N(0, I) from samples of scale·N(0, I): self-normalised weights
    φ(z)/q(z) ∝ exp(−‖z‖²(1 − 1/scale²)/2), in logs (D may be large)."""
    if not len(g):
        return math.nan
    log_w = -0.5 * np.sum(z * z, axis=1) * (1.0 - 1.0 / scale**2)
    w = np.exp(log_w - log_w.max())
    return float(np.sum(w * (g <= 0)) / np.sum(w))


def _distinct(z, separation: float, limit: int | None = None) -> np.ndarray:
    """Indices of the rows of z (sorted by ‖z‖) kept greedily, each at least `separation`
    from every kept one; only the first `limit` of them when given (the same as the first
    `limit` of all: a row is kept or not by the rows kept before it)."""
    kept: list[int] = []
    for i in range(len(z)):
        if limit is not None and len(kept) >= limit:
            break
        if all(np.linalg.norm(z[i] - z[j]) >= separation for j in kept):
            kept.append(i)
    return np.asarray(kept, np.int64)


def _starts(zs, gs, r: int, o: FalsifyOptions, gen, d: int):
    """R starts: half from the screen (its distinct failures, up to a quarter of R, then its
    samples of smallest g), the rest init_scale·N(0, I) draws. The screen's starts reach
    basins behind discontinuities; the plain draws start near the origin, where an inflated
    screen in many dimensions (‖z‖ ≈ 2.5·√D) never is."""
    failed = gs <= 0  # distinct starts, the nearest-to-failing first (separation apart)
    fz = zs[failed][np.argsort(np.linalg.norm(zs[failed], axis=1), kind="stable")]
    take = fz[_distinct(fz, o.separation, (r + 3) // 4)]
    near = zs[~failed][np.argsort(gs[~failed], kind="stable")]
    rest = near[_distinct(near[: 64 * r], o.separation, max(0, (r + 1) // 2 - len(take)))]
    z = np.concatenate([take, rest])
    return np.concatenate([z, o.init_scale * gen.standard_normal((r - len(z), d))])


def _levels(ls, o: FalsifyOptions, gen, pool, d: int) -> float:
    """Conditional levels (as in subset simulation, Au & Beck 2001): N = level_size samples of
    N(0, I), then, while fewer than a tenth of the level fail, the tenth of smallest g seed
    pCN chains (z' = ρz + √(1 − ρ²)ξ, kept where g ≤ γ, the level's tenth quantile) that refill
    the level conditioned on g ≤ γ. The failures they reach are spread over the failure set as
    φ weighs it, so that a region that holds much of p but that no screen sample lands in
    is reached through the levels above it. Returns the evaluations spent."""
    n = int(o.level_size)
    keep = max(1, int(round(n * _P0)))
    z = gen.standard_normal((n, d))
    g = ls.g(z)
    pool.add(z, g)
    spent, sigma = float(n), 0.6
    for _ in range(int(o.levels)):
        if np.sum(g <= 0) >= keep:
            break
        order = np.argsort(g, kind="stable")[:keep]
        gamma = max(0.0, float(g[order[-1]]))
        cz, cg = z[order], g[order]
        out_z, out_g = [cz], [cg]
        for _step in range(n // keep - 1):
            rho = math.sqrt(max(0.0, 1.0 - sigma**2))
            y = rho * cz + sigma * gen.standard_normal(cz.shape)
            gy = ls.g(y)
            spent += len(gy)
            pool.add(y, gy)
            ok = gy <= gamma
            cz, cg = np.where(ok[:, None], y, cz), np.where(ok, gy, cg)
            out_z.append(cz)
            out_g.append(cg)
            sigma = float(np.clip(sigma * math.exp(ok.mean() - 0.44), 0.05, 1.0))
        z, g = np.concatenate(out_z), np.concatenate(out_g)
    return spent


def _gradient(ls, z, o: FalsifyOptions, pool, hist_g, hist_n, best_z, best_n) -> float:
    """The augmented-Lagrangian restarts (filling the histories and bests); their cost."""
    r = z.shape[0]
    # a decaying rate settles each restart onto the boundary instead of circling it
    opt = optax.adam(optax.cosine_decay_schedule(o.learning_rate, o.steps, alpha=0.05))
    state = opt.init(jnp.asarray(z))
    lam, mu, spent = np.zeros(r), float(o.mu0), 0.0
    update = jax.jit(opt.update)

    def keep(z, g):
        pool.add(z, g)
        norm = np.linalg.norm(z, axis=1)
        better = (g <= 0) & (norm < best_n)
        best_z[better], best_n[better] = z[better], norm[better]
        return norm

    for it in range(o.steps):
        g, dg = ls.value_and_grad(z)
        spent += ls.grad_cost * r
        hist_g[it], hist_n[it] = g, keep(z, g)
        c = g + o.epsilon
        grad = z + np.maximum(0.0, lam + mu * c)[:, None] * dg
        upd, state = update(jnp.asarray(grad), state)
        z = z + np.asarray(upd, np.float64)
        if (it + 1) % o.inner == 0:
            lam = np.maximum(0.0, lam + mu * c)
            mu = min(mu * o.mu_growth, o.mu_max)
    keep(z, ls.g(z))  # the last iterate too
    return spent + r


def _refine(ls, x, gx, o: FalsifyOptions, gen, pool, norms):
    """K batched chains from the failures x (K, D), each moving to the smallest of its P
    proposals that fails and is smaller than its current point. Half the proposals are local,
    x + σ A ξ/√D (ξ ~ N(0, I)): A (det 1) narrows by (1 − C_NEG) along each ξ that left the
    failure set and widens by (1 + C_POS) along each that stayed in it, and σ grows when more
    than a fifth of them succeed and shrinks otherwise, so a chain converges onto a thin
    band's nearest point. The other half hop, (1 − s/‖x‖) x + s ξ/√D with s log-uniform in
    [hop/10, 3·hop]: a failure set made of many thin sheets close together (a trajectory that
    switches between nearby outcomes) is left by every local move but crossed by a hop. A
    chain stops after `refine_patience` steps without a success.
    Returns the chains' ends (K, D), their g (K,) and the evaluations spent."""
    k, d = x.shape
    p = max(1, int(o.refine_moves))
    p_hop = p // 2
    x, gx = x.copy(), gx.copy()
    fx = np.linalg.norm(x, axis=1)
    sigma = np.full(k, float(o.refine_sigma))
    idle = np.zeros(k, np.int64)
    a = np.repeat(np.eye(d)[None], k, axis=0) if d <= _ADAPT_MAX_DIM else None
    root_d = math.sqrt(d)
    spent = 0
    for it in range(o.refine_steps):
        live = np.flatnonzero(idle < o.refine_patience)
        if not len(live):
            break
        n = len(live)
        xi = gen.standard_normal((n, p, d))
        local = xi[:, : p - p_hop]
        step = np.einsum("kij,kpj->kpi", a[live], local) if a is not None else local
        y_loc = x[live, None, :] + sigma[live, None, None] * step / root_d
        s = o.refine_hop * np.exp(gen.uniform(math.log(0.1), math.log(3.0), (n, p_hop)))
        shrink = 1.0 - s / np.maximum(fx[live, None], 1e-12)
        y_hop = shrink[..., None] * x[live, None, :] + s[..., None] * xi[:, p - p_hop :] / root_d
        y = np.concatenate([y_loc, y_hop], axis=1)
        g = ls.g(y.reshape(-1, d)).reshape(n, p)
        spent += g.size
        pool.add(y.reshape(-1, d), g.ravel())
        ny = np.linalg.norm(y, axis=2)
        ok = (g <= 0) & (ny < fx[live, None])
        for j, c in enumerate(live):
            if a is not None:
                for q in range(p - p_hop):  # narrower out of the failure set, wider along it
                    a[c] = _rank_one(a[c], local[j, q], C_POS if g[j, q] <= 0 else -C_NEG)
            if ok[j].any():
                q = int(np.argmin(np.where(ok[j], ny[j], np.inf)))
                x[c], gx[c], fx[c] = y[j, q], g[j, q], ny[j, q]
        idle[live] = np.where(ok.any(axis=1), 0, idle[live] + 1)
        rate = ok[:, : p - p_hop].mean(axis=1)
        sigma[live] *= np.exp(0.75 * (rate - 0.2) / 0.8)
        norms[it, live] = fx[live]
    return x, gx, spent


def _rank_one(a, xi, c: float):
    """A (I + c u uᵀ) with u = ξ/‖ξ‖, rescaled to det 1 (det(I + c u uᵀ) = 1 + c)."""
    u = xi / np.linalg.norm(xi)
    return (a + c * np.outer(a @ u, u)) / (1.0 + c) ** (1.0 / len(u))


def _components(z, separation: float) -> np.ndarray:
    """Labels of the connected components of the graph linking rows of z (S, D) closer than
    `separation` (single linkage): hook each label onto the smallest among its neighbours',
    then jump pointers, until nothing changes (a few rounds)."""
    n = len(z)
    sq = np.sum(z * z, axis=1)
    near = (sq[:, None] + sq[None, :] - 2.0 * (z @ z.T)) < separation**2
    lab = np.arange(n)
    small = np.min_scalar_type(n)  # labels are <= n: the S × S minimum in 1-2 bytes a label, not 8
    while True:
        m = np.where(near, lab.astype(small)[None, :], small.type(n)).min(axis=1).astype(lab.dtype)
        new = lab.copy()
        np.minimum.at(new, lab, m)
        new = np.minimum(new, m)
        while not np.array_equal(new[new], new):
            new = new[new]
        if np.array_equal(new, lab):
            return lab
        lab = new


def _regions(fz, fg, o: FalsifyOptions, ends=None, anchors=None) -> Regions:
    """The distinct regions of the failures fz (S, D) (sorted by ‖z‖): the connected
    components of failures closer than `separation` to one another (single linkage), each
    represented by its smallest failure, so that a sliver walked by a chain is one region
    however far apart its first samples lay.

    With `anchors` (the refinement's ends `ends` and the restarts' bests, (A, D)), only the
    components that hold an anchor or the best failure are regions: the basins that a local
    search explored (a lone screen sample far out, or any sample in many dimensions where
    samples lie far apart, is no region of its own). Only the `_LINK_MAX` smallest failures
    are linked (the matrix is S × S); a further one counts in its nearest region if within
    `separation`. Regions whose β exceeds the smallest by more than `region_window` are
    dropped (their density is below e^{−β·window} of the first's)."""
    d, separation = fz.shape[1], o.separation
    if not len(fg):
        e = np.zeros(0)
        return Regions(np.zeros((0, d)), e, e, np.zeros(0, np.int64), np.zeros(0, bool))
    head = fz[:_LINK_MAX]
    lab = _components(head, separation)
    ids, first, counts = np.unique(lab, return_index=True, return_counts=True)
    if len(fz) > _LINK_MAX:
        reps = head[first]
        dist = np.linalg.norm(fz[_LINK_MAX:, None, :] - reps[None], axis=2)
        j = np.argmin(dist, axis=1)
        counts = counts + np.bincount(j[dist[np.arange(len(j)), j] < separation], minlength=len(ids))

    def holding(points):
        """Which components hold one of `points` (each is itself an evaluated failure)."""
        mask = np.zeros(len(ids), bool)
        if points is not None and len(points):
            at = np.argmin(np.linalg.norm(points[:, None, :] - head[None], axis=2), axis=1)
            mask[np.searchsorted(ids, lab[at])] = True
        return mask

    refined = holding(ends)
    keep = np.ones(len(ids), bool) if anchors is None else holding(anchors) | refined
    keep[np.searchsorted(ids, lab[0])] = True  # the best failure's region, always
    order = np.argsort(first, kind="stable")  # fz is sorted by norm, so `first` is too
    order = order[keep[order]]
    first, counts, refined = first[order], counts[order], refined[order]
    beta = np.linalg.norm(head[first], axis=1)
    w = beta <= beta[0] + o.region_window
    return Regions(head[first][w], beta[w], fg[first][w], counts[w], refined[w])


def design_points(res: Falsification, separation: float = 1.0, beta_window: float = 1.5):
    """The distinct failure modes among the regions: (K, D) points sorted by ‖z‖, each at
    least `separation` from the kept ones and within `beta_window` of the smallest β (modes
    further out weigh less than e^{−β·window} relative to the first, at most)."""
    reg = res.regions
    if not len(reg.beta):
        return np.zeros((0, res.z.shape[0]))
    pts = reg.z[reg.beta <= reg.beta[0] + beta_window]
    return pts[_distinct(pts, separation)]


__all__ = ["normal_sf", "FalsifyOptions", "Regions", "Falsification", "falsify", "design_points"]
