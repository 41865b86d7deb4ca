"""`make setup` is idempotent and names a missing prerequisite in one line."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SETUP = ROOT / "scripts" / "setup.sh"


def venv_snapshot() -> dict[str, tuple[int, int]]:
    """(mtime_ns, size) of every venv file; __pycache__ is left out because imports, not setup, write it."""
    snapshot = {}
    for path in (ROOT / ".venv").rglob("*"):
        if path.is_file() and "__pycache__" not in path.parts:
            stat = path.stat()
            snapshot[str(path)] = (stat.st_mtime_ns, stat.st_size)
    return snapshot


@pytest.mark.setup_check
def test_second_setup_changes_no_venv_file():
    subprocess.run(["bash", str(SETUP)], check=True, capture_output=True)  # make sure the venv is current
    before = venv_snapshot()
    rerun = subprocess.run(["bash", str(SETUP)], check=True, capture_output=True, text=True)
    after = venv_snapshot()
    changed = sorted(p for p in before.keys() | after.keys() if before.get(p) != after.get(p))
    assert not changed, f"a second setup changed {len(changed)} venv files, e.g. {changed[:5]}"
    assert "installing" not in rerun.stdout and "building" not in rerun.stdout, rerun.stdout


def run_setup_with_only(tmp_path: Path, tools: list[str]) -> subprocess.CompletedProcess:
    """Run setup with a PATH holding just `tools`, to play a machine that lacks the rest."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for tool in ["dirname", *tools]:
        # the real interpreter, not a pyenv shim that needs pyenv on PATH
        found = os.path.realpath(sys.executable) if tool == "python3" else shutil.which(tool)
        assert found, f"test needs {tool} on this machine"
        (bin_dir / tool).symlink_to(found)
    env = {"PATH": str(bin_dir), "HOME": os.environ.get("HOME", "/root")}
    return subprocess.run([shutil.which("bash"), str(SETUP)], env=env, capture_output=True, text=True)


@pytest.mark.parametrize(
    ("present", "named"),
    [
        ([], "Python 3.11 or 3.12"),
        (["python3"], "cmake"),
        (["python3", "cmake"], "a C compiler"),
    ],
)
def test_missing_prerequisite_stops_with_one_line_naming_it(tmp_path, present, named):
    result = run_setup_with_only(tmp_path, present)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "missing prerequisite" in lines[0] and named in lines[0], result.stderr
