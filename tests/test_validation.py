"""ampc._validation: accepted inputs come back as fresh float arrays, bad ones name the argument."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ampc._validation import (
    NonNumericError,
    as_array,
    as_int,
    as_matrix,
    as_points,
    as_rng,
    as_scalar,
    as_seed,
    as_spd,
    as_state_space,
    as_vector,
    read_only,
)

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
small = st.integers(0, 5)


def _vectors(n: int | None = None):
    size = small if n is None else st.just(n)
    return size.flatmap(lambda k: hnp.arrays(np.float64, (k,), elements=finite))


def _matrices():
    shapes = st.tuples(small, small)
    return shapes.flatmap(lambda s: hnp.arrays(np.float64, s, elements=finite))


# ----------------------------------------------------------------------- accepted input


@settings(max_examples=50, deadline=None)
@given(v=_vectors())
def test_vector_roundtrip_is_a_float_copy(v: np.ndarray) -> None:
    out = as_vector("v", v)
    assert out.dtype == np.float64 and out.shape == v.shape
    np.testing.assert_array_equal(out, v)
    assert not np.shares_memory(out, v)
    np.testing.assert_array_equal(as_vector("v", v.tolist(), v.size), v)


@settings(max_examples=50, deadline=None)
@given(M=_matrices())
def test_matrix_roundtrip_is_a_float_copy(M: np.ndarray) -> None:
    out = as_matrix("M", M, M.shape)
    assert out.dtype == np.float64 and out.shape == M.shape
    np.testing.assert_array_equal(out, M)
    assert not np.shares_memory(out, M)
    assert as_matrix("M", M, (None, M.shape[1])).shape == M.shape
    assert as_matrix("M", M, (M.shape[0], None)).shape == M.shape


@settings(max_examples=50, deadline=None)
@given(data=st.data(), dim=st.integers(1, 4), k=st.integers(1, 5))
def test_points_single_and_many(data: st.DataObject, dim: int, k: int) -> None:
    X = data.draw(hnp.arrays(np.float64, (k, dim), elements=finite))
    pts, single = as_points("x", X, dim)
    assert pts.shape == (k, dim) and not single and not np.shares_memory(pts, X)
    pts, single = as_points("x", X[0], dim)
    assert pts.shape == (1, dim) and single
    np.testing.assert_array_equal(pts[0], X[0])


@settings(max_examples=50, deadline=None)
@given(x=finite)
def test_scalar_accepts_numbers_and_one_element_arrays(x: float) -> None:
    assert as_scalar("x", x) == x
    assert as_scalar("x", np.array([x])) == x
    assert as_scalar("x", np.float32(1.5)) == 1.5
    assert isinstance(as_scalar("x", 3), float)
    if x > 0:
        assert as_scalar("x", x, positive=True) == x
    if x >= 0:
        assert as_scalar("x", x, nonnegative=True) == x


@settings(max_examples=50, deadline=None)
@given(n=st.integers(-3, 10), minimum=st.integers(-2, 3))
def test_int_accepts_ints_from_minimum(n: int, minimum: int) -> None:
    if n >= minimum:
        assert as_int("n", n, minimum=minimum) == n
        assert type(as_int("n", np.int64(n), minimum=minimum)) is int
    else:
        with pytest.raises(ValueError, match=rf"^n must be an int >= {minimum}"):
            as_int("n", n, minimum=minimum)


@settings(max_examples=50, deadline=None)
@given(data=st.data(), n=st.integers(1, 4))
def test_spd_returns_the_symmetrised_matrix(data: st.DataObject, n: int) -> None:
    G = data.draw(hnp.arrays(np.float64, (n, n), elements=st.floats(-3, 3)))
    P = G @ G.T + np.eye(n)
    noisy = P + 1e-12 * np.triu(np.ones((n, n)), 1)
    out = as_spd("P", noisy, n)
    np.testing.assert_array_equal(out, out.T)
    np.testing.assert_allclose(out, P, atol=1e-11)
    assert not np.shares_memory(out, noisy)
    assert as_spd("P", P - np.eye(n) * 0.0, semidefinite=True).shape == (n, n)


def test_scalar_promotion_and_array_copy() -> None:
    np.testing.assert_array_equal(as_vector("x", 2.0, allow_scalar=True), [2.0])
    np.testing.assert_array_equal(as_vector("x", 2.0, 1, allow_scalar=True), [2.0])
    a = np.arange(3)
    out = as_array("a", a)
    assert out.dtype == np.float64 and not np.shares_memory(out, a)
    assert as_spd("Z", np.zeros((2, 2)), semidefinite=True).shape == (2, 2)


# ---------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: as_vector("x0", [[1.0, 2.0]]), r"^x0 must be 1-D, got shape \(1, 2\)"),
        (lambda: as_vector("x0", 1.0), r"^x0 must be 1-D"),
        (lambda: as_vector("x0", 1.0, 2, allow_scalar=True), r"^x0 must have shape \(2,\)"),
        (lambda: as_vector("x0", [1.0, 2.0, 3.0], 2), r"^x0 must have shape \(2,\), got \(3,\)"),
        (lambda: as_vector("x0", [1.0, np.nan]), r"^x0 contains NaN or inf"),
        (lambda: as_vector("x0", [np.inf]), r"^x0 contains NaN or inf \(non-finite"),
        (lambda: as_matrix("A", [1.0, 2.0]), r"^A must be 2-D, got shape \(2,\)"),
        (lambda: as_matrix("A", np.ones((2, 3)), square=True), r"^A must be square"),
        (lambda: as_matrix("A", np.ones((2, 3)), (2, 2)), r"^A must have shape \(2, 2\)"),
        (lambda: as_matrix("A", np.ones((2, 3)), (None, 2)), r"^A must have shape \(\*, 2\)"),
        (lambda: as_matrix("A", [[np.nan]]), r"^A contains NaN or inf"),
        (lambda: as_points("x", np.ones(3), 2), r"^x must have shape \(2,\) or \(k, 2\)"),
        (lambda: as_points("x", np.ones((2, 2, 2)), 2), r"^x must have shape"),
        (lambda: as_points("x", [[0.0, np.inf]], 2), r"^x contains NaN or inf"),
        (lambda: as_scalar("dt", [1.0, 2.0]), r"^dt must be a scalar, got shape \(2,\)"),
        (lambda: as_scalar("dt", np.nan), r"^dt must be finite"),
        (lambda: as_scalar("dt", 0.0, positive=True), r"^dt must be finite and > 0"),
        (lambda: as_scalar("dt", np.inf, positive=True), r"^dt must be finite and > 0"),
        (lambda: as_scalar("tol", -1e-3, nonnegative=True), r"^tol must be finite and >= 0"),
        (lambda: as_int("N", 0), r"^N must be an int >= 1, got 0"),
        (lambda: as_int("N", 2.0), r"^N must be an int >= 1"),
        (lambda: as_int("N", True), r"^N must be an int >= 1"),
        (lambda: as_int("N", "3"), r"^N must be an int >= 1"),
        (lambda: as_spd("P", [[1.0, 0.5], [0.0, 1.0]]), r"^P must be symmetric"),
        (lambda: as_spd("P", -np.eye(2)), r"^P must be positive definite"),
        (lambda: as_spd("P", np.diag([1.0, 1e-20])), r"^P must be positive definite"),
        (lambda: as_spd("P", np.diag([1.0, -1.0]), semidefinite=True),
         r"^P must be positive semidefinite"),
        (lambda: as_spd("P", np.eye(3), 2), r"^P must have shape \(2, 2\)"),
        (lambda: as_spd("P", np.ones((2, 3))), r"^P must be square"),
    ],
)
def test_bad_input_names_the_argument(call, match) -> None:
    with pytest.raises(ValueError, match=match):
        call()


@pytest.mark.parametrize(
    "call",
    [
        lambda: as_array("x", "abc"),
        lambda: as_vector("x", ["a", "b"]),
        lambda: as_vector("x", [[1.0], [1.0, 2.0]]),
        lambda: as_matrix("x", [[1.0, 2.0], [1.0]]),
        lambda: as_points("x", {"a": 1}, 2),
        lambda: as_spd("x", "eye"),
        lambda: as_scalar("x", "abc"),
        lambda: as_scalar("x", None),
        lambda: as_scalar("x", True),
    ],
)
def test_non_numeric_input_is_both_a_type_and_a_value_error(call) -> None:
    with pytest.raises(NonNumericError, match=r"^x must be a (numeric array|real number)"):
        call()
    with pytest.raises(TypeError):
        call()
    with pytest.raises(ValueError):
        call()


def test_qualified_names_are_used_verbatim() -> None:
    with pytest.raises(ValueError, match=r"^Polytope.support: direction must have shape"):
        as_points("Polytope.support: direction", np.ones(3), 2)
    with pytest.raises(ValueError, match=r"^A_list\[1\] contains NaN"):
        as_matrix("A_list[1]", [[np.nan]])


def test_rng_from_generator_seed_or_none() -> None:
    g = np.random.default_rng(1)
    assert as_rng(g) is g
    assert as_rng(3).integers(1000) == np.random.default_rng(3).integers(1000)
    assert isinstance(as_rng(None), np.random.Generator)
    for bad in ("seed", True, 1.5):
        with pytest.raises(TypeError, match="^rng must be"):
            as_rng(bad)


def test_read_only_freezes_a_copy_unless_told_to_freeze_in_place():
    src = np.arange(3.0)
    out = read_only(src)
    assert not out.flags.writeable and src.flags.writeable
    assert not np.shares_memory(out, src)
    with pytest.raises(ValueError):
        out[0] = 1.0
    own = np.ones(2)
    assert read_only(own, copy=False) is own and not own.flags.writeable
    ints = read_only([1, 2], copy=False)  # not float64: converted, still frozen
    assert ints.dtype == np.float64 and not ints.flags.writeable
    again = np.array(out)  # a copy of a frozen array is writeable again
    assert again.flags.writeable


def test_as_state_space_reads_a_1d_b_as_the_column_and_names_the_arguments():
    A, B = as_state_space(np.eye(2), [1.0, 2.0])
    assert B.shape == (2, 1) and A.shape == (2, 2)
    with pytest.raises(ValueError, match="A0 must be square"):
        as_state_space(np.ones((2, 3)), np.ones((2, 1)), ("A0", "B0"))
    with pytest.raises(ValueError, match=r"B0 must have 2 rows \(as A0\)"):
        as_state_space(np.eye(2), np.ones((3, 1)), ("A0", "B0"))
    with pytest.raises(ValueError, match="B must be 2-D"):
        as_state_space(np.eye(2), np.ones(3))
    with pytest.raises(ValueError, match="non-finite"):
        as_state_space(np.eye(2), [[np.inf], [0.0]])


def test_as_seed():
    assert as_seed("seed", None) is None
    assert as_seed("seed", np.int32(4)) == 4 and isinstance(as_seed("seed", 0), int)
    for bad in (-1, 1.0, True, "3"):
        with pytest.raises(ValueError, match="seed"):
            as_seed("seed", bad)
