"""Writing outputs without losing anybody's files.

Every folder that cspace_bayes writes (a results folder, a simulated task)
carries a marker file, :data:`MARKER`, that names its kind. An ``--out``
folder is written only when

- it does not exist, or is empty;
- or it carries the marker and holds nothing but the files that its kind
  writes, folders of ours (such as ``example/results`` inside a simulated
  ``example``) and files of ours (reports, denoised tables:
  :func:`is_report_file`, :func:`is_denoised_file`);
- or ``force`` is given: then a non-empty folder of any content is replaced.

Never, even with ``force``: the working directory or a folder that holds it,
the home folder, a file system's root, a symbolic link, an existing file in
place of a folder, or a folder that holds an input of the same command.

A file output (a report, a denoised table) is written only when it does not
exist, when it is recognisably one that cspace_bayes wrote, or with ``force``;
never over a folder or over an input of the same command.

Writes are atomic: the new content is made in a temporary folder or file
beside ``out`` and renamed into place once complete, so a failure leaves
``out`` as it was and nothing else behind.

Examples
--------
>>> import tempfile, pathlib
>>> root = pathlib.Path(tempfile.mkdtemp())
>>> out = write_folder_atomically(root / "R", "results", lambda f: (f / "summary.csv").touch())
>>> sorted(p.name for p in out.iterdir())
['.cspace-bayes', 'summary.csv']
>>> (root / "mine").mkdir(); (root / "mine" / "notes.txt").write_text("keep me")
7
>>> check_folder_out(root / "mine", "results")
Traceback (most recent call last):
...
cspace_bayes.errors.InputError: --out ...mine: the folder already exists ...
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from cspace_bayes.errors import InputError

__all__ = [
    "FOLDER_KINDS",
    "GENERATOR_TAG",
    "MARKER",
    "PARQUET_GENERATOR",
    "check_file_out",
    "check_folder_out",
    "is_denoised_file",
    "is_output_file",
    "is_report_file",
    "write_file_atomically",
    "write_folder_atomically",
]

MARKER = ".cspace-bayes"
"""The file that marks a folder as written by cspace_bayes; its first line names the kind."""

FOLDER_KINDS: dict[str, frozenset[str]] = {
    "results": frozenset(
        {
            "summary.csv",
            "flags.csv",
            "samples.csv",
            "noise_scales.csv",
            "task.toml",
            "demonstrations.csv",
            "posterior.nc",
            "report.html",
        }
    ),
    "simulation": frozenset(
        {"task.toml", "demonstrations.csv", "truth.csv", "true_configurations.csv"}
    ),
    "calibration": frozenset(
        {"calibration.toml", "calibration.csv", "scenes.csv", "calibration.png", "scenes"}
    ),
}
"""The names each kind of folder may hold besides the marker (and folders of ours)."""

GENERATOR_TAG = '<meta name="generator" content="cspace-bayes">'
"""The tag in a report's ``<head>`` by which it is known as ours."""

PARQUET_GENERATOR = {b"generator": b"cspace-bayes denoise"}
"""The schema metadata by which a denoised Parquet table is known as ours."""

_DENOISED_COLUMNS = ("y_denoised", "y_denoised_sd", "distance", "draws", "status")

_FORCE_HINT = "add --force to replace it and everything in it"


def is_report_file(path) -> bool:
    """Whether the file at ``path`` is a report that cspace_bayes wrote (its generator tag)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as handle:
            return GENERATOR_TAG in handle.read(4096)
    except OSError:
        return False


def is_denoised_file(path) -> bool:
    """Whether the file at ``path`` is a denoised table that cspace_bayes wrote: a CSV
    file whose header has the denoised columns, or a Parquet file with its generator key."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".parquet":
            import pyarrow.parquet as pq

            metadata = pq.read_schema(path).metadata or {}
            return all(metadata.get(k) == v for k, v in PARQUET_GENERATOR.items())
        with open(path, encoding="utf-8", errors="replace") as handle:
            header = handle.readline().strip().split(",")
    except Exception:  # unreadable, or not a Parquet file: not ours
        return False
    return all(name in header for name in _DENOISED_COLUMNS)


def is_output_file(path) -> bool:
    """Whether ``path`` is a file output of cspace_bayes (a report or a denoised table)."""
    path = Path(path)
    if path.is_symlink() or not path.is_file():
        return False
    if path.suffix.lower() in (".html", ".htm"):
        return is_report_file(path)
    return path.suffix.lower() in (".csv", ".parquet") and is_denoised_file(path)


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _marker_kind(folder: Path) -> str | None:
    """The kind named by ``folder``'s marker, or ``None`` where it has none."""
    marker = folder / MARKER
    if not marker.is_file():
        return None
    try:
        first = marker.read_text(encoding="utf-8").splitlines()[0].strip()
    except (OSError, UnicodeDecodeError, IndexError):
        return None
    kind = first.removeprefix("kind = ").strip('"')
    return kind if kind in FOLDER_KINDS else None


def _foreign_entries(folder: Path) -> list[Path]:
    """The entries below ``folder`` that cspace_bayes did not write (all, where unmarked)."""
    kind = _marker_kind(folder)
    if kind is None:
        return list(folder.iterdir())
    foreign = []
    for entry in sorted(folder.iterdir()):
        if entry.name == MARKER or (entry.name in FOLDER_KINDS[kind] and not entry.is_symlink()):
            continue
        if entry.is_dir() and not entry.is_symlink() and _marker_kind(entry) is not None:
            foreign += _foreign_entries(entry)
            continue
        if not is_output_file(entry):
            foreign.append(entry)
    return foreign


def _same_or_inside(path: Path, folder: Path) -> bool:
    return path == folder or path.is_relative_to(folder)


def _check_inputs_outside(out: Path, inputs: Iterable) -> None:
    resolved = out.resolve()
    for path in inputs:
        if path is None:
            continue
        if _same_or_inside(Path(path).resolve(), resolved):
            raise InputError(
                f"--out {out}: it holds {path}, an input of this command, which replacing it "
                "would delete; nothing was written. Name another --out"
            )


def check_folder_out(out, kind: str, *, force: bool = False, inputs: Iterable = ()) -> Path:
    """Refuse, with one clear message, an ``--out`` folder that writing would harm.

    Parameters
    ----------
    out : path
        The folder to be written (or replaced).
    kind : str
        The kind of folder to write, a key of :data:`FOLDER_KINDS`.
    force : bool
        Replace a non-empty folder whatever it holds (never the cases the module
        docstring lists as refused always).
    inputs : iterable of path
        The command's input files: ``out`` may not hold any of them.

    Returns
    -------
    pathlib.Path
        ``out``.

    Raises
    ------
    InputError
        Naming ``out``, what is wrong with it and what to do instead.
    """
    if kind not in FOLDER_KINDS:
        raise ValueError(f"unknown folder kind {kind!r}; known: {sorted(FOLDER_KINDS)}")
    out = Path(out)
    resolved = out.resolve()
    if _same_or_inside(Path.cwd().resolve(), resolved):
        raise InputError(
            f"--out {out}: that is the working directory or a folder that holds it, which "
            "cspace-bayes never replaces; nothing was written. Name a new folder, e.g. "
            f"--out {out / 'results'}"
        )
    if resolved == Path.home().resolve() or resolved == Path(resolved.anchor):
        raise InputError(
            f"--out {out}: that is the home folder or a file system's root, which cspace-bayes "
            "never replaces; nothing was written. Name a new folder inside it"
        )
    if out.is_symlink():
        raise InputError(
            f"--out {out}: it is a symbolic link, which cspace-bayes does not replace; nothing "
            "was written. Name the folder it points to, or a new one"
        )
    _check_inputs_outside(out, inputs)
    if not out.exists():
        return out
    if not out.is_dir():
        raise InputError(
            f"--out {out}: it is a file, not a folder, and cspace-bayes never replaces it with "
            "one; nothing was written. Name a folder that does not exist yet"
        )
    if force or not any(out.iterdir()):
        return out
    if _marker_kind(out) is None:
        raise InputError(
            f"--out {out}: the folder already exists and cspace-bayes did not write it (it has "
            f"no {MARKER} marker); nothing was written. Name a new folder, or {_FORCE_HINT}"
        )
    foreign = _foreign_entries(out)
    if foreign:
        names = ", ".join(str(p.relative_to(out)) for p in foreign[:5])
        more = f" and {len(foreign) - 5} more" if len(foreign) > 5 else ""
        raise InputError(
            f"--out {out}: the folder holds files that cspace-bayes did not write ({names}{more}); "
            f"nothing was written. Move them, name another --out, or {_FORCE_HINT}"
        )
    return out


def check_file_out(
    out,
    *,
    ours: Callable[[Path], bool],
    force: bool = False,
    inputs: Iterable = (),
) -> Path:
    """Refuse, with one clear message, an ``--out`` file that writing would harm.

    Parameters
    ----------
    out : path
        The file to be written (or replaced).
    ours : callable
        ``ours(path)`` is true for an existing file that cspace_bayes wrote
        (e.g. a report with its generator tag), which may be replaced.
    force : bool
        Overwrite an existing file that is not recognisably ours.
    inputs : iterable of path
        The command's input files, which are never overwritten.

    Returns
    -------
    pathlib.Path
        ``out``.

    Raises
    ------
    InputError
        Naming ``out``, what is wrong with it and what to do instead.
    """
    out = Path(out)
    resolved = out.resolve()
    for path in inputs:
        if path is not None and Path(path).resolve() == resolved:
            raise InputError(
                f"--out {out}: it is an input of this command, which cspace-bayes never "
                "overwrites; nothing was written. Name another file"
            )
    if out.is_dir():
        raise InputError(
            f"--out {out}: it is a folder, not a file; nothing was written. Name a file, e.g. "
            f"--out {out / 'out'}{out.suffix}"
        )
    if out.exists() and not force and not ours(out):
        raise InputError(
            f"--out {out}: the file already exists and cspace-bayes did not write it; nothing "
            "was written. Name another file, or add --force to overwrite it"
        )
    return out


def write_folder_atomically(
    out,
    kind: str,
    write: Callable[[Path], object],
    *,
    force: bool = False,
    inputs: Iterable = (),
) -> Path:
    """Call ``write(tmp_folder)``, then move the folder to ``out``, replacing it.

    ``out`` is checked first by :func:`check_folder_out` (with ``kind``, ``force``
    and ``inputs``), and the marker of ``kind`` is written into the new folder.
    If ``write`` raises, nothing is left behind and ``out`` is untouched.

    Returns
    -------
    pathlib.Path
        ``out``.
    """
    out = check_folder_out(out, kind, force=force, inputs=inputs)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        write(tmp)
        (tmp / MARKER).write_text(
            f'kind = "{kind}"\n# written by cspace-bayes; a folder with this file may be replaced '
            "by its next run\n",
            encoding="utf-8",
        )
        tmp.chmod(0o777 & ~_umask())  # mkdtemp makes the folder private; give it a usual mode
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            old.rmdir()
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def write_file_atomically(out, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp_path)`` for a file beside ``out``, then rename it to ``out``.

    The caller checks ``out`` first (:func:`check_file_out`). If ``write`` raises,
    the temporary file is removed and ``out`` is untouched.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    handle, name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=out.suffix, dir=out.parent)
    os.close(handle)
    tmp = Path(name)
    try:
        write(tmp)
        tmp.chmod(0o666 & ~_umask())  # mkstemp makes the file private; give it a usual mode
        tmp.replace(out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return out
