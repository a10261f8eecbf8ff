"""A study's finished chunks, kept beside its output so that a stopped study resumes.

`dubins-jax study --out NAME.h5` writes every chunk of samples it finishes as a small file of
its own, `chunk-NNNNN.h5` in the hidden folder `.NAME.h5.chunks/` next to the output, through a
temporary name and a rename (`results.atomic_h5`: complete or absent), before the chunk goes
into the results file.  The results file is still written whole through a temporary name; once
it is in place the folder is removed.  A run stopped in between (Ctrl-C, SIGTERM, kill -9, a
crash, a full disk) leaves the chunks it finished, and the same command run again reuses every
one it can verify and computes the others: its file equals, dataset for dataset and bit for
bit, the file of a run that was never stopped.

Verified means two things.  The folder records the study it belongs to (`study.json`, see
`study_identity`: the config, the chunk size, the kept trajectories, the starts file's digest,
the software and the backend that the numbers depend on); a run of another study refuses to
touch the folder, or with --force discards it.  And each chunk file carries as root attributes
that same record, its index, its sample range [start, start + n) and the digest of the
nominal plan it was computed against, plus the SHA-256 of its whole contents
(`sweep.cell_digest`, the digest of a sweep's cells).  A chunk file that cannot be read, whose
contents no longer match its checksum, or whose identity is not that of the chunk in its place
is removed and computed again, with one line on stderr.

The output's lock (`results.output_lock`), held for the whole run, covers the folder as well.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import shutil
import sys
from pathlib import Path

import h5py
import jax
import numpy as np

from .. import study as studies
from ..devices import from_writer
from ..provenance import root_attributes
from ..results import WriteFailed, atomic_h5, io_reason, partial_path, remove_stale_partials
from ..starts import resolve
from ..sweep import CHECKSUM_ATTR, cell_digest
from .errors import Refused
from .outputs import prepare_output
from .resources import check_resources

# What of the software and the machine the numbers depend on (`provenance.root_attributes`):
# chunks of another version or backend would not be the bits this run computes.
_SOFTWARE = ("version", "jax_version", "jaxlib_version", "backend", "device_kind", "prng_impl")

_WHAT = {
    "config": "a different config",
    "chunk": "a different chunk size (--chunk, or the device count it is rounded to)",
    "keep_trajectories": "a different --keep-trajectories",
    "starts": "a different start.file",
    "software": "another dubins-jax, JAX or backend",
}


def _file_digest(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def study_identity(cfg, keep_trajectories: int = 0, chunk: int | None = None) -> str:
    """What makes the chunks of two runs interchangeable (JSON): the config, the chunk size
    after rounding, the kept trajectories, the digest of the starts file (its contents, not
    only its name) and the software and backend (`_SOFTWARE`)."""
    ranges = studies.chunk_ranges(cfg, chunk=chunk)
    attrs = root_attributes(cfg.to_json(), cfg.seed)
    return json.dumps(
        {
            "config": cfg.to_dict(),
            "chunk": ranges[0][1],
            "keep_trajectories": int(keep_trajectories),
            "starts": _file_digest(resolve(cfg.start.file, cfg.folder)) if cfg.start.file else "",
            "software": {k: str(attrs[k]) for k in _SOFTWARE},
        },
        sort_keys=True,
    )


def plan_digest(ref) -> str:
    """SHA-256 of a reference (the nominal plan the rollouts track): its leaves' dtypes,
    shapes and bytes."""
    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(ref):
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(a.dtype.str.encode() + repr(a.shape).encode() + a.tobytes())
    return h.hexdigest()


def _differences(old: str | None, new: str) -> str:
    try:
        a, b = json.loads(old or ""), json.loads(new)
    except json.JSONDecodeError:
        return "no record of their study"
    if not isinstance(a, dict):
        return "no record of their study"
    what = [_WHAT[k] for k in _WHAT if a.get(k) != b.get(k)]
    return "made with " + " and ".join(what) if what else "a record this dubins-jax does not know"


class ChunkStore:
    """The chunk folder of one study's output (see the module docstring).

    Only the writing process (`devices.is_writer`) looks at the files; the others follow its
    decisions (`chunks`), so that every process computes the same chunks."""

    def __init__(self, out: Path, identity: str, n_chunks: int, writer: bool = True):
        self.out = Path(out)
        self.path = self.out.with_name(f".{self.out.name}.chunks")
        self.identity = identity
        self.n_chunks = n_chunks
        self.writer = writer

    def chunk_path(self, i: int) -> Path:
        return self.path / f"chunk-{i:05d}.h5"

    def files(self) -> list:
        """The chunk files present (not necessarily verified)."""
        return sorted(self.path.glob("chunk-*.h5")) if self.path.is_dir() else []

    def recorded(self):
        """The identity in `study.json`, or None."""
        try:
            return (self.path / "study.json").read_text()
        except OSError:
            return None

    def claim(self, force: bool) -> None:
        """Before any work: refuse the chunks of another study (--force discards them); a
        folder with no chunk in it holds no work and is removed."""
        if not self.path.exists() and not self.path.is_symlink():
            return
        if not self.path.is_dir() or self.path.is_symlink():
            raise Refused(
                f"--out = {str(self.out)!r}: {str(self.path)!r}, where this study keeps its finished "
                "chunks, is not a folder; remove it"
            )
        remove_stale_partials(self.path / "x", any_name=True)
        old = self.recorded()
        if old == self.identity:
            return
        if self.files() and not force:
            raise Refused(
                f"--out = {str(self.out)!r}: {str(self.path)!r} holds unfinished chunks of a different "
                f"study ({_differences(old, self.identity)}); resume it with the command (and software) that "
                "started it, or pass --force to discard them"
            )
        if self.files():
            print(
                f"dubins-jax: discarded the unfinished chunks of a different study in {str(self.path)!r} "
                f"({_differences(old, self.identity)})",
                file=sys.stderr,
                flush=True,
            )
        self.remove()

    def prepare(self, ctx, force: bool, identity, disk: int, memory: int) -> None:
        """Make the output and this folder ready (the writer only): the output checked and
        locked (`outputs.prepare_output`), room for the kept chunks and the file together,
        the folder claimed, removed again if the run fails before its first chunk, and what
        an interrupt leaves said."""
        out = self.out
        prepare_output(ctx, out, force, identity)
        # the kept chunks and the results file are on the disk together, just before the end
        check_resources(out.parent, 2 * disk, memory, f"--out = {str(out)!r}", largest_file=disk)
        self.claim(force)
        ctx.on_failure(self.remove_if_empty)  # a run stopped before its first chunk leaves no folder
        existed = out.exists()

        def kept():
            chunks = self.kept()
            if existed:
                return f"no results file was written; {str(out)!r} is unchanged" + (f"; {chunks}" if chunks else "")
            if chunks:
                return f"{str(out)!r} was not created; {chunks}"
            return f"nothing was written ({str(out)!r} was not created)"

        ctx.keep_from(kept)

    def kept(self) -> str:
        """What an interrupt leaves in the folder ("" if nothing)."""
        n = len(self.files())
        if not n:
            return ""
        return (
            f"{n} of {self.n_chunks} chunks are finished and kept in {str(self.path)!r}; "
            "run the same command again to resume"
        )

    def remove(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)

    def remove_if_empty(self) -> None:
        """Remove the folder if it holds no finished chunk (a run that failed before its first)."""
        if self.path.is_dir() and not self.files():
            self.remove()

    # ------------------------------------------------------------ chunk files

    def _start(self) -> None:
        """Create the folder and its record (the caller has claimed it)."""
        self.path.mkdir(exist_ok=True)
        record = self.path / "study.json"
        if self.recorded() != self.identity:
            tmp = partial_path(record)
            tmp.write_text(self.identity)
            tmp.replace(record)

    def write(self, i: int, ch, plan: str) -> None:
        """Store chunk i (a `study.Chunk`), with its identity and checksum."""
        self._start()
        with atomic_h5(self.chunk_path(i)) as fh:
            fh.attrs["study"] = self.identity
            fh.attrs["index"] = i
            fh.attrs["start"] = ch.start
            fh.attrs["n"] = ch.n
            fh.attrs["plan_sha256"] = plan
            fh.create_dataset("x0", data=np.asarray(ch.x0))
            for c, metrics in ch.metrics.items():
                for name, value in metrics.items():
                    fh.create_dataset(f"metrics/{c}/{name}", data=np.asarray(value))
            for c in ch.states:
                fh.create_dataset(f"states/{c}", data=np.asarray(ch.states[c]))
                fh.create_dataset(f"controls/{c}", data=np.asarray(ch.controls[c]))
            fh.attrs[CHECKSUM_ATTR] = cell_digest(fh)

    def _open(self, i: int, start: int, n: int, plan: str):
        """(None, chunk i as a `study.Chunk`) if its file is verified, else (why not, None)."""
        try:
            with h5py.File(self.chunk_path(i), "r") as fh:
                stored = fh.attrs.get(CHECKSUM_ATTR)
                if stored is None:
                    return "has no checksum (written by an older dubins-jax, or damaged)", None
                if cell_digest(fh) != stored:
                    return "does not match its checksum (its contents changed after it was written)", None
                a = fh.attrs
                if a["study"] != self.identity:
                    return f"belongs to a different study ({_differences(a['study'], self.identity)})", None
                if (int(a["index"]), int(a["start"]), int(a["n"])) != (i, start, n):
                    return (
                        f"holds chunk {int(a['index']) + 1}, samples [{int(a['start'])}, "
                        f"{int(a['start']) + int(a['n'])}), not samples [{start}, {start + n})"
                    ), None
                if a["plan_sha256"] != plan:
                    return "was computed against a different nominal plan", None
                metrics = {c: {k: v[()] for k, v in g.items()} for c, g in fh["metrics"].items()}
                states = {c: v[()] for c, v in fh["states"].items()} if "states" in fh else {}
                controls = {c: v[()] for c, v in fh["controls"].items()} if "controls" in fh else {}
                chunk = studies.Chunk(start, n, fh["x0"][()], metrics, states, controls)
        except (OSError, RuntimeError, KeyError, ValueError, TypeError) as err:
            return f"cannot be read ({io_reason(err)})", None
        return None, chunk

    def _name(self, i: int) -> str:
        return f"chunk {i + 1}/{self.n_chunks} ({self.chunk_path(i).name})"

    def _verified(self, i: int, start: int, n: int, plan: str) -> bool:
        """Whether chunk i is present and verified; a bad one is removed, with one line."""
        if not self.chunk_path(i).exists():
            return False
        reason, _ = self._open(i, start, n, plan)
        if reason is None:
            return True
        with contextlib.suppress(FileNotFoundError):
            self.chunk_path(i).unlink()
        print(f"dubins-jax: {self._name(i)} {reason}; recomputing it", file=sys.stderr, flush=True)
        return False

    def chunks(self, cfg, ref, keys, *, chunk=None, keep_trajectories=0, progress=None, ranges=None, compute=None):
        """The study's chunks (`study.iter_chunks`), the verified stored ones read back and the
        others computed and stored as they come; `progress` is told of each (`skip` for a
        reused one).  On a process other than the writer, nothing is yielded.

        Another run made of chunks (`basin`) passes its own `ranges`, (first, n) pairs, and
        `compute(skip)`, which yields the chunks not in `skip` as `study.Chunk`s."""
        ranges = ranges if ranges is not None else studies.chunk_ranges(cfg, chunk=chunk)
        plan = plan_digest(ref)
        found = np.zeros(len(ranges), bool)
        if self.writer:
            found = np.array([self._verified(i, lo, n, plan) for i, (lo, n) in enumerate(ranges)], bool)
        found = from_writer(found)
        if self.writer and found.any():
            reused = sum(n for (_, n), f in zip(ranges, found) if f)
            print(
                f"resuming from {str(self.path)!r}: {int(found.sum())} of {len(ranges)} chunks "
                f"({reused} of {sum(n for _, n in ranges)} samples) verified and reused",
                flush=True,
            )
        skip = {lo for (lo, _), f in zip(ranges, found) if f}
        computed = (
            compute(skip)
            if compute is not None
            else studies.iter_chunks(cfg, ref, keys, chunk=chunk, keep_trajectories=keep_trajectories, skip=skip)
        )
        for i, (lo, n) in enumerate(ranges):
            if found[i]:
                if not self.writer:
                    continue
                reason, ch = self._open(i, lo, n, plan)
                if reason is not None:  # changed since it was checked: never use it
                    with contextlib.suppress(FileNotFoundError):
                        self.chunk_path(i).unlink()
                    raise WriteFailed(
                        f"{self._name(i)} {reason} after it was checked; it was removed and "
                        f"{str(self.out)!r} was not written; run the same command again to recompute it"
                    )
                if progress is not None:
                    getattr(progress, "skip", progress.update)(n)
            else:
                ch = next(computed)
                if self.writer:
                    self.write(i, ch, plan)
                if progress is not None:
                    progress.update(n)
            if self.writer:
                yield ch
