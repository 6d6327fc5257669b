"""The fuzz targets' own contract (tests/python/fuzz/): every function of the header has a target,
the structs and statuses mirror the header, and, last of the directory (pytest runs its files in
name order), every C function was called, no handle is left, and LeakSanitizer finds nothing."""

from __future__ import annotations

import ctypes
import os
import re
from ctypes import c_int
from pathlib import Path

import pytest

from c_header import DECLARATIONS, HEADER_TEXT, STATUS_NAMES, struct_fields
from diffwam_exec import core
from fuzz_contract import (
    C,
    FUZZ_WARNINGS,
    LIVE_HANDLES,
    ROTATION_TOLERANCE,
    STATISTICS,
    TARGETS,
    ContinuityTolerance,
    MavlinkIds,
    QpInfo,
    QpSettings,
    TrackingModel,
    TransitionInfo,
    TransitionSettings,
)

pytestmark = FUZZ_WARNINGS


def test_the_python_rotation_tolerance_is_the_cores():
    from diffwam_exec import checks

    assert checks.ROTATION_TOLERANCE == core.ROTATION_TOLERANCE == ROTATION_TOLERANCE


def test_structs_mirror_the_header():
    """Field names and order of the mirrored structs are the header's (sizes follow from them)."""
    for struct in (ContinuityTolerance, TrackingModel, QpSettings, QpInfo, TransitionSettings, TransitionInfo,
                   MavlinkIds):
        c_name = "dwm_" + re.sub(r"(?<!^)([A-Z])", r"_\1", struct.__name__).lower()
        fields = struct_fields(HEADER_TEXT, c_name)
        mirrored = [name for name, _ in struct._fields_]
        if struct is TrackingModel:
            mirrored = ["error_dynamics", "jerk_noise_psd"]  # double[3][9] flattened here
        assert fields == mirrored, c_name


def declared_targets() -> dict[str, list[str]]:
    """The functions each target file's ``@fuzzes(...)`` names, read from the files themselves
    (whichever of them this run collected)."""
    targets = {}
    for path in sorted(Path(__file__).parent.glob("test_fuzz_*.py")):
        for names in re.findall(r"@fuzzes\(([^)]*)\)", path.read_text()):
            for name in re.findall(r'"(dwm_\w+)"', names):
                targets.setdefault(name, []).append(path.name)
    return targets


def test_every_c_function_has_a_fuzz_target():
    targets = declared_targets()
    missing = sorted(set(DECLARATIONS) - set(targets))
    assert not missing, f"C ABI functions without a fuzz target in tests/python/fuzz/: {missing}"
    unknown = sorted(set(targets) - set(DECLARATIONS))
    assert not unknown, f"fuzz targets for functions the header does not declare: {unknown}"
    assert set(TARGETS) <= set(targets)  # what ran registered itself as its file says


def test_header_statuses_are_named_by_the_core():
    for value, name in STATUS_NAMES.items():
        assert C["dwm_status_name"](value).decode() == name


def _leak_report(leak_check) -> tuple[bool, str]:
    """(whether LeakSanitizer completed its check, what it wrote to fd 2).

    The check runs in a forked child: should LeakSanitizer die (it stops every thread with
    ptrace-like tracing, which a sandbox can refuse, and then exits the whole process), the child
    dies, not this run, and its message is kept in a file instead of vanishing with the redirected
    fd 2 (a CI run once ended mid-file with exit 1 and no report). The child has only this thread;
    the file starts no threads of its own, so nothing the core allocated is referenced only from
    another thread's stack."""
    import sys
    import tempfile

    with tempfile.TemporaryFile() as report:
        sys.stdout.flush()
        sys.stderr.flush()
        child = os.fork()
        if child == 0:  # the child: check, then leave without running any Python clean-up
            try:
                os.dup2(report.fileno(), 2)
                leaks = leak_check()
                os._exit(100 + (1 if leaks else 0))
            finally:
                os._exit(99)
        _, status = os.waitpid(child, 0)
        report.seek(0)
        text = report.read().decode("utf-8", "replace")
    completed = os.WIFEXITED(status) and os.WEXITSTATUS(status) in (100, 101)
    if not completed:
        text += f"\n(the checking child ended with wait status {status:#x})"
    return completed, text


def test_zz_after_the_targets(request):
    """Runs last of the fuzz targets (this file's name sorts after theirs): every C function was
    called (when all the targets ran), nothing this file made is left, and under AddressSanitizer LeakSanitizer
    finds nothing unreachable that the core allocated.

    Python itself keeps a few objects LeakSanitizer cannot see referenced (its reports of them
    name only CPython frames: the interpreter is built without frame pointers, so a stack stops at
    its first CPython frame); a leak of the core's names a dwm_ or diffwam:: frame or the library.
    PYTHONMALLOC=malloc (tools/run-tests sets it) so that Python's objects are scanned at all."""
    assert not LIVE_HANDLES, f"{len(LIVE_HANDLES)} handles were not destroyed"
    selected = {item.name for item in request.session.items}
    one_process = "PYTEST_XDIST_WORKER" not in os.environ  # under -n the targets ran spread over workers
    if one_process and all(test in selected for tests in TARGETS.values() for test in tests):
        uncalled = sorted(name for name, function in C.items() if not function.calls)
        assert not uncalled, f"never called by their fuzz targets: {uncalled}"
    if os.environ.get("DIFFWAM_FUZZ_STATISTICS"):  # how often each call got each status
        for name, counts in STATISTICS.items():
            print(name, {STATUS_NAMES[status]: count for status, count in sorted(counts.items(), reverse=True)})
    try:
        leak_check = ctypes.CDLL(None).__lsan_do_recoverable_leak_check
    except AttributeError:
        pytest.skip("not running under LeakSanitizer")
    leak_check.restype = c_int
    completed, report = _leak_report(leak_check)
    if not completed:
        # The sanitizer could not run its check here (a sandbox refusing its thread tracing, most
        # often); ctest's run of the sanitized core still checks the C++ side for leaks at exit.
        pytest.skip("LeakSanitizer could not complete its check:\n" + report[-4000:])
    blocks = re.split(r"\n(?=(?:Direct|Indirect) leak of )", report)
    ours = [block for block in blocks if re.search(r"leak of .*allocated from", block)
            and re.search(r"\bdwm_\w+|diffwam::|libdiffwam_core", block)]
    assert not ours, "LeakSanitizer: the core leaked:\n" + "\n".join(ours)
