"""The tool-down workspace survey (`btmg-oc robot --workspace`): every point it reports
reachable is one the project's IK reaches with the tool down, the base's axis and points
beyond the arm's reach are not; a coarse grid keeps it to a few seconds."""

from __future__ import annotations

import numpy as np
import pytest

from btmg_oc.cli import main
from btmg_oc.errors import BtmgError
from btmg_oc.robot import load_robot, solve_ik
from btmg_oc.robot.workspace import tool_down_workspace


@pytest.fixture(scope="module")
def panda_slice():
    robot = load_robot("panda", base_position=(-0.05, 0.0, 0.0))
    return robot, tool_down_workspace(robot, heights=(0.15,), step=0.25, attempts=2)


def test_reported_points_are_reached_tool_down(panda_slice):
    robot, space = panda_slice
    (s,) = space.slices
    assert space.base_position == (-0.05, 0.0, 0.0) and s.z == 0.15
    X, Y = np.meshgrid(s.x, s.y)
    points = np.c_[X[s.reachable], Y[s.reachable]]
    assert 4 <= len(points) < s.reachable.size
    for x, y in points[:: max(1, len(points) // 4)]:  # a few of them, solved again independently
        q = solve_ik(robot, [x, y, 0.15], "down").q
        pose = robot.frame_pose(q)
        assert np.linalg.norm(pose.translation - [x, y, 0.15]) < 1e-5
        assert np.allclose(pose.rotation[:, 2], [0.0, 0.0, -1.0], atol=1e-4)  # the tool's axis points down
        assert robot.limits.contains(q)
    lo, hi = s.radius_range((-0.05, 0.0))
    assert 0.0 < lo < hi < 1.0  # not on the base's axis; within the arm's reach
    assert s.x_range()[1] <= hi - 0.05 + 1e-9


def test_summary_and_map_name_the_robot_and_heights(panda_slice):
    _, space = panda_slice
    text = space.summary()
    assert text.startswith("panda+peg45, base at [-0.05, 0, 0] m") and "z = 0.150 m:" in text
    rows = space.maps().splitlines()[1:]
    assert len(rows) == len(space.slices[0].y) and sum(r.count("#") for r in rows) == space.slices[0].count


def test_cli_workspace(capsys):
    assert main(["robot", "--robot", "iiwa14", "--workspace", "--heights", "0.3", "--step", "0.3", "--map"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("iiwa14+peg45, base at [0, 0, 0] m") and "z = 0.300 m:" in out and "B" in out
    for bad in ({"step": 0.0}, {"attempts": 0}, {"heights": ()}):
        with pytest.raises(BtmgError, match=next(iter(bad))):
            tool_down_workspace(load_robot("iiwa14"), **bad)
