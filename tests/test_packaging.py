"""`pip install .` (a wheel, not only -e) carries robots/ and problems/ and loads from them."""

import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_wheel_ships_data_and_loads_robot(tmp_path):
    wheel_dir = tmp_path / "wheel"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(wheel_dir), str(REPO)],
        check=True,
        timeout=300,
    )
    (wheel,) = wheel_dir.glob("btmg_oc-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "btmg_oc/_data/robots/iiwa14/iiwa14.urdf" in names
    assert "btmg_oc/_data/robots/panda/robot.toml" in names  # its URDF and meshes: example-robot-data
    assert "btmg_oc/_data/robots/tools/peg45.urdf" in names
    assert "btmg_oc/_data/problems/README.md" in names
    assert "btmg_oc/py.typed" in names  # PEP 561: type checkers read the package's annotations

    site = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target", str(site), str(wheel)],
        check=True,
        timeout=300,
    )
    code = (
        "import btmg_oc, btmg_oc.resources as r; from btmg_oc.robot import load_robot;"
        "print(btmg_oc.__file__); print(r.data_dir('robots')); print(load_robot().frame_pose([0]*7).translation[2])"
    )
    # Run outside the checkout, with the installed copy first on the path.
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
        env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
    )
    file_line, data_line, z_line = out.stdout.split()
    assert file_line.startswith(str(site))
    assert data_line == str(site / "btmg_oc" / "_data" / "robots")
    assert abs(float(z_line) - 1.406) < 1e-12
