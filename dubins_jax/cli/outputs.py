"""The output paths of the commands and their guards: an output is checked before any work
(a writable folder, not one of the run's inputs, not a file this run did not make unless
--force), its missing folders are created and removed again if the run fails, and figures
arrive whole or not at all."""

from __future__ import annotations

import contextlib
import importlib
import os
import shutil
import sys
from pathlib import Path

import h5py

from ..results import WriteFailed, partial_path, replace_into
from ..starts import resolve
from .context import RunContext
from .errors import Refused
from .locks import lock


def same_file(a: Path, b: Path) -> bool:
    """Whether `a` and `b` are one file: the same resolved path (symlinks, `./x`, `..`), or
    the same inode (a hard link)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _module_files(name: str) -> list[str]:
    """The source files of an imported module `name` and of the packages above it."""
    files = []
    parts = name.split(".")
    for k in range(1, len(parts) + 1):
        module = sys.modules.get(".".join(parts[:k]))
        if module is None:
            try:  # already imported by the config's validation; looked up, not run, here
                module = importlib.import_module(".".join(parts[:k]))
            except Exception:  # a module that cannot be found reads no file
                continue
        path = getattr(module, "__file__", None)
        if path:
            files.append(path)
    return files


def config_inputs(config_path, configs) -> list[tuple[str, str]]:
    """The files a run of `configs` (read from `config_path`) reads, as (what, path) pairs:
    the CONFIG, each `start.file`, and the module of each 'module:attribute' controller.
    An output is never one of them, even with --force (`not_an_input`)."""
    inputs = [("CONFIG", str(config_path))]
    for cfg in configs:
        if cfg.start.file:
            inputs.append(("start.file", resolve(cfg.start.file, cfg.folder)))
        for spec in cfg.controllers:
            if ":" in spec:
                module = spec.partition(":")[0]
                inputs += [(f"{module!r}, the module of controllers entry {spec!r}", f) for f in _module_files(module)]
    return inputs


def writable_folder(folder: Path, flag: str, value) -> None:
    """Refuse unless `folder` is an existing folder this process can create files in
    (probed with a real file: /proc, read-only mounts and full quotas fail here)."""
    if not folder.exists():
        raise Refused(f"{flag} = {str(value)!r}: folder {str(folder)!r} does not exist")
    if not folder.is_dir():
        raise Refused(f"{flag} = {str(value)!r}: {str(folder)!r} is a file, not a folder")
    probe = folder / f".dubins-jax-probe-{os.getpid()}"
    try:
        with open(probe, "wb") as fh:
            fh.write(b"0")
    except OSError as err:
        raise Refused(
            f"{flag} = {str(value)!r}: cannot create files in {str(folder)!r} ({err.strerror or err})"
        ) from None
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()


def output_path(args, inputs=()) -> Path:
    """The --out file of a command that reads a CONFIG (default runs/<config name>.h5), checked;
    a missing folder is created later (`make_folder`), so only the nearest folder that exists
    must be writable here."""
    if args.out:
        out = Path(args.out)
        parent = out.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        writable_folder(parent, "--out", args.out)
    else:
        out = Path("runs") / (Path(args.config).stem + ".h5")
        if out.parent.exists():
            writable_folder(out.parent, "--out", out)
    if out.exists() and out.is_dir():
        raise Refused(f"--out = {str(out)!r}: is a folder, expected a .h5 file path")
    not_an_input(out, inputs)
    if out.exists() and not os.access(out, os.W_OK):
        raise Refused(f"--out = {str(out)!r}: exists and cannot be replaced (read-only or immutable)")
    return out


def not_an_input(out: Path, inputs, flag_out: str = "--out") -> None:
    """Refuse an output that is one of the run's inputs, given as (flag, path) pairs, with or
    without --force."""
    for flag, path in inputs:
        if same_file(out, Path(path)):
            raise Refused(
                f"{flag_out} = {str(out)!r}: is this run's input {flag}; refusing to write over it, even with --force"
            )


def folder_output(out: Path, force: bool, flag: str = "--out") -> None:
    """Checks of an output folder (reproduce, plot): not a file, creatable, and empty unless --force."""
    if out.exists() and not out.is_dir():
        raise Refused(f"{flag} = {str(out)!r}: exists and is not a folder")
    parent = out.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    writable_folder(parent, flag, out)
    if out.exists():
        writable_folder(out, flag, out)
        if any(out.iterdir()) and not force:
            raise Refused(
                f"{flag} = {str(out)!r}: folder already holds files; pass --force to write "
                "into it (files of the same names are replaced)"
            )


def make_folder(ctx: RunContext, out: Path) -> None:
    """Create `out` (and missing parents); the folders this run created are removed again
    if it fails."""
    missing = []
    p = out
    while not p.exists():
        missing.append(p)
        p = p.parent
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise Refused(f"--out = {str(out)!r}: cannot create the folder ({err.strerror or err})") from None

    def undo():
        for q in missing:  # innermost first; only while empty
            with contextlib.suppress(OSError):
                q.rmdir()

    ctx.on_failure(undo)


def remove_on_failure(ctx: RunContext, out: Path) -> None:
    """A results file this run creates is removed again if the run fails (one it replaces is
    left as it was: `results.atomic_h5` only renames a complete file into place)."""
    if not out.exists():
        ctx.on_failure(lambda: out.unlink(missing_ok=True))


def identity_of(path: Path):
    try:
        with h5py.File(path, "r") as fh:
            return fh.attrs.get("identity", fh.attrs.get("config"))
    except (OSError, KeyError, ValueError):
        return None


def refuse_existing(out: Path, force: bool, identity=None, flag: str = "--out") -> None:
    """An existing file is replaced only with --force (it was not made by this run), even one
    made from the same config: it may hold what this run would not (kept trajectories)."""
    if out.exists() and not force:
        old = identity_of(out)
        what = (
            "is not a dubins-jax results file"
            if old is None
            else "was made from this same config"
            if identity is not None and old == identity
            else "was made from a different config"
            if identity is not None
            else "holds results"
        )
        raise Refused(f"{flag} = {str(out)!r}: exists and {what}; pass --force to replace it")


def check_existing(out: Path, identity: str, force: bool) -> bool:
    """Refuse to replace a file made from something else; True if `out` is already this."""
    if not out.exists():
        return False
    old = identity_of(out)
    if old == identity:
        return True
    if not force:
        what = "is not a dubins-jax results file" if old is None else "was made from a different config"
        raise Refused(f"--out = {str(out)!r}: exists and {what}; pass --force to replace it")
    return False


def prepare_output(ctx: RunContext, out: Path, force: bool, identity=None) -> None:
    """Make a checked results file ready to be written: its missing folders created (removed
    again if the run fails), its lock held, then refused again if it exists without --force
    (now that no other run can write it), and an interrupt from here on says it is unchanged."""
    make_folder(ctx, out.parent)
    writable_folder(out.parent, "--out", out)
    lock(ctx, out)
    refuse_existing(out, force, identity)
    ctx.keep(
        f"nothing was written ({str(out)!r} is unchanged)"
        if out.exists()
        else f"nothing was written ({str(out)!r} was not created)"
    )


def figures_into(ctx: RunContext, out: Path, draw, inputs=()):
    """Draw figures into a hidden folder next to `out`, then move them into `out`: a failure
    leaves no half set of figures (and no folder this run created)."""
    tmp = partial_path(out)
    tmp.mkdir()
    try:
        try:
            written = draw(tmp)
        except OSError as err:
            raise WriteFailed(f"cannot write the figures into {str(out)!r}: {err.strerror or err}") from None
        make_folder(ctx, out)
        names = [Path(w).name for w in written]
        replace_into({tmp / n: out / n for n in names}, forbidden=inputs)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return [out / n for n in names]
