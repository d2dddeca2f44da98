"""Publishing a result all at once: staging, folder locks, the result ledger.

:class:`OutputBatch` (exported by :mod:`airwayimg.io`) is how every command writes: each
output is written to a temporary file in a hidden staging folder
(``.airwayimg-staging-<pid>-<random>/``) and, when the whole result is ready, renamed
into place in one uninterruptible step; on any error or signal the staging folder is
removed and nothing else was touched (no partial files, no empty folders, an earlier
result intact).

With a result folder (``root``) the batch also

- locks the folder for the run (``.airwayimg.lock``, POSIX ``flock``): a second run
  into it refuses; the kernel drops the lock when a run dies, so a crash never leaves a
  stale lock, and the next run removes what a killed run left in the folder;
- refuses outputs that are folders, inputs of the run (or directly in an input folder),
  part of another command's result in the folder, or that a symbolic link would lead out
  of it;
- records the result in the folder's ledger (``.airwayimg-results.json``: command,
  input, files; no time stamp, so the same run gives the same bytes) and, on
  publication, removes the files of the earlier result of the same name that this one
  does not write, so a re-run replaces its result as a whole and results are never
  mixed. An earlier result made from another input is refused unless ``overwrite`` is
  given.

Files that airwayimg did not write are never removed.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

from ._interrupt import check_cancelled, critical
from .errors import OutputError

__all__ = ["OutputBatch", "folder_lock", "sweep_stale", "read_ledger", "LEDGER_NAME",
           "LOCK_NAME", "STAGING_PREFIX", "remove_staging_of"]

STAGING_PREFIX = ".airwayimg-staging-"
LOCK_NAME = ".airwayimg.lock"
LEDGER_NAME = ".airwayimg-results.json"


def _read_umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


_UMASK = _read_umask()  # read once: os.umask is process-wide, not safe to toggle in threads


def _abs(path) -> Path:
    """Absolute and normalised, without resolving symbolic links."""
    return Path(os.path.abspath(os.fspath(path)))


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
    except ValueError:
        return False
    return True


def _make_dirs(folder: Path, created: list) -> None:
    """``mkdir -p`` that records each folder it creates (outermost first)."""
    missing = []
    p = folder
    while not p.exists():
        if p.is_symlink():  # a dangling link: mkdir would fail anyway
            break
        missing.append(p)
        p = p.parent
    for d in reversed(missing):
        try:
            d.mkdir()
        except FileExistsError:
            continue
        created.append(d)
    if not folder.is_dir():
        raise OutputError(f"{folder}: cannot hold outputs: it is not a folder")


def _remove_empty(dirs) -> None:
    """Remove each folder of ``dirs`` (innermost first) if it is empty."""
    for d in sorted(dirs, key=lambda p: len(p.parts), reverse=True):
        with contextlib.suppress(OSError):
            d.rmdir()


# ---------------------------------------------------------------------------- locks
_held_lock = threading.Lock()
_held: dict = {}  # resolved folder -> [thread ident, count, fd, created folders]


def _lock_holder(path: Path) -> str:
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
        since = time.strftime("%H:%M:%S", time.localtime(float(info["since"])))
        return f"{info['command']}, pid {info['pid']}, since {since}"
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"


@contextlib.contextmanager
def folder_lock(folder, *, command: str = "airwayimg"):
    """Hold the folder's run lock for the block (creating the folder if needed).

    Re-entrant in one thread; a second run (another process or thread) gets an
    :class:`~airwayimg.errors.OutputError`. The lock is an ``flock`` on
    ``.airwayimg.lock``, which the kernel releases when the process ends; the file is
    removed when the lock is released. A folder this call created is removed again if it
    is empty at the end.

    Raises
    ------
    OutputError
        The folder is locked by another run, or is not a folder.
    """
    folder = _abs(folder)
    key = str(folder.resolve()) if folder.exists() else str(folder)
    me = threading.get_ident()
    with _held_lock:
        entry = _held.get(key)
        if entry is not None:
            if entry[0] != me:
                raise OutputError(
                    f"{folder} is in use by another airwayimg run in this process; wait for it "
                    "to finish or choose another folder"
                )
            entry[1] += 1
    if entry is not None:
        try:
            yield folder
        finally:
            with _held_lock:
                entry[1] -= 1
        return
    created: list = []
    _make_dirs(folder, created)
    key = str(folder.resolve())
    fd = _acquire(folder, command)
    with _held_lock:
        _held[key] = [me, 1, fd, created]
    try:
        yield folder
    finally:
        with _held_lock:
            del _held[key]
        _release(folder, fd)
        _remove_empty(created)


def _acquire(folder: Path, command: str):
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows: no lock
        return None
    path = folder / LOCK_NAME
    for _ in range(5):
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~_UMASK)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise OutputError(
                f"{folder} is in use by another airwayimg run ({_lock_holder(path)}); wait for "
                "it to finish or choose another folder"
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:  # not a file its previous holder has just removed
            info = {"command": command, "pid": os.getpid(), "since": time.time()}
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps(info).encode())
            return fd
        os.close(fd)
    raise OutputError(f"{folder}: could not take its lock file {LOCK_NAME}")  # pragma: no cover


def _release(folder: Path, fd) -> None:
    if fd is None:  # pragma: no cover
        return
    with contextlib.suppress(OSError):
        os.unlink(folder / LOCK_NAME)
    os.close(fd)


def sweep_stale(folder) -> list:
    """Remove the staging folders a killed run left in ``folder`` (when no run holds it).

    Returns the folders removed.
    """
    folder = _abs(folder)
    if not folder.is_dir():
        return []
    try:
        lock = folder_lock(folder, command="sweep")
        lock.__enter__()
    except OutputError:
        return []
    try:
        return _sweep(folder, mine=set())
    finally:
        lock.__exit__(None, None, None)


def _sweep(folder: Path, mine: set) -> list:
    gone = []
    for p in folder.iterdir():
        if p.name.startswith(STAGING_PREFIX) and p.is_dir() and not p.is_symlink() \
                and p not in mine:
            shutil.rmtree(p, ignore_errors=True)
            gone.append(p)
    return gone


def remove_staging_of(pids, targets) -> list:
    """Remove the staging folders that the processes ``pids`` made for ``targets``.

    A worker process stages its files next to where they go (in the nearest existing
    folder of each destination); when it was killed before its clean-up ran, its
    parent removes them with this. Only folders named for those processes are touched.

    Parameters
    ----------
    pids : iterable of int
    targets : iterable of path
        Folders the processes were writing into (they need not exist).

    Returns
    -------
    list of Path
        The folders removed.
    """
    prefixes = tuple(f"{STAGING_PREFIX}{int(pid)}-" for pid in pids)
    if not prefixes:
        return []
    places = set()
    for t in targets:
        p = _abs(t)
        while True:  # the folder and its ancestors up to the first existing one
            if p.is_dir():
                places.add(p)
                break
            if p.parent == p:
                break
            p = p.parent
    gone = []
    for place in places:
        with contextlib.suppress(OSError):
            for child in place.iterdir():
                if child.name.startswith(prefixes) and child.is_dir() and not child.is_symlink():
                    shutil.rmtree(child, ignore_errors=True)
                    gone.append(child)
    return gone


# ---------------------------------------------------------------------------- ledger
def read_ledger(folder) -> dict:
    """The results recorded in ``folder`` (``{name: {command, input, files, written}}``)."""
    path = _abs(folder) / LEDGER_NAME
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    results = data.get("results") if isinstance(data, dict) else None
    return results if isinstance(results, dict) else {}


def _entry_files(root: Path, entry) -> list:
    files = entry.get("files") if isinstance(entry, dict) else None
    if not isinstance(files, list):
        return []
    out = []
    for f in files:
        if not isinstance(f, str) or not f:
            continue
        p = Path(f)
        p = _abs(p if p.is_absolute() else root / p)
        if _inside(p, root) or p.is_absolute():
            out.append(p)
    return out


def _rel(root: Path, path: Path) -> str:
    return path.relative_to(root).as_posix() if _inside(path, root) else str(path)


# ---------------------------------------------------------------------------- the batch
class OutputBatch:
    """Collect several outputs and publish them together, or none at all.

    Use as a context manager: each ``path(final)`` call returns a temporary path to
    write; when the block ends without error every temporary is renamed onto its
    destination in one uninterruptible step (SIGINT/SIGTERM wait until it is done),
    otherwise all are removed. Temporaries live in a hidden staging folder, so no
    destination folder is created before publication and a failed run leaves none.

    Parameters
    ----------
    root : str or Path, optional
        The result folder: locked for the run (:func:`folder_lock`), kept free of
        outputs that a symbolic link leads out of, and holding the ledger of ``result``.
    result : str, optional
        Name of this result in the folder's ledger (``'process'``, ``'angles:angles'``).
        On publication the files of the earlier result of that name which this one does
        not write are removed (a re-run replaces the result as a whole).
    inputs : sequence of paths, optional
        Files and folders the run reads: an output onto one of them, or directly into one
        of the folders (a folder of slices would change), is refused.
    input_id : str, optional
        What the result is made from (recorded); with ``overwrite=False`` an earlier
        result of the same name made from another input is refused.
    overwrite : bool
        Replace an earlier result made from another input.
    previous : dict, optional
        ``{'input': ..., 'files': [...]}``: the earlier result when the ledger has none
        (a folder written before the ledger existed).
    command : str
        Recorded in the lock and the ledger.

    Raises
    ------
    OutputError
        From :meth:`__enter__` (the folder is in use, holds another input's result) and
        :meth:`path` (the output is a folder, an input, part of another result, or led
        out of ``root`` by a link).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with OutputBatch() as batch:
    ...     _ = batch.path(d / "a.txt").write_text("x")
    >>> (d / "a.txt").read_text()
    'x'
    """

    def __init__(self, root=None, *, result: str | None = None, inputs=(), input_id=None,
                 overwrite: bool = False, previous: dict | None = None,
                 command: str = "airwayimg"):
        self.root = None if root is None else _abs(root)
        self.result = result
        self.inputs = [_abs(p) for p in inputs if p is not None]
        self.input_id = None if input_id is None else str(input_id)
        self.overwrite = bool(overwrite)
        self.previous = previous
        self.command = command
        self._pending: list[tuple[Path, Path]] = []
        self._staging: dict[Path, Path] = {}  # anchor folder -> staging folder
        self._lock = None
        self._entered = False
        self._discarded = False

    # -- setting up
    def __enter__(self):
        if self.root is not None:
            self._lock = folder_lock(self.root, command=self.command)
            self._lock.__enter__()
            try:
                _sweep(self.root, mine=set(self._staging.values()))
                self._check_previous()
            except BaseException:
                self._lock.__exit__(None, None, None)
                self._lock = None
                raise
        self._entered = True
        return self

    def _previous_entry(self):
        if self.root is None or self.result is None:
            return None
        entry = read_ledger(self.root).get(self.result)
        return entry if isinstance(entry, dict) else self.previous

    def _check_previous(self) -> None:
        entry = self._previous_entry()
        if entry is None or self.overwrite or self.input_id is None:
            return
        old = entry.get("input")
        if old is not None and str(old) != self.input_id:
            raise OutputError(
                f"{self.root} holds the {self.result} result of {old}; pass --overwrite to "
                f"replace it with that of {self.input_id}, or choose another folder"
            )

    def _staging_for(self, final: Path) -> Path:
        if self.root is not None and _inside(final, self.root) and self.root.is_dir():
            anchor = self.root
        else:
            anchor = final.parent
            while not anchor.is_dir():
                if anchor.exists() or anchor.is_symlink():
                    raise OutputError(f"{final}: cannot be written: {anchor} is not a folder")
                anchor = anchor.parent
        stage = self._staging.get(anchor)
        if stage is None:
            stage = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=anchor))
            self._staging[anchor] = stage
        return stage

    def check(self, final) -> Path:
        """Raise :class:`OutputError` if ``final`` may not be written by this batch.

        Commands call it for every output before their long work, so a bad destination is
        refused at once rather than after the computation.
        """
        final = _abs(final)
        if final.is_dir():
            raise OutputError(f"{final} is a folder; an output file cannot replace it")
        up = final.parent
        while not up.is_dir():
            if up.exists() or up.is_symlink():
                raise OutputError(f"{final} cannot be written: {up} is a file, not a folder")
            up = up.parent
        for inp in self.inputs:
            if final == inp or (final.exists() and inp.exists() and os.path.samefile(final, inp)):
                raise OutputError(f"{final} is an input of this run; an output cannot replace it")
            if inp.is_dir() and final.parent.resolve() == inp.resolve():
                raise OutputError(
                    f"{final} would be written into the input folder {inp}, changing the input "
                    "(write into a sub-folder or elsewhere)"
                )
        if any(final == f for _, f in self._pending):
            raise OutputError(f"{final} is named twice among the outputs of this run")
        if self.root is not None and _inside(final, self.root):
            real_root = self.root.resolve()
            if not _inside(final.parent.resolve(), real_root):
                raise OutputError(
                    f"{final}: a symbolic link leads out of the result folder {self.root}; "
                    "outputs stay inside it"
                )
            for name, entry in read_ledger(self.root).items():
                if name == self.result or (isinstance(entry, dict)
                                           and entry.get("command") == self.command):
                    continue  # the same command's other result: this one takes the file over
                if any(final == f for f in _entry_files(self.root, entry)):
                    raise OutputError(
                        f"{final} belongs to the {name} result in {self.root}; an output of "
                        "another command cannot replace it"
                    )
        # a file no result of this folder lists, but a folder above does (a time series'
        # frames/t0001/axis.csv is listed by the series folder's ledger): the innermost
        # ledger listing a file owns it, and a result of a folder below never replaces it
        # (a frame's own batch is rootless: it is staged for the series' result above)
        if self.root is not None and not any(
                final in _entry_files(self.root, e) for e in read_ledger(self.root).values()):
            for up in self.root.parents:
                if not (up / LEDGER_NAME).is_file():
                    continue
                owner = next((name for name, e in read_ledger(up).items()
                              if final in _entry_files(up, e)), None)
                if owner is not None:
                    raise OutputError(
                        f"{final} belongs to the {owner} result in {up}; another run cannot "
                        "replace it"
                    )
        return final

    def path(self, final) -> Path:
        """Return a temporary path to write now; it becomes ``final`` on success."""
        final = self.check(final)
        stage = self._staging_for(final)
        tmp = stage / f"{len(self._pending)}-{final.name}"
        with open(tmp, "wb"):
            pass
        os.chmod(tmp, 0o666 & ~_UMASK)
        self._pending.append((tmp, final))
        return tmp

    # -- handing over (worker processes)
    def detach(self) -> list:
        """Hand the pending ``(temporary, final)`` pairs to the caller and forget them.

        Used to publish the outputs of several processes together: a worker writes
        its files through its own batch, detaches the pairs and returns them; the
        parent :meth:`adopt` s them into one batch that renames all or none (and removes
        the worker's staging folders).
        """
        pending, self._pending = list(self._pending), []
        self._staging = {}
        return pending

    def adopt(self, pending) -> None:
        """Take over ``(temporary, final)`` pairs that another batch :meth:`detach` ed."""
        for tmp, final in pending:
            tmp, final = Path(tmp), _abs(final)
            self._pending.append((tmp, final))
            if tmp.parent.name.startswith(STAGING_PREFIX):
                self._staging.setdefault(tmp.parent, tmp.parent)

    def work_folder(self) -> Path:
        """A new empty folder in the staging area of ``root`` to build a whole tree in
        (then :meth:`adopt_folder` it); removed with the staging area."""
        if self.root is None:
            raise OutputError("OutputBatch.work_folder needs a root folder")
        stage = self._staging_for(self.root / "work")
        return Path(tempfile.mkdtemp(prefix="work-", dir=stage))

    def adopt_folder(self, work, dest=None) -> list:
        """Stage every file under ``work`` (a :meth:`work_folder`) for publication at the
        same relative path under ``dest`` (default ``root``); returns the finals."""
        work = _abs(work)
        dest = self.root if dest is None else _abs(dest)
        finals = []
        for f in sorted(work.rglob("*")):
            if f.is_file() and not f.is_symlink() and f.name != LOCK_NAME:
                final = self.check(dest / f.relative_to(work))
                self._pending.append((f, final))
                finals.append(final)
        return finals

    # -- finishing
    def discard(self) -> None:
        """Remove every pending temporary and staging folder now (as a failed block would);
        the batch then publishes nothing (the folder and its ledger stay as they were)."""
        self._discarded = True
        with critical():
            for tmp, _ in self._pending:
                with contextlib.suppress(FileNotFoundError, IsADirectoryError):
                    tmp.unlink()
            for stage in self._staging.values():
                shutil.rmtree(stage, ignore_errors=True)
            self._pending.clear()
            self._staging.clear()

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                self.publish()
            else:
                self.discard()
        except BaseException:
            self.discard()
            raise
        finally:
            if self._lock is not None:
                lock, self._lock = self._lock, None
                lock.__exit__(None, None, None)
        return False

    def publish(self) -> list:
        """Rename every temporary onto its destination, all or none; returns the finals.

        An earlier file at a destination is replaced; on any failure every destination
        gets its earlier content back and the folders created for it are removed.
        """
        if self._discarded:
            return []
        check_cancelled()  # a run stopped by a signal publishes nothing
        with critical():
            done = self._publish()
            self._pending.clear()
            for stage in self._staging.values():
                shutil.rmtree(stage, ignore_errors=True)
            self._staging.clear()
        return done

    def _publish(self) -> list:
        pending = list(self._pending)
        previous = self._previous_entry()
        finals = {f for _, f in pending}
        stale = []
        if previous is not None and self.root is not None:
            # files outside the folder (an --export elsewhere) are left alone
            stale = [f for f in _entry_files(self.root, previous)
                     if _inside(f, self.root) and f not in finals
                     and (f.is_file() or f.is_symlink())]
        created: list = []
        backups: list[tuple[Path, Path]] = []  # (backup, original place)
        placed: list[Path] = []
        try:
            for _tmp, final in pending:
                self.check_at_publication(final)
                _make_dirs(final.parent, created)
            for i, (tmp, final) in enumerate(pending):
                if final.exists() or final.is_symlink():
                    bak = self._backup_place(final, i)
                    os.replace(final, bak)
                    backups.append((bak, final))
                os.replace(tmp, final)
                placed.append(final)
            for j, f in enumerate(stale):
                bak = self._backup_place(f, len(pending) + j)
                os.replace(f, bak)
                backups.append((bak, f))
            self._write_ledger(pending)
        except BaseException:
            for final in reversed(placed):
                with contextlib.suppress(OSError):
                    final.unlink()
            for bak, final in reversed(backups):
                with contextlib.suppress(OSError):
                    os.replace(bak, final)
            _remove_empty(created)
            raise
        # the folders the earlier result's files left empty (frames/t0000, then frames/)
        emptied = set()
        for f in stale:
            d = f.parent
            while d != self.root and _inside(d, self.root):
                emptied.add(d)
                d = d.parent
        _remove_empty(emptied)
        return [f for _, f in pending]

    def check_at_publication(self, final: Path) -> None:
        if final.is_dir():
            raise OutputError(f"{final} is a folder; an output file cannot replace it")

    def _backup_place(self, final: Path, i: int) -> Path:
        return self._staging_for(final) / f"previous-{i}-{final.name}"

    def _write_ledger(self, pending) -> None:
        if self.root is None or self.result is None:
            return
        path = self.root / LEDGER_NAME
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(data, dict) or not isinstance(data.get("results"), dict):
                data = {}
        except (OSError, ValueError):
            data = {}
        results = data.get("results", {})
        taken = {_rel(self.root, f) for _, f in pending}
        for entry in results.values():  # files this result took over from another
            if isinstance(entry, dict) and isinstance(entry.get("files"), list):
                entry["files"] = [f for f in entry["files"] if f not in taken]
        results[self.result] = {
            "command": self.command,
            "input": self.input_id,
            "files": [_rel(self.root, f) for _, f in pending],
        }
        text = json.dumps({"version": 1, "results": results}, indent=1) + "\n"
        stage = self._staging_for(path)
        tmp = stage / "ledger.json"
        tmp.write_text(text, encoding="utf-8")
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
