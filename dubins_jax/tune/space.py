"""The parameter box of a tuning run and its range-respecting reparameterisation.

Notation: P tuned keys; z ∈ ℝ^P the unconstrained variables the optimiser moves; θ ∈ box
the gains they stand for, one per key, shape (P,).

Every key maps ℝ onto its box through a sigmoid, so no z, however large, proposes a value
outside the key's documented valid range (config.validate):

    interval key (clf.a ∈ [−u_max, u_top)):  θ = lo + (hi − lo) σ(z)
    positive key (ε, K_y, K_θ, closeness…):  θ = exp(log lo + (log hi − log lo) σ(z))

A positive key's box is a decade either side of the config's value (log-uniform: a gain is
searched by its order of magnitude); clf.a's box is its whole valid range, less 0.1% at the
open top end so that a float32 σ(z) that rounds to 1 still gives a < u_top.  Random search
draws σ(z) uniformly in (0, 1), i.e. uniformly over the same box.

Keys whose only effect is through a comparison (tracker.closeness, in the tracker's
`distance < closeness` switch) have a zero pathwise derivative almost everywhere; they are
marked `pathwise=False` and the search estimates their component by a central difference
of the smooth objective on the same batch (see `search`).  Integer keys
(tracker.lookahead) are refused: sweep them (`dubins-jax sweep`) around a tuned run.

A user controller ('module:attr' in `controllers`, see `controllers.contract`) is tuned
through its scalar gains, keys gains.NAME.FIELD (NAME its attribute): they have no
documented range, so each gets a decade either side of its value, with its sign kept (a
gain of 0 is refused: it gives the box no scale).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..config import ConfigError, group_name, user_controllers


class KeySpec(NamedTuple):
    """A tunable configuration key.

    Attributes:
        section, field: where it lives in the `Config` (`field` is also its name in the gains
            of each built-in that reads it).
        controllers: the built-in controllers that read it (their `SimParams.gains[name].field`).
        kind: "interval" (clf.a) or "positive".
        pathwise: False when its derivative through the rollout is 0 almost everywhere.
    """

    section: str
    field: str
    controllers: tuple
    kind: str = "positive"
    pathwise: bool = True


_TRACKERS = ("mclf", "mclf_paper")
TUNABLE = {
    "clf.a": KeySpec("clf", "a", ("clf",), kind="interval"),
    "clf.eps": KeySpec("clf", "eps", ("clf",)),
    "tracker.k_y": KeySpec("tracker", "k_y", _TRACKERS + ("kanayama_v",)),
    "tracker.k_theta": KeySpec("tracker", "k_theta", _TRACKERS + ("kanayama_v",)),
    "tracker.closeness": KeySpec("tracker", "closeness", _TRACKERS, pathwise=False),
    "vector_field.k_orbit": KeySpec("vector_field", "k_orbit", ("vector_field",)),
    "vector_field.k_chi": KeySpec("vector_field", "k_chi", ("vector_field",)),
    "kanayama.k_x": KeySpec("kanayama", "k_x", ("kanayama_v",)),
    "tvlqr.r": KeySpec("tvlqr", "r", ("tvlqr",)),
}
# Keys a user may name that cannot be tuned here, and why (one line each).
REFUSED = {
    "tracker.lookahead": "an integer (reference steps), which a gradient cannot move; tune the other "
    'gains at a fixed lookahead and sweep it (dubins-jax sweep, "tracker.lookahead" '
    "in [grid])",
    "tracker.window": "an integer search width (a speed setting, not a gain)",
    "tracker.heading_sign": "a choice ('corrected' or 'paper'), not a number",
    "pure_pursuit.distance": "its range depends on tracker.window and dt and it acts through a discrete "
    "aim-point search; sweep it instead",
}
DECADES = 1.0  # a positive key's box: [x0 / 10^DECADES, x0 · 10^DECADES]
_TOP_MARGIN = 1e-3  # of the width of an interval box, kept off its open top end
_Z_LIMIT = 15.0  # |z| beyond this changes nothing (σ(15) = 1 − 3e-7, still < 1 in float32)


class Space(NamedTuple):
    """The box of a tuning run (plain Python floats: a static description).

    Attributes:
        keys: P dotted config keys.
        kinds: P "interval" / "positive" / "negative" (a user's gain with a negative default).
        lo, hi: P box bounds (hi of an interval key already pulled in off its open end).
        default: P the config's values (inside the box).
        pathwise: P flags: whether the search differentiates through the rollouts for this
            key (see `KeySpec`; all False with the "difference" estimator).
    """

    keys: tuple
    kinds: tuple
    lo: tuple
    hi: tuple
    default: tuple
    pathwise: tuple

    def to_values(self, z):
        """θ (P,) from z (P,): the sigmoid map of the module docstring (jnp; differentiable)."""
        t = jax.nn.sigmoid(jnp.clip(z, -_Z_LIMIT, _Z_LIMIT))
        return jnp.stack(
            [_from_unit(t[i], kind, lo, hi) for i, (kind, lo, hi) in enumerate(zip(self.kinds, self.lo, self.hi))]
        )

    def to_z(self, values):
        """z (P,) of values θ (P,) inside the box (NumPy floats; the inverse of `to_values`)."""
        out = []
        for v, kind, lo, hi in zip(values, self.kinds, self.lo, self.hi):
            t = (v - lo) / (hi - lo) if kind == "interval" else math.log(v / lo) / math.log(hi / lo)  # any sign
            t = min(max(t, 1e-4), 1 - 1e-4)
            out.append(math.log(t / (1 - t)))
        return tuple(out)

    def from_unit(self, t):
        """θ (…, P) from points t (…, P) of the unit cube (random search's uniform draws)."""
        return jnp.stack(
            [_from_unit(t[..., i], kind, lo, hi) for i, (kind, lo, hi) in enumerate(zip(self.kinds, self.lo, self.hi))],
            axis=-1,
        )

    def describe(self) -> list:
        """One line per key: its box and default."""
        return [
            f"{k} in [{lo:.4g}, {hi:.4g}]{' (log scale)' if kind != 'interval' else ''}, default {d:.4g}"
            for k, kind, lo, hi, d in zip(self.keys, self.kinds, self.lo, self.hi, self.default)
        ]


def _from_unit(t, kind, lo, hi):
    if kind == "interval":
        return lo + (hi - lo) * t
    sign = -1.0 if kind == "negative" else 1.0  # a negative key: the same map on |θ|
    return sign * jnp.exp(math.log(abs(lo)) + (math.log(abs(hi)) - math.log(abs(lo))) * t)


def _user_key(key: str):
    """(NAME, FIELD) of a user controller's key gains.NAME.FIELD, else None."""
    parts = key.split(".")
    return (parts[1], parts[2]) if len(parts) == 3 and parts[0] == "gains" else None


def _gain(gains, field):
    return gains[field] if isinstance(gains, dict) else getattr(gains, field)


def _set_gain(gains, field, value):
    return {**gains, field: value} if isinstance(gains, dict) else gains._replace(**{field: value})


def with_values(params, space: Space, values):
    """`params` (a `SimParams`) with the tuned fields replaced by `values` (P,), cast to the
    dtype of the field they replace (a user controller's gain in `params.gains[NAME]`)."""
    gains = dict(params.gains)
    for i, key in enumerate(space.keys):
        user = _user_key(key)
        if user:
            targets = [user]
        else:  # a built-in's key: the same field of every built-in that reads it
            spec = TUNABLE[key]
            targets = [(name, spec.field) for name in spec.controllers if name in gains]
        for name, field in targets:
            old = _gain(gains[name], field)
            gains[name] = _set_gain(gains[name], field, jnp.asarray(values[i], jnp.result_type(old)))
    return params._replace(gains=gains)


def user_gains(cfg, controller: str) -> dict:
    """FIELD → value of the scalar gains of a user controller ('module:attr' entry of
    `cfg.controllers`), with the config's [gains.NAME] applied; {} for a built-in."""
    if ":" not in controller:
        return {}
    gains = user_controllers(cfg)[group_name(controller)].gains
    fields = list(gains) if isinstance(gains, dict) else list(getattr(gains, "_fields", ()))
    return {
        f: float(_gain(gains, f))
        for f in fields
        if isinstance(_gain(gains, f), (int, float)) and not isinstance(_gain(gains, f), bool)
    }


def controller_keys(controller: str, cfg=None) -> list:
    """The keys `controller` reads that can be tuned (a user controller's: gains.NAME.FIELD
    of its scalar gains, which needs `cfg` to import it)."""
    if ":" in controller:
        name = controller.rpartition(":")[2]
        return [f"gains.{name}.{f}" for f in (user_gains(cfg, controller) if cfg is not None else {})]
    return [k for k, s in TUNABLE.items() if controller in s.controllers]


def parse_keys(text: str, controller: str, cfg=None) -> tuple:
    """The `--params` list (KEY,KEY,...), checked against `controller`; a bad one is a
    one-line `ConfigError` naming the flag, the value and what is allowed."""
    own = controller_keys(controller, cfg)
    allowed = f"{controller} tunes {', '.join(own)}" if own else f"{controller} has no tunable keys"
    keys = tuple(k.strip() for k in str(text).split(","))
    if not keys or any(not k for k in keys):
        raise ConfigError(f"--params = {text!r}: expected KEY,KEY,... ({allowed})")
    for k in keys:
        if k in REFUSED:
            raise ConfigError(f"--params = {text!r}: {k} cannot be tuned: it is {REFUSED[k]}")
        if k in own:
            continue
        if k not in TUNABLE:
            raise ConfigError(f"--params = {text!r}: {k} is not a tunable key ({allowed})")
        if controller not in TUNABLE[k].controllers:
            raise ConfigError(f"--params = {text!r}: {controller} does not read {k} ({allowed})")
    repeated = sorted({k for k in keys if keys.count(k) > 1})
    if repeated:
        raise ConfigError(f"--params = {text!r}: names {', '.join(repeated)} more than once")
    return keys


ESTIMATORS = ("pathwise", "difference")


def make_space(cfg, keys, estimator: str = "pathwise") -> Space:
    """The box of `keys` around the values of `cfg` (a validated `Config`).

    With estimator "difference" every key is marked non-pathwise, so that the search
    estimates every component by a central difference (see `search`)."""
    if estimator not in ESTIMATORS:
        raise ConfigError(f"--estimator = {estimator!r}: must be one of {', '.join(ESTIMATORS)}")
    kinds, lo, hi, default, pathwise = [], [], [], [], []
    for k in keys:
        user = _user_key(k)
        if user:  # a user's gain has no documented range: a decade either side, its sign kept
            x0 = _user_default(cfg, *user)  # the config's [gains.NAME] already applied
            if x0 == 0.0:
                raise ConfigError(
                    f"--params = {k}: its value is 0, which gives its box no scale; set a "
                    f"non-zero start with --set {k}=VALUE"
                )
            a, b = sorted((x0 / 10**DECADES, x0 * 10**DECADES))
            kinds.append("positive" if x0 > 0 else "negative")
            lo.append(a)
            hi.append(b)
            default.append(x0)
            pathwise.append(estimator == "pathwise")
            continue
        spec = TUNABLE[k]
        x0 = float(getattr(getattr(cfg, spec.section), spec.field))
        if spec.kind == "interval":  # clf.a: −u_max ≤ a < min(u_max, v/R)
            u_max = cfg.vehicle.speed / cfg.vehicle.turn_radius
            top = min(u_max, cfg.vehicle.speed / cfg.orbit.radius)
            a, b = -u_max, top - _TOP_MARGIN * (top + u_max)
        else:
            a, b = x0 / 10**DECADES, x0 * 10**DECADES
        kinds.append(spec.kind)
        lo.append(a)
        hi.append(b)
        default.append(min(max(x0, a), b))
        pathwise.append(spec.pathwise and estimator == "pathwise")
    return Space(tuple(keys), tuple(kinds), tuple(lo), tuple(hi), tuple(default), tuple(pathwise))


def _user_default(cfg, name, field):
    spec = next(c for c in cfg.controllers if c.rpartition(":")[2] == name)
    return user_gains(cfg, spec)[field]


def config_override(space: Space, values) -> dict:
    """{section: {field: value}} of `values` (P,), for `config.from_dict(..., base=cfg)`
    ({"gains": {NAME: {FIELD: value}}} for a user controller's gain)."""
    out: dict[str, Any] = {}
    for k, v in zip(space.keys, values):
        user = _user_key(k)
        if user:
            out.setdefault("gains", {}).setdefault(user[0], {})[user[1]] = float(v)
            continue
        spec = TUNABLE[k]
        out.setdefault(spec.section, {})[spec.field] = float(v)
    return out
