import pytest

from btmg_oc.robot import load_robot


@pytest.fixture(scope="session")
def robot():
    return load_robot("iiwa14", tool="peg45")
