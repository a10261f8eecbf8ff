"""Controllers, one file per law, all of them values of the one `Controller` contract.

Every built-in returns an already clipped yaw rate, and is registered by name in
`BUILTINS` (see `registry`); a user's controller is built with the same constructor.

    name          law                                            file
    clf           loiter CLF k̄(x̄)                                clf.py
    open_loop     replay of the plan                              plan_replay.py
    mclf          Kanayama tracking + lookahead (corrected sign)  tracking.py
    mclf_paper    the same with the paper's printed sign          tracking.py
    tvlqr         time-varying LQR about the plan                 tvlqr.py
    vector_field  Nelson et al. orbit vector field (no plan)      vector_field.py
    pure_pursuit  pure pursuit of the plan at distance L          pure_pursuit.py
    kanayama_v    Kanayama's full law v, ω on the time-indexed    tracking.py
                  plan (needs speed authority to use v)
"""

from .clf import CLF, ClfGains, escape_time, kbar, loiter_clf, lyapunov, lyapunov_rate, top_rate
from .contract import (
    Controller,
    ControllerError,
    Observation,
    check_controller,
    check_gains,
    checked_act,
    no_carry,
    no_lag,
    time_lag,
)
from .plan_replay import OPEN_LOOP, open_loop
from .pure_pursuit import PURE_PURSUIT, PurePursuitGains, pure_pursuit_law, pursuit_target
from .registry import BUILTINS, identity, import_controller, resolve
from .tracking import (
    CORRECTED,
    KANAYAMA_V,
    MCLF,
    MCLF_PAPER,
    PAPER,
    KanayamaGains,
    TrackerGains,
    kanayama_speed,
    tracking_law,
)
from .tvlqr import TVLQR, TvlqrGains, riccati_gains, tvlqr_gains, tvlqr_law
from .vector_field import VECTOR_FIELD, VectorFieldGains, vector_field_law

CONTROLLERS = BUILTINS  # the name of the registry in 0.1; the same read-only mapping

__all__ = [
    "BUILTINS",
    "CONTROLLERS",
    "Controller",
    "ControllerError",
    "Observation",
    "check_controller",
    "check_gains",
    "checked_act",
    "identity",
    "import_controller",
    "no_carry",
    "no_lag",
    "resolve",
    "time_lag",
    "CLF",
    "OPEN_LOOP",
    "MCLF",
    "MCLF_PAPER",
    "TVLQR",
    "VECTOR_FIELD",
    "PURE_PURSUIT",
    "KANAYAMA_V",
    "ClfGains",
    "TrackerGains",
    "KanayamaGains",
    "TvlqrGains",
    "VectorFieldGains",
    "PurePursuitGains",
    "CORRECTED",
    "PAPER",
    "kbar",
    "loiter_clf",
    "lyapunov",
    "lyapunov_rate",
    "escape_time",
    "top_rate",
    "open_loop",
    "tracking_law",
    "kanayama_speed",
    "riccati_gains",
    "tvlqr_gains",
    "tvlqr_law",
    "vector_field_law",
    "pure_pursuit_law",
    "pursuit_target",
]
