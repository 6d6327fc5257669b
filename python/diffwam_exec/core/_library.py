"""Finding and loading the core shared library.

Looked for, in order:
1. ``$DIFFWAM_CORE_LIBRARY``: the library file itself, or a directory holding it (a CMake build
   tree, e.g. ``build/``), for working on the core without reinstalling the package;
2. ``diffwam_exec/lib/`` inside the installed package, where ``pip install .`` puts it.
"""

from __future__ import annotations

import ctypes
import os
import sys
from pathlib import Path

from diffwam_exec.errors import CoreLibraryNotFoundError

ENV_VAR = "DIFFWAM_CORE_LIBRARY"


def library_file_name() -> str:
    if sys.platform == "darwin":
        return "libdiffwam_core.dylib"
    if sys.platform == "win32":
        return "diffwam_core.dll"
    return "libdiffwam_core.so"


def candidate_paths() -> list[Path]:
    name = library_file_name()
    candidates = []
    override = os.environ.get(ENV_VAR)
    if override:
        path = Path(override)
        candidates.append(path / name if path.is_dir() else path)
    candidates.append(Path(__file__).resolve().parents[1] / "lib" / name)  # diffwam_exec/lib in a wheel
    return candidates


def load_library() -> ctypes.CDLL:
    tried = []
    for path in candidate_paths():
        if not path.is_file():
            tried.append(f"{path} (no such file)")
            continue
        try:
            return ctypes.CDLL(str(path))
        except OSError as error:
            tried.append(f"{path} ({error})")
    raise CoreLibraryNotFoundError(
        "cannot load the diffwam core library; looked for:\n  "
        + "\n  ".join(tried)
        + f"\nInstall the package with `pip install .` (it builds the core), or set {ENV_VAR} "
        "to the library file or to a CMake build directory that holds it."
    )
