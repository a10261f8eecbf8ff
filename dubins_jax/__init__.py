"""dubins_jax: batched JAX rollouts, planning and statistics for the constant-speed
Dubins vehicle joining a loiter circle (a study tool built around the paper
"Underactuated Trajectory Tracking with Control Lyapunov Functions").

Public API (everything else is private or reachable through its module):
    Vehicle, step, clip_rate, wrap_angle                      (dynamics)
    Orbit, body_frame, shifted_frame, error_coordinates, ...  (frames)
    Controller, Observation, BUILTINS, resolve                (controllers: the one contract, the built-ins)
    ClfGains, kbar, loiter_clf; TrackerGains, tracking_law    (controllers)
    Reference, lookahead_target, extend_on_orbit              (reference)
    Disturbance, Features, study_keys, sample_keys, disturbed_starts  (disturbances)
    latent_layout, rollout_z, z_from_keys                     (latent: the disturbance as z ~ N(0, I))
    SimParams, rollout, rollout_jit, rollout_batch, as_params (closed_loop)
    Metrics                                                   (metrics)
    Plan, PlannerOptions, plan, plan_jit, plan_batch          (planning: shooting, dense, exact)
    exact_join, exact_join_batch, WORDS                       (planning.exact, float64)
    plan_starts                                               (planning.batch: any number of starts, one compilation)
    Config, load_toml, from_dict                              (config)
    load_study, StudyInputs                                   (study: a TOML config → rollout_batch's inputs)
    basin, BasinMaps                                          (basins: capture maps over a grid of starts)
    use_all_cores                                             (devices: the command line's one device per core)
"""

# `import dubins_jax` imports nothing and changes nothing (no signal handler, no JAX): every
# name below is imported from its module on first use (PEP 562).  Python imports this file
# before any submodule, `dubins_jax.cli.app` included, so it must stay this light for the
# command line to handle a Ctrl-C from its first import of JAX (see `cli.signals`); and a
# program using one module pays for that one only.
import importlib

# module -> the names it gives the package
_EXPORTS = {
    "dynamics": ("Vehicle", "clip_rate", "step", "wrap_angle"),
    "frames": (
        "Orbit",
        "body_frame",
        "error_coordinates",
        "from_shifted_frame",
        "orbit_distance",
        "orbit_pose",
        "shifted_frame",
        "tangent_heading_error",
    ),
    "controllers": (
        "BUILTINS",
        "CONTROLLERS",
        "resolve",
        "ClfGains",
        "Controller",
        "ControllerError",
        "Observation",
        "TrackerGains",
        "escape_time",
        "kbar",
        "loiter_clf",
        "lyapunov",
        "lyapunov_rate",
        "open_loop",
        "tracking_law",
    ),
    "reference": ("Reference", "extend_on_orbit", "lookahead_init", "lookahead_target"),
    "disturbances": ("Disturbance", "Features", "disturbed_starts", "sample_keys", "study_keys"),
    "metrics": ("Metrics",),
    "closed_loop": ("Rollout", "SimParams", "as_params", "dummy_reference", "rollout", "rollout_batch", "rollout_jit"),
    "planning": (
        "WORDS",
        "Plan",
        "PlannerOptions",
        "exact_join",
        "exact_join_batch",
        "plan",
        "plan_batch",
        "plan_jit",
        "plan_starts",
    ),
    "latent": ("latent_layout", "rollout_z", "z_from_keys"),
    "config": ("Config", "ConfigError", "from_dict", "load_toml"),
    "study": ("StudyInputs", "load_study"),
    "basins": ("BasinMaps", "basin"),
    "devices": ("use_all_cores",),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}


def __getattr__(name):
    if name == "__version__":  # written in pyproject.toml alone, read from the installed metadata
        from importlib.metadata import PackageNotFoundError, version

        try:
            value = version("dubins_jax")
        except PackageNotFoundError:  # run from a source tree that was never installed
            value = "unknown"
    elif name in _MODULE_OF:
        value = getattr(importlib.import_module(f".{_MODULE_OF[name]}", __name__), name)
    else:
        try:  # a submodule, as `dubins_jax.study` after `import dubins_jax`
            value = importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as err:
            if err.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))


__all__ = [name for names in _EXPORTS.values() for name in names]
