"""A clone under a ROS 2 workspace's src/ builds with colcon itself, with the README's command (bug 9).

The repository root is package `nwm`, and colcon's recursive crawl stops descending at a package, so a plain
`colcon build` never finds `msg_defs/nwm_msgs`; naming msg_defs as a second base path finds both. The workspace
here holds a symlink to this checkout, and colcon is the one `make setup` installs (requirements-build.txt), run
against the venv's ROS wheels the way setup.sh builds nwm_msgs. `colcon list` takes a second; `colcon build`
compiles nwm_msgs' type supports (47 s on the 2-core machine beside other jobs, nearly four minutes beside a
training at high priority), so it is marked slow: CI runs it, `-m "not slow"` leaves it out locally.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
VENV = Path(sys.prefix)
COLCON = VENV / "bin" / "colcon"
BASE_PATHS = ["src", "src/nwm/msg_defs"]  # the README's workspace command, checked against it below


@pytest.fixture
def workspace(tmp_path) -> Path:
    if not COLCON.exists():
        reason = f"colcon not found at {COLCON}: run `make setup` (requirements-build.txt pins it)"
        if os.environ.get("CI") == "true":
            pytest.fail(reason)
        pytest.skip(reason)
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "nwm").symlink_to(ROOT, target_is_directory=True)
    return tmp_path


def colcon(workspace: Path, *args: str, timeout_s: float = 60.0) -> str:
    """Run colcon in the workspace with the venv as the ROS underlay and no user-level colcon defaults."""
    env = {**os.environ, "AMENT_PREFIX_PATH": str(VENV), "CMAKE_PREFIX_PATH": str(VENV),
           "PATH": f"{VENV / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}", "COLCON_HOME": str(workspace / ".colcon")}
    result = subprocess.run([str(COLCON), *args], cwd=workspace, env=env, capture_output=True, text=True,
                            timeout=timeout_s)
    assert result.returncode == 0, f"colcon {' '.join(args)} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result.stdout


def packages(listing: str) -> dict[str, tuple[str, str]]:
    """`colcon list` lines (name, path, type) as {name: (path, type)}."""
    return {name: (path, kind) for name, path, kind in (line.split("\t") for line in listing.splitlines() if line)}


def test_the_readme_command_is_the_one_tested():
    assert f"colcon build --base-paths {' '.join(BASE_PATHS)}" in (ROOT / "README.md").read_text()


def test_colcon_finds_both_packages_with_msg_defs_as_a_second_base_path(workspace):
    assert packages(colcon(workspace, "list")) == {"nwm": ("src/nwm", "(ros.ament_python)")}  # the bug: no nwm_msgs
    assert packages(colcon(workspace, "list", "--base-paths", *BASE_PATHS)) == {
        "nwm": ("src/nwm", "(ros.ament_python)"),
        "nwm_msgs": ("src/nwm/msg_defs/nwm_msgs", "(ros.ament_cmake)"),
    }


@pytest.mark.slow
def test_colcon_build_installs_the_node_its_parameters_and_the_interfaces(workspace):
    colcon(workspace, "build", "--base-paths", *BASE_PATHS, "--event-handlers", "desktop_notification-", "status-",
           "--cmake-args", "-DBUILD_TESTING=OFF", f"-DPython3_EXECUTABLE={sys.executable}", timeout_s=900.0)
    install = workspace / "install"
    for installed in ("nwm/lib/nwm/nwm_node", "nwm/share/nwm/config/nwm_node.yaml", "nwm/share/nwm/package.xml",
                      "nwm/share/ament_index/resource_index/packages/nwm",
                      "nwm_msgs/share/ament_index/resource_index/packages/nwm_msgs"):
        assert (install / installed).exists(), f"colcon build did not install {installed}"
    # the workspace's own nwm_msgs, not the venv's copy, once its setup script is sourced
    probe = ("import nwm_msgs; from nwm_msgs.srv import PredictFutures, ScorePaths; "
             "from nwm_msgs.action import PlanTrajectory; print(nwm_msgs.__file__)")
    result = subprocess.run(["bash", "-c", f'source "{install}/setup.bash" && "{sys.executable}" -c "{probe}"'],
                            env={**os.environ, "AMENT_PREFIX_PATH": str(VENV)}, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().startswith(str(install / "nwm_msgs")), result.stdout
