"""ParameterSpace: θ_e -> blackboard binding and every refusal."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from btmg_oc.bt import Blackboard, Parameter, ParameterSpace
from btmg_oc.errors import BtmgError

SPACE = ParameterSpace(
    (
        Parameter("via_1_y", 0.3, 0.6, "m"),
        Parameter("via_1_z", 0.1, 0.5, "m", key="via1_z"),
        Parameter("threshold_1", 0.05, 0.4, "m"),
        Parameter("mg_type", 0, 1, kind="intrinsic"),
        Parameter("gain", 100.0, 1000.0, "N/m"),
    )
)
GOOD = [0.45, 0.2, 0.1, 500.0]


def test_space_shape():
    assert SPACE.dim == 4
    assert SPACE.names == ("via_1_y", "via_1_z", "threshold_1", "gain")
    assert SPACE.keys == ("via_1_y", "via1_z", "threshold_1", "gain")
    np.testing.assert_array_equal(SPACE.bounds, [[0.3, 0.6], [0.1, 0.5], [0.05, 0.4], [100.0, 1000.0]])
    assert SPACE.bounds.shape == (4, 2)
    assert [p.name for p in SPACE.intrinsic] == ["mg_type"]
    assert SPACE["gain"].unit == "N/m"
    assert np.all(SPACE.center() >= SPACE.lower) and np.all(SPACE.center() <= SPACE.upper)
    with pytest.raises(dataclasses.FrozenInstanceError):
        SPACE.parameters = ()  # type: ignore[misc]


def test_bind_writes_blackboard_keys_and_to_dict():
    bb = Blackboard()
    written = SPACE.bind(np.array(GOOD), bb)
    assert written == {"via_1_y": 0.45, "via1_z": 0.2, "threshold_1": 0.1, "gain": 500.0}
    assert bb.get("via1_z") == 0.2 and "via_1_z" not in bb and "mg_type" not in bb
    assert SPACE.to_dict(GOOD) == {"via_1_y": 0.45, "via_1_z": 0.2, "threshold_1": 0.1, "gain": 500.0}
    np.testing.assert_array_equal(SPACE.from_dict(SPACE.to_dict(GOOD)), GOOD)
    # bounds are inclusive
    SPACE.validate([0.3, 0.5, 0.05, 1000.0])


@pytest.mark.parametrize(
    ("theta", "message"),
    [
        ([0.45, 0.2, 0.5, 500.0], r"^theta\[2\] \(threshold_1\): expected a value in \[0.05, 0.4\] m, got 0.5$"),
        (
            [0.45, 0.2, 0.1],
            r"theta: expected 4 values \(via_1_y, via_1_z, threshold_1, gain\), "
            r"got 3 values",
        ),
        (
            [0.45, float("nan"), 0.1, 500.0],
            r"theta\[1\] \(via_1_z\): expected a finite value in \[0.1, 0.5\] m, got nan",
        ),
        ([0.45, 0.2, 0.1, float("inf")], r"theta\[3\] \(gain\): expected a finite value"),
        ([0.45, 0.2, 0.1, 50.0], r"theta\[3\] \(gain\): expected a value in \[100, 1000\] N/m"),
        ([0.45, "0.2", 0.1, 500.0], r"theta\[1\] \(via_1_z\): expected a value in"),
        ([[0.45, 0.2, 0.1, 500.0]], r"theta: expected a flat sequence"),
        ("0.45", r"theta: expected 4 values"),
        (
            {"via_1_y": 0.45, "via_1_z": 0.2, "gain": 500.0},
            r"theta: missing 'threshold_1'; expected the keys via_1_y, via_1_z, threshold_1, gain",
        ),
        ({"via_1_y": 0.45, "via_1_z": 0.2, "threshold_1": 0.1, "gain": 500.0, "x": 1.0}, r"theta: 'x' is unknown"),
        (
            {"via_1_y": 0.45, "via_1_z": 0.2, "threshold_1": 0.1, "gain": 500.0, "mg_type": 1.0},
            r"theta: 'mg_type' is intrinsic, not part of θ",
        ),
    ],
)
def test_refusals_name_field_and_expected_form(theta, message):
    bb = Blackboard()
    with pytest.raises(BtmgError, match=message):
        SPACE.bind(theta, bb)
    assert list(bb.keys()) == []  # nothing written when refused


def test_bind_vector_elements():
    space = ParameterSpace.of(
        Parameter("via_y", 0.0, 0.6, "m", key="via[1]"),
        Parameter("via_z", 0.0, 0.5, "m", key="via[2]"),
    )
    bb = Blackboard({"via": [0.5, 0.0, 0.0]})
    before = bb.get("via")
    assert space.bind([0.3, 0.4], bb) == {"via[1]": 0.3, "via[2]": 0.4}
    np.testing.assert_allclose(bb.get("via"), [0.5, 0.3, 0.4])
    assert before == [0.5, 0.0, 0.0]  # the old value is replaced, not changed in place
    with pytest.raises(
        BtmgError,
        match=r"blackboard\['via'\]: parameter 'via_y' sets element 1; "
        "set the whole vector first",
    ):
        space.bind([0.3, 0.4], Blackboard())
    short = Blackboard({"via": [0.5, 0.0]})
    with pytest.raises(BtmgError, match="sets element 2, but the vector has 2 elements"):
        space.bind([0.3, 0.4], short)
    np.testing.assert_allclose(short.get("via"), [0.5, 0.0])  # nothing written


def test_space_pickles():
    assert pickle.loads(pickle.dumps(SPACE)) == SPACE


def test_parameter_and_space_definitions_are_checked():
    with pytest.raises(BtmgError, match=r"'a': expected lower <= upper"):
        Parameter("a", 1.0, 0.0)
    with pytest.raises(BtmgError, match=r"'a': lower: expected a finite number"):
        Parameter("a", float("nan"), 1.0)
    with pytest.raises(BtmgError, match=r"kind: expected 'intrinsic' or 'extrinsic'"):
        Parameter("a", 0.0, 1.0, kind="other")  # type: ignore[arg-type]
    with pytest.raises(BtmgError, match="appears twice"):
        ParameterSpace.of(Parameter("a", 0, 1), Parameter("a", 0, 2))
    with pytest.raises(BtmgError, match="bind the blackboard key 'k'"):
        ParameterSpace.of(Parameter("a", 0, 1, key="k"), Parameter("b", 0, 1, key="k"))
    with pytest.raises(BtmgError, match="binds an element of 'v', which another parameter"):
        ParameterSpace.of(Parameter("a", 0, 1, key="v"), Parameter("b", 0, 1, key="v[0]"))
    with pytest.raises(BtmgError, match="blackboard: expected a btmg_oc.bt.Blackboard"):
        SPACE.bind(GOOD, {})  # type: ignore[arg-type]
