"""The registry of built-in controllers, and how any controller is found by its identity.

Every built-in is a `Controller` value defined in its own file; `BUILTINS` maps its name to
it (adding a built-in: its file, and its entry in `_REGISTERED` below).  `resolve` turns
what a user may pass (a built-in's name, a "module:attribute" string, a `Controller`) into
a `Controller`; `identity` finds the name its gains go by in `SimParams.gains`.
"""

from __future__ import annotations

import importlib
import sys
from types import MappingProxyType

from ..errors import ConfigError
from .clf import CLF
from .contract import Controller, check_controller
from .plan_replay import OPEN_LOOP
from .pure_pursuit import PURE_PURSUIT
from .tracking import KANAYAMA_V, MCLF, MCLF_PAPER
from .tvlqr import TVLQR
from .vector_field import VECTOR_FIELD

_REGISTERED = (CLF, OPEN_LOOP, MCLF, MCLF_PAPER, TVLQR, VECTOR_FIELD, PURE_PURSUIT, KANAYAMA_V)

# every built-in is named, so the keys are str (mypy sees `Controller.name`'s str | None)
BUILTINS: MappingProxyType[str, Controller] = MappingProxyType({c.name: c for c in _REGISTERED})  # type: ignore[misc]
"""Name → built-in `Controller` (read-only)."""

_IMPORTED: dict = {}  # (spec, folder) → the Controller imported for it, renamed after its attribute
_AS_WRITTEN: dict = {}  # (spec, folder) → the object itself, before the renaming


def _refuse(spec, allowed):
    raise ConfigError(f"controllers = {spec!r}: {allowed}")


def import_controller(spec: str, folder: str = "") -> Controller:
    """The `Controller` named by 'module:attribute' (the module is looked for on sys.path and
    in `folder`), renamed after its attribute: its identity.  `ConfigError` naming what is
    missing otherwise."""
    cache_key = (spec, folder)
    if cache_key in _IMPORTED:
        return _IMPORTED[cache_key]
    module_name, _, attr = spec.partition(":")
    where = f"sys.path and {folder!r}" if folder else "sys.path"
    if not module_name or not attr.isidentifier() or not all(p.isidentifier() for p in module_name.split(".")):
        _refuse(spec, "a user controller is 'module:attribute', e.g. 'my_module:heading_p'")
    if attr in BUILTINS:
        _refuse(spec, f"the attribute {attr!r} is a built-in controller's name; rename it")
    added = bool(folder) and folder not in sys.path
    if added:
        sys.path.insert(0, folder)
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name and module_name.startswith(err.name):
            _refuse(spec, f"no module named {module_name!r} (looked on {where})")
        _refuse(spec, f"importing {module_name!r} failed: {err}")
    except Exception as err:  # the user's module raised while importing: one line, not a traceback
        _refuse(spec, f"importing {module_name!r} raised {type(err).__name__}: {err}")
    finally:
        if added:
            sys.path.remove(folder)
    if not hasattr(module, attr):
        _refuse(spec, f"module {module_name!r} has no attribute {attr!r}")
    obj = getattr(module, attr)
    if not isinstance(obj, Controller):
        _refuse(spec, f"{module_name}.{attr} is a {type(obj).__name__}, not a dubins_jax.Controller")
    try:
        check_controller(obj)
    except TypeError as err:
        _refuse(spec, str(err))
    _AS_WRITTEN[cache_key] = obj
    obj = obj._replace(name=attr)
    _IMPORTED[cache_key] = obj
    return obj


def resolve(controller, folder: str = "") -> Controller:
    """The `Controller` of a built-in's name, a 'module:attribute' string (imported, named
    after its attribute) or a `Controller` (checked, returned as is).

    Raises:
        ValueError: an unknown name (`ConfigError` for a 'module:attribute' that cannot be
            imported); TypeError: a `Controller` whose parts are not callables or whose gains
            are not numbers.

    Example:
        >>> resolve("mclf").uses_reference
        True
    """
    if isinstance(controller, Controller):
        check_controller(controller)
        return controller
    if isinstance(controller, str):
        if controller in BUILTINS:
            return BUILTINS[controller]
        if ":" in controller:
            return import_controller(controller, folder)
    raise ValueError(
        f"controller = {controller!r}: must be one of {sorted(BUILTINS)}, a 'module:attribute' "
        "string or a dubins_jax.Controller"
    )


def identity(controller: Controller, gains: dict) -> str:
    """The name the gains of `controller` go by in `gains` (a `SimParams.gains`).

    A named controller goes by its name, unless it is the very object a config imported
    under another name that `gains` holds gains for (a module's `Controller(..., name="hp")`
    imported as 'module:heading_p' is `heading_p` in the config): that is refused, since its
    own name would run it with other gains than the config's in silence.  An unnamed one goes
    by the name a config imported it under ('module:attr' → attr), when `gains` holds gains
    for that name: so the same object passed from Python runs with the config's gains, never
    silently with its defaults.  Otherwise by the name of its `act`, when `gains` holds nothing
    for another user controller; else it is refused: which gains were meant cannot be told.

    Raises:
        ValueError: an unnamed controller while `gains` holds a user controller's gains it
            cannot be matched to; a named one that a config imported under another name.
    """
    if controller.name:
        if controller.name not in gains:
            renamed = sorted(
                {
                    _IMPORTED[k].name
                    for k, obj in _AS_WRITTEN.items()
                    if obj is controller and _IMPORTED[k].name in gains
                }
            )
            if renamed:
                raise ValueError(
                    f"controller {controller.name!r} was imported by a config as {renamed[0]!r}, and params.gains "
                    f"holds the config's gains under {renamed[0]!r}, not {controller.name!r}: pass "
                    f"load_study(...).controllers[{renamed[0]!r}], or name it {renamed[0]!r} in its module"
                )
        return controller.name
    imported = sorted(
        {
            c.name
            for c in _IMPORTED.values()
            if c.act is controller.act and c.init is controller.init and c.name in gains
        }
    )
    if len(imported) == 1:
        return imported[0]
    key = controller.key
    others = sorted(k for k in gains if k not in BUILTINS and k != key)
    if len(imported) > 1 or others:
        meant = imported or others
        raise ValueError(
            f"controller {key!r} has no name, and params.gains holds gains for {meant} (a config's user "
            f"controllers): pass the controller by the name whose gains it should run with, e.g. "
            f"load_study(...).controllers[{meant[0]!r}] or Controller(..., name={meant[0]!r}), or give it "
            "a name of its own"
        )
    return key
