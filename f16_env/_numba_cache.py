"""Drop this project's numba caches when any of its sources changed.

numba's ``cache=True`` checks only the file that defines a function. The project's kernels
compile in functions and layout constants from other modules (the CLOE wrapper's step inlines
the estimator's, the estimator inlines the model's right-hand side), so after an edit of one
module a cached kernel of another could keep running the old code. :func:`refresh` keeps a stamp
of every source file's size and modification time next to the caches and removes the project's
cache files when the stamp changes (an editable install after ``git pull``, a developer's edit).
It only touches ``__pycache__/*.nbi`` / ``*.nbc`` inside the project's own packages, and does
nothing where they are not writable.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Final

PACKAGES: Final = ("f16_env", "estimators", "agents", "benchmarks")


def _stamp(root: Path) -> str:
    digest = hashlib.sha1()
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            stat = path.stat()
            digest.update(f"{path.relative_to(root)}:{stat.st_size}:{stat.st_mtime_ns};".encode())
    return digest.hexdigest()


def refresh(root: Path | None = None) -> bool:
    """Remove the project's numba cache files if a source changed since the last call.

    Parameters
    ----------
    root : Path, optional
        Directory holding the packages (default: the parent of ``f16_env``).

    Returns
    -------
    bool
        True if cache files were looked for and removed (the stamp had changed).
    """
    root = Path(__file__).resolve().parent.parent if root is None else Path(root)
    try:
        stamp_file = root / "f16_env" / "__pycache__" / "numba_sources.stamp"
        stamp = _stamp(root)
        if stamp_file.exists() and stamp_file.read_text() == stamp:
            return False
        for package in PACKAGES:
            for pattern in ("*.nbi", "*.nbc"):
                for cached in (root / package).rglob(f"__pycache__/{pattern}"):
                    cached.unlink(missing_ok=True)
        stamp_file.parent.mkdir(exist_ok=True)
        stamp_file.write_text(stamp)
        return True
    except OSError:  # a read-only install: its sources do not change either
        return False
