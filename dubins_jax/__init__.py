"""dubins_jax: batched JAX rollouts, planning and statistics for the constant-speed
Dubins vehicle joining a loiter circle (a study tool built around the paper
"Underactuated Trajectory Tracking with Control Lyapunov Functions").

Public API (everything else is private or reachable through its module):
    Vehicle, step, clip_rate, wrap_angle                      (dynamics)
    Orbit, body_frame, shifted_frame, error_coordinates, ...  (frames)
    Controller, Observation                                   (controllers.contract: your own controller)
    ClfGains, kbar, loiter_clf; TrackerGains, tracking_law    (controllers)
    Reference, lookahead_target, extend_on_orbit              (reference)
    Disturbance, Features, study_keys, sample_keys, disturbed_starts  (disturbances)
    latent_layout, rollout_z, z_from_keys                     (latent: the disturbance as z ~ N(0, I))
    SimParams, rollout, rollout_jit, rollout_batch, as_params (rollout)
    Metrics                                                   (metrics)
    Plan, PlannerOptions, plan, plan_jit, plan_batch          (planning: shooting, dense, exact)
    exact_join, exact_join_batch, WORDS                       (planning.exact, float64)
    plan_starts                                               (planning.batch: any number of starts, one compilation)
    Config, load_toml, from_dict                              (config)
    load_study, StudyInputs                                   (study: a TOML config → rollout_batch's inputs)
    use_all_cores                                             (devices: the command line's one device per core)
"""
__version__ = "0.1.0"


def _interrupted_while_importing(signum, frame):
    import os
    import sys
    sys.stderr.write("\ndubins-jax: interrupted; nothing was written\n")
    sys.stderr.flush()
    os._exit(130)


def _quiet_interrupt_on_the_command_line():
    """`dubins-jax` and `python -m dubins_jax`: a Ctrl-C before `cli.main` has its own handling
    (while JAX is still being imported, seconds on a loaded machine) is one line and exit
    status 130, not Python's traceback.  It is a signal handler that exits at once, because a
    KeyboardInterrupt raised there is turned by jaxlib's initialisation into an ImportError, or
    swallowed by a garbage-collector callback, or once crashed it (SIGSEGV).  `cli.main` puts
    Python's own handler back (`_interrupts_raise`).  Imported by any other program, nothing
    changes."""
    import os
    import signal
    import sys
    orig = list(getattr(sys, "orig_argv", ()))
    by_module = "-m" in orig[:-1] and orig[orig.index("-m") + 1].split(".")[0] == __name__
    if not (by_module or os.path.basename(sys.argv[0] if sys.argv else "") == "dubins-jax"):
        return
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not when SIGINT is ignored
        signal.signal(signal.SIGINT, _interrupted_while_importing)


def _interrupts_raise():
    """Ctrl-C raises KeyboardInterrupt again (from `cli.main`, once the imports are done)."""
    import signal
    if signal.getsignal(signal.SIGINT) is _interrupted_while_importing:
        signal.signal(signal.SIGINT, signal.default_int_handler)


_quiet_interrupt_on_the_command_line()

from .dynamics import Vehicle, clip_rate, step, wrap_angle
from .frames import (Orbit, body_frame, error_coordinates, from_shifted_frame, orbit_distance,
                     orbit_pose, shifted_frame, tangent_heading_error)
from .controllers import (CONTROLLERS, ClfGains, Controller, Observation, TrackerGains, escape_time, kbar, loiter_clf,
                          lyapunov, lyapunov_rate, open_loop, tracking_law)
from .reference import Reference, extend_on_orbit, lookahead_init, lookahead_target
from .disturbances import Disturbance, Features, disturbed_starts, sample_keys, study_keys
from .metrics import Metrics
from .rollout import Rollout, SimParams, as_params, dummy_reference, rollout, rollout_batch, rollout_jit
from .planning import (WORDS, Plan, PlannerOptions, exact_join, exact_join_batch, plan, plan_batch, plan_jit,
                       plan_starts)
from .latent import latent_layout, rollout_z, z_from_keys
from .config import Config, ConfigError, from_dict, load_toml
from .study import StudyInputs, load_study
from .devices import use_all_cores

__all__ = [
    "Vehicle", "clip_rate", "step", "wrap_angle",
    "Orbit", "body_frame", "error_coordinates", "from_shifted_frame", "orbit_distance",
    "orbit_pose", "shifted_frame", "tangent_heading_error",
    "CONTROLLERS", "Controller", "Observation", "ClfGains", "TrackerGains", "escape_time", "kbar", "loiter_clf", "lyapunov",
    "lyapunov_rate", "open_loop", "tracking_law",
    "Reference", "extend_on_orbit", "lookahead_init", "lookahead_target",
    "Disturbance", "Features", "latent_layout", "rollout_z", "z_from_keys", "disturbed_starts", "sample_keys", "study_keys",
    "Metrics", "Rollout", "SimParams", "as_params", "dummy_reference", "rollout",
    "rollout_batch", "rollout_jit",
    "Plan", "PlannerOptions", "plan", "plan_batch", "plan_jit", "WORDS", "exact_join",
    "exact_join_batch", "plan_starts",
    "Config", "ConfigError", "from_dict", "load_toml",
    "StudyInputs", "load_study",
    "use_all_cores",
]
