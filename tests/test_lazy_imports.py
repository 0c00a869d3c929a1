"""Describing a task loads neither the simulator nor scipy.stats: `btmg-oc task NAME` starts
in well under a second (the figures are `python -m benchmarks --only cli`)."""

import subprocess
import sys

import pytest

HEAVY = ("pydrake", "scipy.stats", "sklearn", "torch", "optuna")


@pytest.mark.parametrize("name", ["obstacle", "push"])
def test_task_description_imports_no_simulator(name):
    code = (
        "import sys\n"
        "from btmg_oc.tasks import get_task\n"
        "from btmg_oc.sim.episode import EpisodeResult, Trace\n"
        f"assert get_task({name!r}).describe()\n"
        f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == ""
