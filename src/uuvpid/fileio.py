"""The one writer of output files, and readers whose errors name the file (docs/file_safety.md).

Every file uuvpid writes goes through `_atomic_file` (`atomic_write_bytes`, `atomic_write_text`,
`atomic_savez`, `atomic_savefig`): the content goes to a temporary file in the target's folder,
flushed to disk, then renamed onto the target, so a run killed at any point leaves either the
complete file or the previous one, never a truncated one. The writer also

- gives a new file the mode ``open()`` would (0o666 less the umask: the kernel applies it to the
  temporary file) and keeps the mode of a file it replaces (docs/file_safety.md §1);
- writes through a symbolic link: the link stays and its target gets the content, as a shell's
  ``>`` does (a dangling link creates its target) (§2);
- removes the temporaries of the same target that a killed writer left (§3);
- with ``overwrite=False``, never replaces an existing file, even one that appeared while the
  content was being made (a hard link, not a rename, puts the file in place) (§4).

The readers turn a missing or damaged file into a ValueError naming it. The path checks
(`check_out_file`, `check_out_dir`, `check_in_dir`) refuse, in one line naming the option, an
output the command could not write or must not replace, before anything runs (§5).
numpy only: the physics layer saves trajectories with it.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import json
import os
import re
import secrets
import stat
import time
from pathlib import Path

import numpy as np

__all__ = [
    "LOCK_NAME",
    "PathError",
    "RunDirError",
    "append_text",
    "atomic_output",
    "atomic_savefig",
    "atomic_savez",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_in_dir",
    "check_out_dir",
    "check_out_file",
    "load_json",
    "load_npz",
    "npz_path",
    "read_csv_rows",
    "remove_stale_temporaries",
    "write_target",
]

TMP_SUFFIX = ".tmp"
LOCK_NAME = ".uuvpid.lock"  # a run directory's lock file (uuvpid.locks); not content
STALE_TMP_AGE_S = 24 * 3600.0  # a temporary of a live process older than this is stale too


class RunDirError(ValueError):
    """The run directory cannot be used (exists, or is not a resumable run)."""


class PathError(ValueError):
    """A path argument cannot be used as asked (its message names the option)."""


def write_target(path: str | Path) -> Path:
    """The file a write to ``path`` changes: ``path`` itself, or the end of its symbolic links.

    A link to a link is followed to its end; a dangling link gives the (missing) file it names,
    which the write creates. A loop of links is a PathError.
    """
    p = Path(path)
    seen = 0
    while p.is_symlink():
        seen += 1
        if seen > 40:
            raise PathError(f"{path}: too many levels of symbolic links")
        link = Path(os.readlink(p))
        p = link if link.is_absolute() else p.parent / link
    return p


_TMP_RE = re.compile(r"\.(?P<pid>\d+)\.[0-9a-f]{8}" + re.escape(TMP_SUFFIX) + r"(\.[A-Za-z0-9]{1,8})?")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    except OSError:
        return False
    return True


def remove_stale_temporaries(path: str | Path) -> list[Path]:
    """Remove the temporaries that writers of ``path`` killed before their rename left behind.

    A temporary is ``.NAME.<pid>.<8 hex>.tmp`` in the target's folder: stale when its process is
    gone, or older than a day. Files of the former ``.NAME.<8 chars>.tmp`` form (no pid) are stale
    after a minute. Returns the removed paths; a file it cannot remove is left alone.
    """
    target = write_target(path)
    folder, name = target.parent, target.name
    removed: list[Path] = []
    if not name:
        return removed
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    prefix = f".{name}."
    now = time.time()
    for e in entries:
        n = e.name
        if not n.startswith(prefix):
            continue
        rest = n[len(name) + 1 :]
        try:
            st = e.stat(follow_symlinks=False)
        except OSError:
            continue
        if not (e.is_file(follow_symlinks=False) or e.is_symlink()):
            continue
        age = now - st.st_mtime
        m = _TMP_RE.fullmatch(rest)
        if m:
            stale = not _alive(int(m["pid"])) or age > STALE_TMP_AGE_S
        elif re.fullmatch(r"\.[A-Za-z0-9_]{8}" + re.escape(TMP_SUFFIX), rest):  # mkstemp's
            stale = age > 60.0
        else:
            continue
        if stale:
            with contextlib.suppress(OSError):
                os.unlink(e.path)
                removed.append(Path(e.path))
    return removed


def _exists_error(path: Path, option: str | None = None) -> PathError:
    what = f"{option} {path}" if option else str(path)
    return PathError(f"{what} already exists (pass --overwrite to replace it)")


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _begin(path: str | Path, overwrite: bool, suffix: str = "") -> tuple[Path, Path, int]:
    """Check the target of a write, remove its stale temporaries and create the temporary file:
    (target, temporary, open descriptor). The descriptor is opened with ``0o666``, so the umask
    (and a default ACL) applies as for ``open()``; replacing a file keeps its permission bits."""
    target = write_target(path)
    if target.is_dir():
        raise PathError(f"{path}: is a directory, not a file name")
    folder = target.parent
    remove_stale_temporaries(target)
    old_mode = None
    try:
        st = target.stat()
    except FileNotFoundError:
        pass
    else:
        if not stat.S_ISREG(st.st_mode):  # a device, pipe or socket is never replaced by a file
            raise PathError(f"{path}: not a regular file (a device, pipe or socket is never replaced)")
        if not overwrite:
            raise _exists_error(Path(path))
        old_mode = st.st_mode & 0o777
    tmp = folder / f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}{TMP_SUFFIX}{suffix}"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
    if old_mode is not None:
        try:
            os.fchmod(fd, old_mode)
        except BaseException:
            os.close(fd)
            os.unlink(tmp)
            raise
    return target, tmp, fd


def _install(tmp: Path, target: Path, overwrite: bool, path: str | Path) -> None:
    """Put the complete temporary file in place: a rename over the target (``overwrite``), or a
    hard link that fails if the target exists (the temporary is then removed)."""
    if overwrite:
        os.replace(tmp, target)
    else:
        try:
            os.link(tmp, target)  # fails if the target appeared meanwhile: never replaced
        except FileExistsError:
            raise _exists_error(Path(path)) from None
        except OSError as exc:  # a file system without hard links
            if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV, errno.EMLINK):
                raise
            if os.path.lexists(target):
                raise _exists_error(Path(path)) from None
            os.replace(tmp, target)
        else:
            os.unlink(tmp)
    _fsync_dir(target.parent)


@contextlib.contextmanager
def _atomic_file(path: Path, overwrite: bool = True):
    """A binary file object that becomes ``path`` only when the block completes: a temporary
    ``.NAME.<pid>.<hex>.tmp`` next to the write target (`_begin`), flushed and fsynced, then put
    in place (`_install`); removed on any error."""
    target, tmp, fd = _begin(path, overwrite)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        _install(tmp, target, overwrite, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_output(path: str | Path, *, overwrite: bool = True):
    """The name of a temporary file that becomes ``path`` when the block completes, for tools that
    write to a file name (an animation writer, ffmpeg). The temporary ends in the target's own
    suffix (``.NAME.<pid>.<hex>.tmp.gif``), so a tool that picks its format by name picks the same
    one; it exists (empty, with the mode of `_begin`) when the block starts."""
    suffix = Path(write_target(path)).suffix
    target, tmp, fd = _begin(path, overwrite, suffix)
    os.close(fd)
    try:
        yield tmp
        with contextlib.suppress(OSError):
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        _install(tmp, target, overwrite, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | Path, data: bytes, *, overwrite: bool = True) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename
    (`_atomic_file`); ``overwrite=False`` refuses to replace an existing file."""
    path = Path(path)
    with _atomic_file(path, overwrite) as f:
        f.write(data)
    return path


def atomic_write_text(path: str | Path, text: str, *, overwrite: bool = True) -> Path:
    """`atomic_write_bytes` for UTF-8 text."""
    return atomic_write_bytes(path, text.encode(), overwrite=overwrite)


def atomic_savez(path: str | Path, compressed: bool = False, *, overwrite: bool = True, **arrays) -> Path:
    """``np.savez`` (or ``savez_compressed``) to exactly ``path``, atomically."""
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue(), overwrite=overwrite)


def atomic_savefig(fig, path: str | Path, *, overwrite: bool = True, **kw) -> Path:
    """``fig.savefig(path)`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    fmt = kw.pop("format", None) or path.suffix.lstrip(".") or "png"
    with _atomic_file(path, overwrite) as f:
        fig.savefig(f, format=fmt, **kw)
    return path


def append_text(path: str | Path, text: str) -> Path:
    """Append ``text`` to ``path`` (created with the mode ``open()`` gives), flushed and fsynced.

    The writer of append-only logs (a training's ``train_log.csv``): the cost is that of the
    appended text, whatever the file's length. Not atomic: a run killed during the append may
    leave a last line cut short, which the reader of such a log drops (docs/file_safety.md §7).
    """
    path = Path(path)
    if write_target(path).is_dir():
        raise PathError(f"{path}: is a directory, not a file name")
    with open(path, "a", encoding="utf-8", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    return path


def npz_path(path: str | Path) -> Path:
    """The file ``np.savez(path)`` writes: ``path`` with ``.npz`` appended unless it ends so."""
    p = Path(path)
    return p if p.name.endswith(".npz") else p.with_name(p.name + ".npz")


def _short(exc: BaseException) -> str:
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg[:200]}" if msg else type(exc).__name__


def load_npz(path: str | Path, what: str = "uuvpid file") -> dict[str, np.ndarray]:
    """Every array of an .npz file; a missing, truncated, empty or damaged file (any failure to
    parse it) raises one ValueError naming it."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{p}: is a directory, not a {what}")
    if not p.exists():
        raise ValueError(f"{p}: no such file (expected a {what})")
    try:
        with np.load(p, allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise ValueError("a single .npy array, not an .npz archive")
            return {k: z[k] for k in z.files}
    except Exception as exc:  # BadZipFile, EOFError, zlib.error, CRC errors, bad headers, ...
        raise ValueError(f"{p}: not a readable {what} ({_short(exc)})") from None


def load_json(path: str | Path, what: str = "JSON file"):
    """The content of a JSON file; a missing, unreadable or damaged one is one ValueError naming it."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{p}: is a directory, not a {what}")
    try:
        return json.loads(p.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{p}: no such file (expected a {what})") from None
    except OSError as exc:
        raise ValueError(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"{p}: not a readable {what} ({_short(exc)})") from None


def read_csv_rows(path: str | Path, what: str = "CSV file") -> list[dict]:
    """The rows of a CSV file with a header, as written by `csv.DictWriter`.

    An unreadable file, one cut short (its last line has no line end, or a row has fewer or more
    cells than the header) or one that is not UTF-8 is one ValueError naming it.
    """
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ValueError(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not a readable {what} ({_short(exc)})") from None
    if text and not text.endswith("\n"):
        raise ValueError(f"{p}: damaged {what} (cut short: the last line is incomplete)")
    try:
        rows = list(csv.DictReader(io.StringIO(text, newline="")))
    except csv.Error as exc:
        raise ValueError(f"{p}: not a readable {what} ({_short(exc)})") from None
    for i, r in enumerate(rows, start=2):
        if None in r or None in r.values():
            raise ValueError(f"{p}: damaged {what} (line {i} has not as many cells as the header)")
    return rows


def _named(option: str | None, path) -> str:
    return f"{option} {path}" if option else str(path)


def _is_root(p: Path) -> bool:
    try:
        r = p.resolve()
    except (OSError, RuntimeError):
        return False
    return r == Path(r.anchor)


def _writable(folder: Path) -> bool:
    return os.access(folder, os.W_OK | os.X_OK)


def _first_existing(p: Path) -> Path:
    for q in (p, *p.parents):
        if os.path.lexists(q):
            return q
    return Path(".")


def _has_content(folder: Path) -> bool:
    """Whether a folder holds anything but a run lock file."""
    return any(p.name != LOCK_NAME for p in folder.iterdir())


def check_out_file(path: str | Path, option: str | None = None, overwrite: bool = False) -> Path:
    """Check a user-named output file before anything runs; a PathError naming ``option`` if

    the name is empty or the root, names a directory, a device or pipe (never replaced), an
    existing file without ``overwrite``, a folder that does not exist, is not a folder or is not
    writable. Symbolic links are followed (the write goes to their target). Returns ``path``.
    """
    if str(path) == "":
        raise PathError(f"{option or 'path'}: empty file name")
    p = Path(path)
    if _is_root(p):
        raise PathError(f"{_named(option, p)}: is the root directory, not a file name")
    try:
        target = write_target(p)
    except PathError as exc:
        raise PathError(f"{option}: {exc}" if option else str(exc)) from None
    if target.is_dir():
        raise PathError(f"{_named(option, p)}: is a directory, not a file name")
    if target.exists():
        if not target.is_file():
            raise PathError(
                f"{_named(option, p)}: not a regular file (a device, pipe or socket is never replaced)"
            )
        if not overwrite:
            raise _exists_error(p, option)
    folder = target.parent
    if not folder.exists():
        first = _first_existing(folder)
        if first.exists() and not first.is_dir():
            raise PathError(f"{_named(option, p)}: cannot write it: {first} is a file, not a folder")
        raise PathError(f"{_named(option, p)}: cannot write it: folder {folder} does not exist")
    if not folder.is_dir():
        raise PathError(f"{_named(option, p)}: cannot write it: {folder} is a file, not a folder")
    if not _writable(folder):
        raise PathError(f"{_named(option, p)}: cannot write it: folder {folder} is not writable")
    return p


def check_out_dir(path: str | Path, overwrite: bool = False, option: str = "--out") -> None:
    """Refuse an output directory, in one line naming ``option``, before anything is written:
    the root or an empty name; a file (or a file on the way to it); an existing non-empty one
    without ``overwrite``; one that is not writable, or whose first existing ancestor is not."""
    if str(path) == "":
        raise RunDirError(f"{option}: empty directory name")
    path = Path(path)
    if _is_root(path):
        raise RunDirError(f"{option} {path}: the root directory cannot be an output directory")
    if path.exists() and not path.is_dir():
        raise RunDirError(f"{option} {path}: output directory {path} exists and is not a directory")
    if path.is_dir():
        if _has_content(path) and not overwrite:
            raise RunDirError(
                f"output directory {path} already exists and is not empty "
                f"(choose another {option}, or pass --overwrite)"
            )
        if not _writable(path):
            raise RunDirError(f"{option} {path}: the directory is not writable")
        return
    if os.path.lexists(path):  # a dangling link
        raise RunDirError(f"{option} {path}: a symbolic link to nothing, not a directory")
    for parent in path.parents:  # the first existing ancestor must be a writable directory
        if parent.exists():
            if not parent.is_dir():
                raise RunDirError(f"{option} {path}: cannot create {path}: {parent} is not a directory")
            if not _writable(parent):
                raise RunDirError(f"{option} {path}: cannot create it: {parent} is not writable")
            break


def check_in_dir(path: str | Path, option: str, what: str = "run directory", write: str = "") -> Path:
    """An input directory: a PathError naming ``option`` if it is empty, missing or a file; with
    ``write`` (what the command writes there), also if it is not writable."""
    if str(path) == "":
        raise PathError(f"{option}: empty directory name")
    p = Path(path)
    if not p.exists():
        raise PathError(f"{option} {p}: no such {what}")
    if not p.is_dir():
        raise PathError(f"{option} {p}: is a file, not a {what}")
    if write and not _writable(p):
        raise PathError(f"{option} {p}: the {what} is not writable ({write} go into it)")
    return p
