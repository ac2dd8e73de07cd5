"""Bad input to ampc.sets.Polytope: each case raises a clear, named exception."""

from __future__ import annotations

import numpy as np
import pytest

from ampc.errors import EmptySetError, UnboundedSetError
from ampc.sets import Polytope

BOX = Polytope.box([-1.0, -1.0], [1.0, 1.0])
BOX3 = Polytope.box([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])
EMPTY = Polytope.box([0.0, 0.0], [1.0, 1.0]) & Polytope.box([2.0, 2.0], [3.0, 3.0])
HALF_PLANE = Polytope([[1.0, 0.0]], [1.0])
STRIP = Polytope([[1.0, 0.0], [-1.0, 0.0]], [1.0, 1.0])


# --------------------------------------------------------------------------- constructor


@pytest.mark.parametrize(
    ("A", "b", "match"),
    [
        (np.eye(2), [1.0], "A has 2 rows but b has 1 entries"),
        ([1.0, 2.0], [1.0], "A must be 2-D"),
        (np.eye(2), [[1.0, 1.0]], "b must be 1-D"),
        (np.zeros((0, 2)), np.zeros(0), "full_space"),
        (np.zeros((2, 0)), np.zeros(2), "no columns"),
        ([[np.nan, 0.0]], [1.0], "A contains NaN or inf"),
        ([[np.inf, 0.0]], [1.0], "A contains NaN or inf"),
        ([[1.0, 0.0]], [np.nan], "b contains NaN or inf"),
        ([[1.0, 0.0]], [-np.inf], "b contains NaN or inf"),
        ([["a", "b"]], [1.0], "A must be a numeric array"),
        ([[1.0, 0.0], [1.0]], [1.0, 1.0], "A must be a numeric array"),
    ],
)
def test_constructor_rejects_bad_arrays(A: object, b: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Polytope(A, b)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("V", "match"),
    [
        ([1.0, 2.0], "V must be 2-D"),
        (np.zeros((0, 2)), "at least one row"),
        ([[0.0, np.nan]], "V contains NaN or inf"),
        ([[0.0, np.inf], [1.0, 1.0]], "V contains NaN or inf"),
    ],
)
def test_from_vertices_rejects_bad_arrays(V: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Polytope.from_vertices(V)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("lb", "ub", "match"),
    [
        ([0.0, 2.0], [1.0, 1.0], r"lb\[1\] = 2.0 exceeds ub\[1\] = 1.0"),
        ([0.0], [1.0, 1.0], "lb has length 1 but ub has 2"),
        ([], [], "length >= 1"),
        ([0.0, np.nan], [1.0, 1.0], "lb contains NaN or inf"),
        ([0.0, 0.0], [1.0, np.inf], "ub contains NaN or inf"),
        ([[0.0]], [[1.0]], "lb must be 1-D"),
    ],
)
def test_box_rejects_bad_bounds(lb: object, ub: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Polytope.box(lb, ub)  # type: ignore[arg-type]


@pytest.mark.parametrize("n", [0, -1, 1.5, True, "2"])
def test_full_space_and_empty_reject_bad_dimension(n: object) -> None:
    with pytest.raises(ValueError, match="n must be an int >= 1"):
        Polytope.full_space(n)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n must be an int >= 1"):
        Polytope.empty(n)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- points / directions


@pytest.mark.parametrize(
    ("x", "match"),
    [
        ([0.0, 0.0, 0.0], r"x must have shape \(2,\) or \(k, 2\)"),
        (np.zeros((3, 3)), r"x must have shape \(2,\) or \(k, 2\)"),
        (np.zeros((2, 2, 2)), r"x must have shape"),
        ([0.0, np.nan], "x contains NaN or inf"),
        ([[0.0, 0.0], [np.inf, 0.0]], "x contains NaN or inf"),
    ],
)
def test_contains_rejects_bad_points(x: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        BOX.contains(x)  # type: ignore[arg-type]


@pytest.mark.parametrize("tol", [-1e-3, np.nan, np.inf, "x"])
def test_contains_and_is_subset_reject_bad_tol(tol: object) -> None:
    with pytest.raises(ValueError, match="tol must be"):
        BOX.contains([0.0, 0.0], tol=tol)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="tol must be"):
        BOX.is_subset(BOX, tol=tol)  # type: ignore[arg-type]


def test_support_rejects_bad_directions() -> None:
    with pytest.raises(ValueError, match=r"direction must have shape \(2,\)"):
        BOX.support([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="direction contains NaN or inf"):
        BOX.support([np.nan, 0.0])


# --------------------------------------------------------------------------- empty sets


def test_empty_set_where_non_empty_is_needed() -> None:
    assert EMPTY.is_empty
    with pytest.raises(EmptySetError, match="vertices: the polytope is empty"):
        _ = EMPTY.vertices
    with pytest.raises(EmptySetError, match="support: the polytope is empty"):
        EMPTY.support([1.0, 0.0])
    with pytest.raises(EmptySetError, match="chebyshev_center: the polytope is empty"):
        EMPTY.chebyshev_center()
    with pytest.raises(EmptySetError, match="empty"):
        EMPTY.bounding_box()
    with pytest.raises(EmptySetError, match="empty"):
        EMPTY.sample(3, 0)
    with pytest.raises(EmptySetError, match="subtracted set .* is empty"):
        BOX - EMPTY


def test_zero_row_with_negative_rhs_is_empty() -> None:
    P = Polytope([[0.0, 0.0], [1.0, 0.0]], [-1.0, 1.0])
    assert P.is_empty
    assert P.minimal() == Polytope.empty(2)


def test_operations_on_empty_sets_stay_empty() -> None:
    assert (EMPTY + BOX).is_empty
    assert (BOX + EMPTY).is_empty
    assert (EMPTY - BOX).is_empty
    assert (np.eye(2) @ EMPTY).is_empty
    assert (np.ones((1, 2)) @ EMPTY).dim == 1
    assert EMPTY.volume() == 0.0
    assert EMPTY.is_bounded
    assert EMPTY.hull(BOX) == BOX and BOX.hull(EMPTY) == BOX


# --------------------------------------------------------------------------- unbounded sets


@pytest.mark.parametrize("P", [HALF_PLANE, STRIP, Polytope.full_space(2)])
def test_unbounded_where_bounded_is_needed(P: Polytope) -> None:
    assert not P.is_bounded
    with pytest.raises(UnboundedSetError, match="vertices"):
        _ = P.vertices
    with pytest.raises(UnboundedSetError):
        P.volume()
    with pytest.raises(UnboundedSetError):
        P.sample(3, 0)
    with pytest.raises(UnboundedSetError, match="bounding_box"):
        P.bounding_box()
    with pytest.raises(UnboundedSetError, match="singular or non-square M needs a bounded"):
        np.array([[1.0, 1.0]]) @ P
    with pytest.raises(UnboundedSetError, match="self is unbounded"):
        P + BOX
    with pytest.raises(UnboundedSetError, match="other is unbounded"):
        BOX.minkowski_sum(P)


def test_unbounded_support_direction_and_chebyshev() -> None:
    with pytest.raises(UnboundedSetError, match=r"unbounded in direction \[0. 1.\]"):
        STRIP.support([0.0, 1.0])
    assert STRIP.support([1.0, 0.0]) == pytest.approx(1.0)
    # A strip has a finite inscribed ball; a half-plane does not.
    _, r = STRIP.chebyshev_center()
    assert r == pytest.approx(1.0)
    with pytest.raises(UnboundedSetError, match="arbitrarily large balls"):
        HALF_PLANE.chebyshev_center()
    # Unbounded sets still map exactly under invertible maps.
    assert (2.0 * np.eye(2)) @ STRIP == Polytope([[1.0, 0.0], [-1.0, 0.0]], [2.0, 2.0])
    assert not STRIP.is_subset(BOX)
    assert BOX.is_subset(Polytope([[0.0, 1.0]], [1.0]))


# --------------------------------------------------------------------------- dimension mismatch


@pytest.mark.parametrize(
    "op",
    [
        lambda P, Q: P.minkowski_sum(Q),
        lambda P, Q: P.pontryagin_difference(Q),
        lambda P, Q: P.intersect(Q),
        lambda P, Q: P.is_subset(Q),
        lambda P, Q: P.hull(Q),
        lambda P, Q: P + Q,
        lambda P, Q: P - Q,
        lambda P, Q: P & Q,
    ],
)
def test_dimension_mismatch_names_both_dimensions(op: object) -> None:
    with pytest.raises(ValueError, match="self has dim 2, other has dim 3"):
        op(BOX, BOX3)  # type: ignore[operator]


def test_vector_operand_dimension_and_type_errors() -> None:
    with pytest.raises(ValueError, match="other has length 3 but the dimension is 2"):
        BOX + np.zeros(3)
    with pytest.raises(ValueError, match="other has length 3 but the dimension is 2"):
        BOX - np.zeros(3)
    with pytest.raises(ValueError, match="v contains NaN or inf"):
        BOX.translate([np.nan, 0.0])
    with pytest.raises(TypeError, match="other must be a Polytope"):
        BOX.intersect(np.zeros(2))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="other must be a Polytope"):
        BOX.is_subset("box")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="other must be a Polytope"):
        BOX.hull(None)  # type: ignore[arg-type]


def test_linear_map_rejects_bad_matrices() -> None:
    with pytest.raises(ValueError, match="M has 3 columns but the polytope has dim 2"):
        BOX.linear_map(np.eye(3))
    with pytest.raises(ValueError, match="M must be 2-D"):
        BOX.linear_map(np.ones(2))
    with pytest.raises(ValueError, match="M contains NaN or inf"):
        BOX.linear_map([[np.nan, 0.0], [0.0, 1.0]])
    with pytest.raises(ValueError, match="at least one row"):
        BOX.linear_map(np.zeros((0, 2)))


@pytest.mark.parametrize("a", [0.0, -1.0, np.nan, np.inf])
def test_scale_rejects_non_positive_or_non_finite(a: float) -> None:
    with pytest.raises(ValueError, match="a must be finite and > 0"):
        BOX.scale(a)
    with pytest.raises(ValueError, match="a must be finite and > 0"):
        a * BOX  # noqa: B018


def test_sample_rejects_bad_count() -> None:
    with pytest.raises(ValueError, match="n_samples must be >= 0"):
        BOX.sample(-1, 0)
    with pytest.raises(ValueError, match="n_samples must be an int"):
        BOX.sample(2.5, 0)  # type: ignore[arg-type]


def test_unsupported_operands_return_not_implemented() -> None:
    with pytest.raises(TypeError):
        BOX & 3  # type: ignore[operator]  # noqa: B018
    with pytest.raises(TypeError):
        BOX * np.eye(2)  # noqa: B018
    with pytest.raises(TypeError):
        BOX <= 3  # type: ignore[operator]  # noqa: B015
