"""The tube design search, the RPI terminal tube and the errors that name a way out.

The double integrator ``x+ = [[1, 1 + 0.1 theta], [0, 1]] x + [[0.5], [1]] u + w``,
``|theta| <= 1``, ``|w|_inf <= 0.1``, ``|x|_inf <= 5``, ``|u| <= 1``, no contraction given:
designed by the search and run in closed loop by every Ch.3 controller, from Python and
from a configuration; every design refusal names a setting that works, and that setting
does work.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from ampc.control import (
    AdaptiveElasticTubeMPC,
    ElasticTubeMPC,
    HomotheticTubeMPC,
    TubeMPCProblem,
)
from ampc.control.tube import TubeDesignError
from ampc.control.tube.design import CONTRACTION_GRID, SEARCH_CRITERION, disturbance_margin
from ampc.estimation import PolytopicSetMembership
from ampc.models import LinearParametricPlant, LinearParametricSystem
from ampc.sets import Polytope
from ampc.sim import ConstraintSpec, simulate

A0 = [[1.0, 1.0], [0.0, 1.0]]
B0 = [[0.5], [1.0]]
A1 = [[0.0, 0.1], [0.0, 0.0]]
F = np.vstack([np.eye(2) / 5, -np.eye(2) / 5, np.zeros((2, 2))])
G = np.vstack([np.zeros((4, 1)), [[1.0]], [[-1.0]]])


def double_integrator() -> LinearParametricSystem:
    return LinearParametricSystem(np.array(A0), (np.array(A1),), np.array(B0),
                                  (np.zeros((2, 1)),))


def kwargs(wbar: float = 0.1, N: int = 10) -> dict:
    return dict(F=F, G=G, theta_set=Polytope.box([-1.0], [1.0]), Q=np.eye(2), R=np.eye(1),
                N=N, disturbance_set=Polytope.box(-wbar * np.ones(2), wbar * np.ones(2)))


@functools.cache
def searched() -> TubeMPCProblem:
    return TubeMPCProblem(double_integrator(), **kwargs())


def test_search_records_the_choice_and_the_criterion():
    pb = searched()
    d = pb.design
    assert pb.contraction is None and d["criterion"] == SEARCH_CRITERION
    rows = {r["contraction"]: r for r in d["search"]}
    assert set(rows) == set(CONTRACTION_GRID)
    chosen = rows[d["contraction"]]
    assert chosen["disturbance_margin"] >= 1.0 and chosen["region"] > 0
    scored = [r for r in rows.values() if r["region"] is not None]
    assert all(r["disturbance_margin"] >= 1.0 for r in scored)
    # the criterion, replayed on the recorded rows
    best = None
    for r in d["search"]:
        if r["region"] is None:
            continue
        key = (int(r["homothetic_margin"] >= 1.0), r["region"], r["n_v"])
        if best is None or key[0] > best[0] or (key[0] == best[0] and (
                key[1] > 1.01 * best[1] or (key[1] >= best[1] / 1.01 and key[2] < best[2]))):
            best, pick = key, r["contraction"]
    assert pick == d["contraction"]
    assert d["disturbance_margin"] == chosen["disturbance_margin"]
    # the recorded region is the one the controller has (same QP, same rays)
    region = ElasticTubeMPC(pb).feasible_region(n_rays=16).volume()
    assert region == pytest.approx(chosen["region"], rel=1e-6)


def test_given_contraction_and_level_terminal_set_are_honoured():
    pb = TubeMPCProblem(double_integrator(), contraction=0.8, terminal_set="level",
                        **kwargs())
    assert pb.design["contraction"] == 0.8 and pb.design["search"] == ()
    assert pb.design["terminal_set"] == "level"
    with pytest.raises(ValueError, match="terminal_set must be one of"):
        TubeMPCProblem(double_integrator(), contraction=0.8, terminal_set="box", **kwargs())


@pytest.mark.parametrize("seed", [0, 1])
def test_double_integrator_closed_loop_every_controller(seed):
    """Zero violations, no failed solve, theta* in every set, sets nested (reduced run)."""
    pb = searched()
    system = double_integrator()
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-1.0, 1.0, size=1)
    x0 = np.array([-4.0, 1.5]) if seed == 0 else np.array([3.0, -1.0])
    W = pb.disturbance_set
    for ctrl in (ElasticTubeMPC(pb), HomotheticTubeMPC(pb), AdaptiveElasticTubeMPC(pb),
                 AdaptiveElasticTubeMPC(pb, simplified=True)):
        assert ctrl.is_feasible(x0), ctrl.name
        est = (None if isinstance(ctrl, ElasticTubeMPC) else
               PolytopicSetMembership(system, pb.Theta0, W, directions=pb.Theta0.A))
        dist = 0.1 * rng.choice([-1.0, 1.0], size=(12, 2))  # vertices of W
        plant = LinearParametricPlant(system, theta_true=theta, disturbance=dist)
        res = simulate(plant, ctrl, x0, 12, estimator=est,
                       constraints=ConstraintSpec(mixed=(F, G)), seed=seed)
        audit = res.audit.as_dict()
        assert audit["constraint_violations"] == 0, ctrl.name
        assert audit["solver_failures"] == 0, ctrl.name
        assert audit["estimator_excluded_truth"] in (0, None), ctrl.name  # None: no set
        assert all(i.extra["primal_residual"] <= 1e-7 for i in res.infos)
        for S in ctrl.set_history:
            assert S.contains(theta, tol=1e-9)
        for a, b in zip(ctrl.set_history[:-1], ctrl.set_history[1:], strict=True):
            assert np.all(a.contains(b.vertices, tol=1e-7))


def test_double_integrator_from_a_configuration(tmp_path):
    from ampc.experiments.config import validate_config
    from ampc.experiments.results import audit_problems, load_summary
    from ampc.experiments.user_config import run_config

    doc = {
        "name": "double-integrator-tube",
        "system": {"kind": "linear_parametric", "A0": A0, "B0": B0, "A": [A1],
                   "B": [[[0.0], [0.0]]]},
        "constraints": {"state": {"type": "box", "lower": [-5.0, -5.0], "upper": [5.0, 5.0]},
                        "input": {"type": "box", "lower": [-1.0], "upper": [1.0]}},
        "uncertainty": {"parameter_set": {"type": "box", "lower": [-1.0], "upper": [1.0]},
                        "true_parameter": [0.6],
                        "disturbance": {"type": "box", "lower": [-0.1, -0.1],
                                        "upper": [0.1, 0.1]}},
        "initial_state": [-4.0, 1.5],
        "horizon": 10,
        "controllers": [
            {"type": "elastic_tube", "label": "RMPC1"},
            {"type": "homothetic_tube", "label": "RMPC2"},
            {"type": "adaptive_elastic_tube", "label": "Alg3.1"},
            {"type": "adaptive_elastic_tube", "label": "Remark3.4", "simplified": True},
        ],
        "simulation": {"steps": 30, "quick_steps": 8, "seed": 0},
    }
    folder = run_config(validate_config(doc), tmp_path / "results", quick=True)
    summary = load_summary(folder)
    assert audit_problems(summary["audit"]) == [], summary["audit"]
    assert set(summary["metrics"]) == {"RMPC1", "RMPC2", "Alg3.1", "Remark3.4"}

    # a refusal in a configuration names the key path and a value that works
    from ampc.experiments.config import ConfigError

    bad = {**doc, "controllers": [{"type": "elastic_tube", "label": "RMPC1",
                                   "contraction": 0.95, "terminal_set": "level"}]}
    with pytest.raises(ConfigError, match=r"controllers\[0\]\.contraction: 0\.\d") as err:
        run_config(validate_config(bad), tmp_path / "bad", quick=True)
    assert "uncertainty.disturbance scaled by at most" in str(err.value)
    bad = {**doc, "controllers": [{"type": "homothetic_tube", "label": "RMPC2",
                                   "contraction": 0.9}]}
    with pytest.raises(ConfigError, match=r"controllers\[0\]\.contraction: 0\.\d"):
        run_config(validate_config(bad), tmp_path / "bad2", quick=True)


def test_disturbance_margin_is_the_largest_admitted_scale():
    pb = TubeMPCProblem(double_integrator(), contraction=0.9, **kwargs())
    d = pb.design
    s_star, b = disturbance_margin(d["H"], d["Hj0"], d["w_bar"])
    assert s_star == pytest.approx(d["disturbance_margin"])
    assert np.all(d["H"] @ b <= 1 + 1e-8)
    for Hj in d["Hj0"]:
        assert np.all(b - Hj @ b >= s_star * d["w_bar"] - 1e-8)
    # scaled W: admitted just below s*, refused just above (with the figure named)
    TubeMPCProblem(double_integrator(), contraction=0.9, **kwargs(0.1 * 0.99 * s_star))
    with pytest.raises(TubeDesignError, match="times too large") as err:
        TubeMPCProblem(double_integrator(), contraction=0.9, **kwargs(0.1 * 1.02 * s_star))
    assert err.value.shortfall == pytest.approx(1 / 1.02, rel=1e-4)
    assert disturbance_margin(d["H"], d["Hj0"], 0 * d["w_bar"])[0] == np.inf


def test_refused_contraction_names_one_that_works():
    with pytest.raises(TubeDesignError, match=r"contraction=0\.\d+ \(admits") as err:
        TubeMPCProblem(double_integrator(), contraction=0.9, terminal_set="level",
                       **kwargs())
    e = err.value
    assert e.shortfall < 1 and "times too large" in str(e)
    lam = e.suggestions["contraction"]
    pb = TubeMPCProblem(double_integrator(), contraction=lam, terminal_set="level",
                        **kwargs())
    assert pb.design["disturbance_margin"] >= 1.0
    # the named disturbance scale works at the refused contraction
    s = e.suggestions["disturbance_scale"]
    TubeMPCProblem(double_integrator(), contraction=0.9, terminal_set="level",
                   **kwargs(0.1 * s))


def test_search_that_finds_nothing_names_the_largest_disturbance_scale():
    with pytest.raises(TubeDesignError, match="largest disturbance scale reached") as err:
        TubeMPCProblem(double_integrator(), **kwargs(3.0))
    s = err.value.suggestions["disturbance_scale"]
    assert 0 < s < 1 and "contraction" not in err.value.suggestions
    pb = TubeMPCProblem(double_integrator(), **kwargs(3.0 * s))
    assert pb.design["disturbance_margin"] >= 1.0


def test_user_tube_shape_refusals_name_what_works():
    # diagonal system: the unit box is contractive with rate 0.6 for K = 0
    s = LinearParametricSystem(np.diag([0.5, 0.3]), (0.05 * np.eye(2), 0.05 * np.ones((2, 2))),
                               np.array([[1.0], [0.5]]), (np.zeros((2, 1)), np.zeros((2, 1))))
    box = np.vstack([np.eye(2), -np.eye(2)])
    kw = dict(F=F, G=G, theta_set=Polytope.box([-1, -1], [1, 1]), Q=np.eye(2), R=np.eye(1),
              N=4, K=np.zeros((1, 2)))
    with pytest.raises(TubeDesignError, match=r"contraction=0\.\d+ works with this V") as err:
        TubeMPCProblem(s, tube_shape=box, contraction=0.5, **kw)
    lam = err.value.suggestions["contraction"]
    assert TubeMPCProblem(s, tube_shape=box, contraction=lam, **kw).design["contraction"] == lam
    # no contraction given: the rate V reaches is taken
    pb = TubeMPCProblem(s, tube_shape=box, **kw)
    assert pb.design["contraction"] <= lam
    # a V that no contraction < 1 makes work: tube_shape=None is named
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    s2 = LinearParametricSystem(0.99 * rot, (0.01 * np.eye(2),), np.array([[0.0], [1.0]]),
                                (np.zeros((2, 1)),))
    with pytest.raises(TubeDesignError, match="tube_shape=None") as err:
        TubeMPCProblem(s2, tube_shape=np.vstack([np.eye(2) + [[0, 0.5], [0, 0]],
                                                 -np.eye(2) - [[0, 0.5], [0, 0]]]),
                       **{**kw, "theta_set": Polytope.box([-1], [1])})
    assert err.value.suggestions == {"tube_shape": None}


def test_homothetic_controller_refuses_without_its_terminal_tube():
    """At contraction 0.9 the elastic terminal tube admits |w| <= 0.1, the homothetic
    one (sizes sigma 1 + V z) does not: RMPC2 refuses, naming a rate and a scale that
    work, and both do."""
    pb = TubeMPCProblem(double_integrator(), contraction=0.9, **kwargs())
    assert pb.design["disturbance_margin"] >= 1.0 > pb.design["homothetic_margin"]
    ElasticTubeMPC(pb)
    with pytest.raises(TubeDesignError, match=r"RMPC2: no homothetic terminal tube") as err:
        HomotheticTubeMPC(pb)
    sugg = err.value.suggestions
    pb2 = TubeMPCProblem(double_integrator(), contraction=sugg["contraction"], **kwargs())
    assert HomotheticTubeMPC(pb2).is_feasible(np.zeros(2))
    pb3 = TubeMPCProblem(double_integrator(), contraction=0.9,
                         **kwargs(0.1 * sugg["disturbance_scale"]))
    assert HomotheticTubeMPC(pb3).is_feasible(np.zeros(2))


def test_constraints_as_the_other_controllers_take_them():
    """state_constraints / input_constraints (Polytope, (H, h), box) and mixed=(F, G)
    build the rows of (3.2); the result equals the F, G written by hand."""
    from types import SimpleNamespace

    from ampc.control.tube.design import mixed_constraint_rows

    X = Polytope.box([-5.0, -5.0], [5.0, 5.0])
    U = SimpleNamespace(lower=[-1.0], upper=[1.0])
    F2, G2 = mixed_constraint_rows(2, 1, state_constraints=X, input_constraints=U)
    rows = {tuple(r) for r in np.hstack([F2, G2])}
    assert rows == {tuple(r) for r in np.hstack([F, G])}
    pb = TubeMPCProblem(double_integrator(), state_constraints=X, input_constraints=U,
                        contraction=0.9, **{k: v for k, v in kwargs().items()
                                            if k not in ("F", "G")})
    ref = TubeMPCProblem(double_integrator(), contraction=0.9, **kwargs())
    assert pb.V.shape == ref.V.shape
    assert pb.design["disturbance_margin"] == pytest.approx(ref.design["disturbance_margin"])
    # a one-sided state bound as (H, h) and a mixed row together
    F3, G3 = mixed_constraint_rows(2, 1, state_constraints=(np.array([[0.0, 1.0]]), [2.0]),
                                   mixed=([[1.0, 0.0]], [[0.5]]), input_constraints=U)
    assert F3.shape == (4, 2) and np.allclose(F3[1], [0.0, 0.5]) and np.allclose(G3[0], 0.5)
    with pytest.raises(ValueError, match=r"state_constraints: row 0 has h = -1 <= 0"):
        mixed_constraint_rows(2, 1, state_constraints=(np.array([[1.0, 0.0]]), [-1.0]))
    with pytest.raises(ValueError, match="mixed: give both"):
        mixed_constraint_rows(2, 1, mixed=(F, None))
    with pytest.raises(ValueError, match="no rows"):
        mixed_constraint_rows(2, 1)
    with pytest.raises(TypeError, match="needs theta_set"):
        TubeMPCProblem(double_integrator(), F=F, G=G, Q=np.eye(2), R=np.eye(1))


def test_lmi_solver_is_selectable_and_its_warnings_are_logged(caplog):
    import logging
    import warnings

    import cvxpy as cp

    from ampc.lmi import lmi_solver, set_lmi_solver

    with pytest.raises(ValueError, match="lmi_solver must be one of the installed"):
        set_lmi_solver("NOPE")
    with pytest.raises(ValueError, match="lmi_solver must be one of the installed"):
        TubeMPCProblem(double_integrator(), contraction=0.9, lmi_solver="NOPE", **kwargs())
    assert lmi_solver() == "CLARABEL"
    with warnings.catch_warnings(), caplog.at_level(logging.INFO, logger="ampc.lmi"):
        warnings.simplefilter("error")  # no raw UserWarning escapes the LMIs
        pb = TubeMPCProblem(double_integrator(), contraction=0.9, **kwargs())
    assert all(r.name == "ampc.lmi" and "\n" not in r.getMessage() for r in caplog.records)
    if "SCS" in cp.installed_solvers():
        pb_scs = TubeMPCProblem(double_integrator(), contraction=0.9, lmi_solver="SCS",
                                **kwargs())
        assert lmi_solver() == "CLARABEL"  # restored after the design
        assert pb_scs.design["W0"].shape == pb.design["W0"].shape
        assert ElasticTubeMPC(pb_scs).is_feasible(np.zeros(2))


def _coverage_system(n_x: int, eps: float, seed: int) -> LinearParametricSystem:
    """The random family of benchmarks/tube_coverage.py (same draw)."""
    rng = np.random.default_rng(1000 * n_x + seed)
    A0 = rng.normal(size=(n_x, n_x))
    A0 *= rng.uniform(0.7, 1.1) / np.max(np.abs(np.linalg.eigvals(A0)))
    B0 = rng.normal(size=(n_x, 1))
    As = tuple(eps * rng.normal(size=(n_x, n_x)) / np.sqrt(n_x) for _ in range(2))
    Bs = tuple(eps * rng.normal(size=(n_x, 1)) for _ in range(2))
    return LinearParametricSystem(A0, As, B0, Bs)


def test_closed_loops_on_a_coverage_benchmark_system():
    """A system of the coverage benchmark (eps = 0.1, searched design, |w| <= 0.1): with
    PolytopicSetMembership, theta* drawn and w on the vertices of W, every controller
    from the farthest axis point of its k = 0 region: zero violations, no failed solve,
    theta* in every set, sets nested (reduced run; the benchmark runs the full set)."""
    system = _coverage_system(2, 0.1, 1)
    Theta0 = Polytope.box(-np.ones(2), np.ones(2))
    W = Polytope.box(-0.1 * np.ones(2), 0.1 * np.ones(2))
    pb = TubeMPCProblem(system, F=F, G=G, theta_set=Theta0, Q=np.eye(2), R=np.eye(1), N=10,
                        disturbance_set=W)
    rng = np.random.default_rng(7)
    theta = rng.uniform(-1, 1, size=2)
    for ctrl in (ElasticTubeMPC(pb), HomotheticTubeMPC(pb), AdaptiveElasticTubeMPC(pb)):
        D = np.vstack([np.eye(2), -np.eye(2)])
        t = ctrl.qp.ray_lengths(D, 10.0)
        x0 = 0.95 * t[np.argmax(t)] * D[np.argmax(t)]
        assert ctrl.is_feasible(x0), ctrl.name
        est = (None if isinstance(ctrl, ElasticTubeMPC) else
               PolytopicSetMembership(system, pb.Theta0, W, directions=pb.Theta0.A))
        plant = LinearParametricPlant(system, theta_true=theta,
                                      disturbance=0.1 * rng.choice([-1.0, 1.0], size=(10, 2)))
        res = simulate(plant, ctrl, x0, 10, estimator=est,
                       constraints=ConstraintSpec(mixed=(F, G)), seed=0)
        audit = res.audit.as_dict()
        assert audit["constraint_violations"] == 0, ctrl.name
        assert audit["solver_failures"] == 0, ctrl.name
        for S in ctrl.set_history:
            assert S.contains(theta, tol=1e-9)
        for a, b in zip(ctrl.set_history[:-1], ctrl.set_history[1:], strict=True):
            assert b.is_subset(a, tol=1e-7)


def test_no_stabilising_gain_names_the_parameter_set_scale_that_has_one():
    system = _coverage_system(2, 0.2, 0)  # not quadratically stabilisable on the unit box
    Theta0 = Polytope.box(-np.ones(2), np.ones(2))
    kw = dict(F=F, G=G, Q=np.eye(2), R=np.eye(1), N=5, contraction=0.9)
    with pytest.raises(TubeDesignError, match="no quadratically stabilising gain") as err:
        TubeMPCProblem(system, theta_set=Theta0, **kw)
    s = err.value.suggestions["theta_set_scale"]
    assert 0 < s < 1 and f"{s:.3g}"[:4] in str(err.value)
    edge = Polytope.box(-s * np.ones(2), s * np.ones(2))
    with pytest.raises(TubeDesignError, match="no 0.9-contractive tube shape") as err:
        TubeMPCProblem(system, theta_set=edge, **kw)  # a K exists, lambda = 0.9 is too fast
    if "contraction" in err.value.suggestions:
        TubeMPCProblem(system, theta_set=edge,
                       **{**kw, "contraction": err.value.suggestions["contraction"]})
    else:
        assert "gives a design either" in str(err.value)
    half = Polytope.box(-0.5 * s * np.ones(2), 0.5 * s * np.ones(2))
    pb = TubeMPCProblem(system, theta_set=half, **{**kw, "contraction": None})
    with pytest.raises(TubeDesignError, match="give K=None") as err:
        TubeMPCProblem(system, theta_set=Theta0, K=pb.K, **kw)
    assert 0 < err.value.suggestions["theta_set_scale"] < 1
