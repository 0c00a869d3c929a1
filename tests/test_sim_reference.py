"""Today's controller against the traces recorded before the runtime was made faster
(tests/data/reference_traces.npz, written by tests/reference_traces.py at commit 2282444):
the speed-ups reorder no floating-point operation, so the traces agree to 1e-9 (they are
bit-identical on the machine that recorded them)."""

from pathlib import Path

import numpy as np
import pytest
from reference_traces import arrays, traces

REFERENCE = Path(__file__).parent / "data" / "reference_traces.npz"


@pytest.fixture(scope="module")
def now():
    return traces()


@pytest.mark.parametrize("case", ["reach", "push", "reach_noisy", "obstacle"])
def test_trace_equals_reference(now, case):
    recorded = np.load(REFERENCE)
    trace = now[case]
    for key, value in arrays(trace).items():
        expected = recorded[f"{case}/{key}"]
        assert value.shape == expected.shape, key
        np.testing.assert_allclose(value, expected, rtol=0, atol=1e-9, err_msg=f"{case}: {key}")
    assert list(trace.tree_status) == list(recorded[f"{case}/status"])
    assert [n or "" for n in trace.active_node] == list(recorded[f"{case}/node"])
