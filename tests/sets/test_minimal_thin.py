"""``Polytope.minimal`` keeps a tiny but full-dimensional set as it is.

The case is a hypothesis example of
``tests/estimation/test_polytopic.py::test_drift_keeps_a_drifting_parameter_inside``:
the set-membership update ``Theta_{k-1} cap L_k`` under worst-case noise is a triangle
of Chebyshev radius 3.4e-9 (full-dimensional at ``TOL = 1e-9``). cddlib's float
canonicalisation, whose zero tolerance is coarser, declares three implicit equalities;
the three lines miss each other by 3.4e-9, so that "minimal" set would be empty at
``TOL`` and the vertex enumeration of the following Minkowski sum would fail in qhull.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from ampc.sets import Polytope

# (a_1, a_2, b) rows of the cap, as the estimator built them (not normalised).
CAP = np.array([
    [2.1913421680301547e-17, 1.0, -0.03669207992975391],
    [-1.0, -4.170855547491608e-17, 0.17385408859001208],
    [-0.9959869273064362, 0.08949883035371894, 0.1647587115920076],
    [3.064682409191613e-17, -1.0, 0.1563301413463167],
    [0.5964035609713263, -0.8026847403935878, 0.05907184395846139],
    [0.9921313417472886, 0.12520144057767468, -0.08529939818538725],
    [1.0, 2.1913421680301543e-17, -0.08110837466522916],
    [-0.003205298149690991, -0.006952749230299371, 0.0011817689594784463],
    [0.012650342566219476, 0.27689397378588165, -0.03155204790782778],
    [-0.04840749184906598, 0.17908656206735596, 0.37785120895484603],
    [0.003205298149690991, 0.006952749230299371, 0.38944323128111524],
    [-0.012650342566219476, -0.27689397378588165, 0.4221770482086373],
    [0.04840749184906598, -0.17908656206735596, 0.012773791321319205],
])


def _chebyshev_radius_highs(P: Polytope) -> float:
    """The inscribed radius by HiGHS (an independent LP solver), unit rows."""
    A, b = np.asarray(P.A), np.asarray(P.b)
    norms = np.linalg.norm(A, axis=1)
    res = linprog(np.r_[np.zeros(P.dim), -1.0], A_ub=np.hstack([A, norms[:, None]]),
                  b_ub=b, bounds=[(None, None)] * P.dim + [(None, 1.0)], method="highs")
    assert res.status == 0
    return float(-res.fun)


def test_minimal_of_a_tiny_full_dimensional_triangle_is_the_same_triangle() -> None:
    cap = Polytope(CAP[:, :2], CAP[:, 2])
    r = _chebyshev_radius_highs(cap)
    assert 1e-9 < r < 1e-8  # full-dimensional at TOL, but below cddlib's tolerance
    m = cap.minimal()
    assert not m.is_empty and m.n_constraints == 3  # the triangle's three facets
    assert _chebyshev_radius_highs(m) == pytest.approx(r, rel=1e-6)
    V = m.vertices  # qhull failed here before
    assert V.shape == (3, 2)
    # the same set: every vertex of the minimal form lies in the cap, and vice versa
    assert np.all(cap.contains(V, tol=1e-12))
    np.testing.assert_allclose(np.sort(cap.vertices, axis=0), np.sort(V, axis=0), atol=1e-12)
    # and the Minkowski sum that the estimator (2.17) takes next works
    grown = m.minkowski_sum(Polytope.box(-0.03125 * np.ones(2), 0.03125 * np.ones(2)))
    assert grown.contains(V.mean(axis=0) + 0.031)


def test_minimal_still_reports_genuine_implicit_equalities() -> None:
    # a segment in the plane: x_2 = 0.5, 0 <= x_1 <= 1, with a redundant row
    P = Polytope([[0, 1], [0, -1], [1, 0], [-1, 0], [1, 1]], [0.5, -0.5, 1, 0, 3])
    m = P.minimal()
    assert m.n_constraints == 4
    np.testing.assert_allclose(np.sort(m.vertices, axis=0), [[0, 0.5], [1, 0.5]], atol=1e-12)



def test_is_bounded_does_not_trust_a_failed_gordan_lp(monkeypatch) -> None:
    """A Gordan LP that fails (cddlib called it infeasible for a bounded random 3-D MPI
    set, hypothesis seed 362880 of ``test_mpi_is_invariant_and_inside_X``) does not make
    a bounded set unbounded: the direct coordinate LPs decide."""
    import numpy as np

    import ampc.sets.polytope as polytope_module
    from ampc.sets import Polytope
    from ampc.sets.lp import LPResult

    real_lp_max = polytope_module.lp_max

    def failing_gordan(c, A, b, eq=frozenset()):
        if eq:  # the Gordan LP is the only one with equality rows here
            return LPResult("infeasible", float("nan"), None)
        return real_lp_max(c, A, b, eq)

    monkeypatch.setattr(polytope_module, "lp_max", failing_gordan)
    box = Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.ones(6))  # no cached flag
    assert box.is_bounded
    half = Polytope(np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]]),
                    np.ones(5))
    assert not half.is_bounded
