"""Results folders (SPEC §3): written whole or not at all.

:func:`save_results` writes into a temporary folder beside ``out`` and renames
it into place only once every file is complete; an existing ``out`` is replaced
only then.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from cspace_bayes.results import FitResult

__all__ = ["save_results", "write_folder_atomically"]


def write_folder_atomically(out, write) -> Path:
    """Call ``write(tmp_folder)``, then move the folder to ``out``, replacing it.

    If ``write`` raises, nothing is left behind and ``out`` is untouched.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        write(tmp)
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


def save_results(result: FitResult, out) -> Path:
    """Write ``summary.csv``, ``flags.csv`` and, for a posterior, ``posterior.nc`` to ``out``."""

    def write(folder: Path):
        result.summary().to_csv(folder / "summary.csv", index=False)
        result.flag_table().to_csv(folder / "flags.csv", index=False)
        if result.posterior is not None:
            result.posterior.to_netcdf(folder / "posterior.nc", engine="h5netcdf")

    return write_folder_atomically(out, write)
