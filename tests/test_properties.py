"""Property-based tests (Hypothesis) of the input parsers and checks: whatever comes in, they
answer with a value or `BtmgError`, never another exception."""

import argparse
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from btmg_oc import BtmgError
from btmg_oc.bt.parameters import Parameter, ParameterSpace
from btmg_oc.cli import SEED, _integer
from btmg_oc.perf.query_policy import parse_mu
from btmg_oc.validation import check_variation_vector, parse_assignments

NAMES = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8)
FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64)
ANY_TEXT = st.text(max_size=20)


@given(st.dictionaries(NAMES, FINITE, max_size=6))
def test_name_value_pairs_round_trip(values):
    pairs = [f"{name}={value!r}" for name, value in values.items()]
    assert parse_assignments(pairs, "theta") == values


@given(st.lists(ANY_TEXT, max_size=5))
def test_name_value_parser_answers_a_dict_or_btmg_error(pairs):
    try:
        out = parse_assignments(pairs, "theta")
    except BtmgError as exc:
        assert str(exc).startswith("--theta")
    else:
        assert len(out) == len(pairs) and all(math.isfinite(x) for x in out.values())


@given(NAMES, FINITE, FINITE)
def test_a_name_given_twice_is_refused(name, a, b):
    try:
        parse_assignments([f"{name}={a!r}", f"{name}={b!r}"], "variation")
    except BtmgError as exc:
        assert "given twice" in str(exc)
    else:
        raise AssertionError("a repeated name was accepted")


BOUNDS = np.array([[0.0, 1.0], [-2.0, 2.0], [0.05, 0.3]])


@given(st.one_of(st.lists(st.one_of(st.floats(), st.integers(), ANY_TEXT, st.none()), max_size=5), ANY_TEXT, st.none()))
def test_variation_check_answers_a_valid_vector_or_btmg_error(value):
    try:
        v = check_variation_vector(value, BOUNDS, ("a", "b", "c"))
    except BtmgError as exc:
        assert str(exc).startswith("variation")
    else:
        assert v.shape == (3,) and np.all(np.isfinite(v))
        assert np.all(v >= BOUNDS[:, 0]) and np.all(v <= BOUNDS[:, 1])


@given(st.lists(FINITE, min_size=3, max_size=3))
def test_variation_check_accepts_exactly_the_box(values):
    inside = all(lo <= x <= hi for x, (lo, hi) in zip(values, BOUNDS))
    try:
        check_variation_vector(values, BOUNDS, ("a", "b", "c"))
    except BtmgError:
        assert not inside
    else:
        assert inside


SPACE = ParameterSpace((Parameter("x", -1.0, 1.0, "m"), Parameter("y", 0.0, 0.5, "m")), label="theta")


@given(
    st.one_of(
        st.dictionaries(st.sampled_from(["x", "y", "z"]), st.one_of(st.floats(), ANY_TEXT), max_size=3),
        st.lists(st.floats(), max_size=3),
        ANY_TEXT,
    )
)
def test_parameter_space_answers_a_valid_theta_or_btmg_error(value):
    try:
        theta = SPACE.validate(value)
    except BtmgError:
        return
    assert theta.shape == (2,) and np.all(theta >= SPACE.lower) and np.all(theta <= SPACE.upper)


@given(st.one_of(ANY_TEXT, st.floats(), st.integers(), st.none(), st.booleans()))
def test_mu_parser_answers_a_factor_and_base_or_btmg_error(mu):
    try:
        factor, base = parse_mu(mu)
    except BtmgError as exc:
        assert str(exc).startswith("mu:")
    else:
        assert factor > 0 and math.isfinite(factor) and base in (None, "range", "std")


@settings(max_examples=200)
@given(ANY_TEXT)
def test_integer_options_answer_an_int_in_range_or_an_argparse_error(text):
    for parse, low, high in ((SEED, 0, 2**32 - 1), (_integer(1, 100), 1, 100)):
        try:
            value = parse(text)
        except argparse.ArgumentTypeError as exc:
            assert str(exc).startswith("expected")
        else:
            assert isinstance(value, int) and low <= value <= high
