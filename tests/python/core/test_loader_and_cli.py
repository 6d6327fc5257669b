"""The installed package finds its library, says what it looked for when it cannot, and the
command line runs."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import diffwam_exec
from diffwam_exec import core
from diffwam_exec.core import _library
def run_python(code: str, **env_overrides: str) -> subprocess.CompletedProcess:
    env = {**os.environ, **env_overrides}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)


def test_installed_package_carries_its_library():
    if os.environ.get(_library.ENV_VAR):
        pytest.skip(f"{_library.ENV_VAR} is set: testing a build tree, not an installed package")
    bundled = Path(diffwam_exec.__file__).parent / "lib" / _library.library_file_name()
    assert bundled.is_file()
    result = run_python("import diffwam_exec.core as c; print(c.version())")
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == diffwam_exec.__version__
    console_script = Path(sys.executable).with_name("diffwam-exec")
    assert console_script.is_file(), "pip install did not create the diffwam-exec command"
    sim = subprocess.run([str(console_script), "--lifting-demo"], capture_output=True, text=True, timeout=120)
    assert sim.returncode == 0, sim.stderr


def test_missing_library_names_every_place_it_looked(tmp_path):
    missing = tmp_path / "nowhere" / "libdiffwam_core.so"
    package_dir = tmp_path / "pkg"
    shutil.copytree(Path(diffwam_exec.__file__).parent, package_dir / "diffwam_exec",
                    ignore=shutil.ignore_patterns("lib", "__pycache__"))
    result = run_python("import diffwam_exec", DIFFWAM_CORE_LIBRARY=str(missing), PYTHONPATH=str(package_dir))
    assert result.returncode != 0
    assert "CoreLibraryNotFoundError" in result.stderr
    assert str(missing) in result.stderr
    assert str(package_dir / "diffwam_exec" / "lib") in result.stderr
    assert "DIFFWAM_CORE_LIBRARY" in result.stderr


def test_environment_variable_may_name_a_directory(tmp_path):
    library = Path(core._lib._name)
    shutil.copy(library, tmp_path / _library.library_file_name())
    result = run_python(
        "import diffwam_exec.core as c; print(c._lib._name)", DIFFWAM_CORE_LIBRARY=str(tmp_path)
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == str(tmp_path / _library.library_file_name())


def test_abi_version_matches():
    assert core.abi_version() == core.EXPECTED_ABI_VERSION
    assert core.status_name(-3) == "DWM_E_NON_FINITE"


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "diffwam_exec.cli", *args], capture_output=True, text=True, timeout=120)


def test_cli_runs_the_lifting_and_handoff_demo():
    result = cli("--lifting-demo")
    assert result.returncode == 0, result.stderr
    assert "capture-time lifting and handoff demo" in result.stdout
    assert "misplace the proposal by" in result.stdout
    assert "accepted: prefix covered up to sample" in result.stdout


def test_cli_without_a_job_is_a_usage_error():
    result = cli()
    assert result.returncode == 2
    assert "use --sim, --mavlink URL or --lifting-demo" in result.stderr
    assert cli("--lifting-demo", "--latency", "-1").returncode == 2
    assert cli("--sim", "--speedup", "0").returncode == 2
    bad_mission = cli("--sim", "--mission", "moon")
    assert bad_mission.returncode == 2 and "unknown mission 'moon'" in bad_mission.stderr
    assert cli("--mavlink", "udpin:127.0.0.1").returncode == 2
    assert diffwam_exec.__version__ in cli("--version").stdout
