"""Offline components of the Ch.3 tube MPCs: V, H, H^j, Z_0, D_0, Prop. 3.2, W_0, inputs."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from ampc.control import TubeMPCProblem
from ampc.control.tube.design import parameter_polytope
from ampc.errors import EmptySetError
from ampc.models import ch3_linear_example
from ampc.sets import Ellipsoid, Polytope


@functools.cache
def example_problem() -> TubeMPCProblem:
    ex = ch3_linear_example()
    F, G = ex.mixed_constraints
    return TubeMPCProblem(ex.system, F=F, G=G, theta_set=Ellipsoid.ball(np.zeros(2), 1.0),
                          Q=ex.Q, R=ex.R, N=ex.N, K=ex.K, terminal_steps=0, contraction=0.9)


def test_tube_shape_is_contractive_and_multipliers_solve_their_equations():
    pb = example_problem()
    d = pb.design
    V, H, FK = d["V"], d["H"], d["FK"]
    assert np.all(H >= -1e-12) and np.allclose(H @ V, FK, atol=1e-9)  # H V = F + G K
    for _theta, Hj, phi in zip(d["vertices0"], d["Hj0"], d["phis0"], strict=True):
        assert np.all(Hj >= -1e-9)
        assert np.allclose(Hj @ V, V @ phi, atol=1e-9)  # H^j V = V phi^j
        assert np.max(Hj.sum(axis=1)) <= d["rate"] + 1e-9 < 1.0
    # the affine multiplier at any theta solves H(theta) V = V phi(theta)
    s = pb.system
    for theta in np.random.default_rng(0).uniform(-1, 1, size=(5, 2)):
        Ht = d["affine"](theta)
        assert np.allclose(Ht @ V, V @ (s.A(theta) + s.B(theta) @ pb.K), atol=1e-9)


def test_affine_multiplier_makes_smaller_sets_implied():
    """A vertex of a subset gets a convex combination of the old vertex multipliers."""
    pb = example_problem()
    d = pb.design
    verts = d["vertices0"]
    rng = np.random.default_rng(1)
    mu = rng.dirichlet(np.ones(len(verts)))
    theta = mu @ verts
    combo = sum(m * H for m, H in zip(mu, d["Hj0"], strict=True))
    assert np.allclose(pb.multipliers(theta[None, :])[0], combo, atol=1e-9)


def test_rpi_set_and_D0():
    pb = example_problem()
    d = pb.design
    Z = d["Z0"]
    Zv = Z.vertices
    for phi in d["phis0"]:  # Z_0 is invariant for every vertex system
        assert np.all(Z.contains(Zv @ phi.T, tol=1e-7))
    assert np.all(Zv @ d["FK"].T <= 1 + 1e-7)  # inside the constraints
    from ampc.invariance import tube_shape_matrix

    assert np.allclose(d["D0"] @ d["V"], tube_shape_matrix(Z), atol=1e-8)
    assert np.all(d["D0"] >= -1e-12)


def test_proposition_3_2_interval():
    prop = example_problem().design["prop32"]
    assert prop is not None
    M = prop.M
    assert prop.gamma_lower[M] <= prop.gamma_upper[M]
    assert all(lo > up for lo, up in zip(prop.gamma_lower[:M], prop.gamma_upper[:M],
                                         strict=True))
    assert prop.gamma == prop.gamma_upper[M]


def test_W0_satisfies_lemma_3_2():
    pb = example_problem()
    d = pb.design
    from ampc.lmi import augmented_dynamics

    W = d["W0"]
    for theta in d["vertices0"]:
        Psi = augmented_dynamics(pb.system.A(theta), pb.system.B(theta), pb.K, pb.N)
        assert np.min(np.linalg.eigvalsh(W - Psi.T @ W @ Psi - pb.Qbar)) >= -1e-7


def test_designed_gain_and_unbounded_constraints():
    """K = None designs a gain; a constraint set unbounded in x still gives a design."""
    ex = ch3_linear_example()
    F = np.array([[0.0, -1 / 0.3], [0.0, 0.0], [0.0, 0.0]])
    G = np.array([[0.0], [1.0], [-1.0]])
    pb = TubeMPCProblem(ex.system, F=F, G=G, theta_set=Polytope.box([-1, -1], [1, 1]),
                        Q=ex.Q, R=ex.R, N=5, contraction=0.9)
    assert pb.K.shape == (1, 2)
    assert pb.design["V"].shape[1] == 2


def test_bad_inputs_name_the_argument():
    ex = ch3_linear_example()
    F, G = ex.mixed_constraints
    ball = Ellipsoid.ball(np.zeros(2), 1.0)
    kw = dict(theta_set=ball, Q=ex.Q, R=ex.R, N=5)
    with pytest.raises(ValueError, match="K does not make"):
        TubeMPCProblem(ex.system, F=F, G=G, K=np.array([[5.0, 5.0]]), **kw)
    with pytest.raises(ValueError, match="F"):
        TubeMPCProblem(ex.system, F=F[:, :1], G=G, **kw)
    with pytest.raises(ValueError, match="G"):
        TubeMPCProblem(ex.system, F=F, G=G[:2], **kw)
    with pytest.raises(ValueError, match="no rows"):
        TubeMPCProblem(ex.system, F=np.zeros((0, 2)), G=np.zeros((0, 1)), **kw)
    with pytest.raises(ValueError, match="theta_set"):
        TubeMPCProblem(ex.system, F=F, G=G, theta_set=Ellipsoid.ball(np.zeros(3), 1.0),
                       Q=ex.Q, R=ex.R)
    with pytest.raises(EmptySetError):
        TubeMPCProblem(ex.system, F=F, G=G, theta_set=Polytope.empty(2), Q=ex.Q, R=ex.R)
    with pytest.raises(ValueError, match="Q"):
        TubeMPCProblem(ex.system, F=F, G=G, theta_set=ball, Q=np.eye(3), R=ex.R)
    with pytest.raises(ValueError, match="N"):
        TubeMPCProblem(ex.system, F=F, G=G, theta_set=ball, Q=ex.Q, R=ex.R, N=0)
    with pytest.raises(ValueError, match="disturbance_set too large"):
        TubeMPCProblem(ex.system, F=F, G=G, K=ex.K,
                       disturbance_set=Polytope.box([-3, -3], [3, 3]), **kw)


def test_pol_of_ellipsoid_contains_it():
    E = Ellipsoid.ball(np.zeros(2), 1.0)
    P = parameter_polytope(E)
    assert np.all(P.contains(E.boundary_points(50, rng=0), tol=1e-9))


def test_user_tube_shape_is_checked():
    """A user V is used when lambda-contractive for every phi(theta^j) and refused with a
    clear error otherwise; the printed terminal data are computed on demand."""
    from ampc.models import LinearParametricSystem

    # diagonal-dominant system: the unit box is 0.7-contractive for K = 0
    s = LinearParametricSystem(np.diag([0.5, 0.3]), (0.05 * np.eye(2), 0.05 * np.ones((2, 2))),
                               np.array([[1.0], [0.5]]), (np.zeros((2, 1)), np.zeros((2, 1))))
    F = np.vstack([np.eye(2) / 5, -np.eye(2) / 5, np.zeros((2, 2))])
    G = np.vstack([np.zeros((4, 1)), [[1.0]], [[-1.0]]])
    box = np.vstack([np.eye(2), -np.eye(2)])
    kw = dict(F=F, G=G, theta_set=Polytope.box([-1, -1], [1, 1]), Q=np.eye(2), R=np.eye(1),
              N=4, K=np.zeros((1, 2)))
    pb = TubeMPCProblem(s, tube_shape=box, contraction=0.7, **kw)
    assert np.array_equal(pb.V, box)
    assert max(float(np.max(H.sum(axis=1))) for H in pb.design["Hj0"]) <= 0.7 + 1e-9
    assert "Z0" not in dict.keys(pb.design)  # not computed yet
    assert pb.design["prop32"] is None or pb.design["prop32"].M >= 0
    assert "Z0" in dict.keys(pb.design)
    with pytest.raises(ValueError, match="not lambda-contractive"):
        TubeMPCProblem(s, tube_shape=box, contraction=0.5, **kw)
    with pytest.raises(ValueError, match="bounded"):
        TubeMPCProblem(s, tube_shape=np.eye(2), **kw)
    with pytest.raises(ValueError, match="unbounded"):
        TubeMPCProblem(s, tube_shape=np.array([[1.0, 0], [-1, 0], [0, 1.0]]), **kw)
    with pytest.raises(ValueError, match="tube_shape"):
        TubeMPCProblem(s, tube_shape=np.ones((4, 3)), **kw)
