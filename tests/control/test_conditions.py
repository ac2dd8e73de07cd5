"""The shared condition record (Ch.5 (5.12), (5.15); Ch.6 (6.20)): margin and verdict."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ampc.control.almpc_design import ROUNDING, Inequality
from ampc.control.conditions import Condition
from ampc.control.lipschitz_nmpc import ConditionCheck

finite = st.floats(-1e6, 1e6, allow_nan=False)


@given(lhs=finite, rhs=finite)
def test_margin_and_exact_verdicts(lhs, rhs):
    le = Condition("c", lhs, rhs)
    lt = Condition("c", lhs, rhs, relation="<")
    assert le.margin == rhs - lhs
    assert le.holds == (lhs <= rhs)
    assert lt.holds == (lhs < rhs)
    d = le.as_dict()
    assert set(d) == {"equation", "lhs", "rhs", "margin", "holds"}
    assert d["margin"] == le.margin and d["holds"] == le.holds


@given(rhs=finite, rel=st.floats(0.0, 3.0))
def test_relative_tolerance_is_rounding_only(rhs, rel):
    tol = 1e-9
    scale = max(1.0, abs(rhs))
    lhs = rhs + rel * tol * scale  # lhs above rhs by rel tolerances
    c = Condition("c", lhs, rhs, tolerance=tol)
    if rel < 0.99:
        assert c.holds  # within rounding
    elif rel > 1.01:
        assert not c.holds
    assert Condition("c", rhs - 1.0, rhs, tolerance=tol).holds


def test_both_chapters_use_the_record_with_their_rounding():
    assert ConditionCheck is Condition and Inequality is Condition
    assert ROUNDING == 1e-9
    # a margin of -1e-12 on a rhs of 1: Ch.6 (relative 1e-9) holds, Ch.5 (exact) does not
    assert Condition("6.20c", 1.0 + 1e-12, 1.0, tolerance=ROUNDING).holds
    assert not Condition("5.12a", 1.0 + 1e-12, 1.0).holds
    assert not Condition("5.15", 1.0, 1.0, relation="<").holds
    assert Condition("5.12a", 1.0, 1.0).holds


def test_invalid_records_are_refused():
    with pytest.raises(ValueError, match="relation"):
        Condition("c", 0.0, 1.0, relation=">=")
    with pytest.raises(ValueError, match="tolerance"):
        Condition("c", 0.0, 1.0, tolerance=-1.0)
    with pytest.raises(TypeError, match="lhs"):
        Condition("c", "abc", 1.0)  # type: ignore[arg-type]
    assert not Condition("c", math.nan, 1.0).holds
