"""Controllers exported to C: compiled with the system compiler, driven through ctypes,
compared with the Python controller in closed loop (inputs, fallback, no heap use).

Tolerance of the input comparison (QP path). The Python LinearMPC solves with DAQP
(exact active set, primal tolerance 1e-9); the exported step with OSQP's embedded ADMM,
which stops when the primal and dual residuals are below ``eps = eps_abs + eps_rel s``
(``s`` the largest of the data norms it scales by, here <= 1e3). A gradient error ``eps``
moves the minimiser of a ``mu``-strongly convex QP by at most ``eps / mu`` in each of the
``n_z`` coordinates; ``mu = 2 lambda_min(R)`` bounds the curvature in the inputs. The
test uses ``10 sqrt(n_z) (eps + 1e-9) / mu`` (factor 10: the primal side of the KKT
perturbation, of the same order).
"""

from __future__ import annotations

import functools
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ampc.control import LinearMPC, NonlinearMPC, SolveStatus, halfspaces
from ampc.control.export import CompiledStep, ExportError, build, export_controller
from ampc.control.export.qp import EXPORT_OSQP_SETTINGS
from ampc.models import ch3_linear_example, ch4_nonlinear_example

HAVE_CC = (shutil.which("make") is not None
           and (shutil.which("cc") is not None or shutil.which("gcc") is not None))
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler (cc/gcc) and make on "
                              "the PATH: the exported C cannot be compiled here")
# The module-scoped fixtures compile exports: every test of this file on one worker, so
# that each export is compiled once.
pytestmark = pytest.mark.xdist_group("export-compiles")

EX = ch3_linear_example()
A_STAR = EX.system.A(EX.theta_true)
B_STAR = EX.system.B(EX.theta_true)
U_BOX = (np.array([[1.0], [-1.0]]), np.array([1.5, 1.5]))  # |u| <= 1.5: active at x0
XF = (np.vstack([np.eye(2), -np.eye(2)]), np.full(4, 3.0))
X0 = np.array([8.0, 8.0])

#: malloc/calloc/realloc/free wrapped by the linker (-Wl,--wrap) around the export's
#: objects: every heap call inside ampc_step is counted
COUNTER_C = r"""
#include <stddef.h>
static long n_alloc = 0;
void *__real_malloc(size_t n);
void *__real_calloc(size_t n, size_t s);
void *__real_realloc(void *p, size_t n);
void __real_free(void *p);
void *__wrap_malloc(size_t n) { ++n_alloc; return __real_malloc(n); }
void *__wrap_calloc(size_t n, size_t s) { ++n_alloc; return __real_calloc(n, s); }
void *__wrap_realloc(void *p, size_t n) { ++n_alloc; return __real_realloc(p, n); }
void __wrap_free(void *p) { ++n_alloc; __real_free(p); }
long ampc_test_alloc_count(void) { return n_alloc; }
/* a heap call through the same wrapping: shows the counter sees one */
void *malloc(size_t n);
void free(void *p);
void ampc_test_probe(void) { void *volatile p = malloc(8); free(p); }
"""


def counted_library(folder: Path) -> Path:
    """``libampc.so`` relinked from the built objects with the heap calls counted."""
    objs = sorted(str(p) for p in folder.rglob("*.o"))
    (folder / "counter.c").write_text(COUNTER_C)
    out = folder / "libampc_counted.so"
    cc = "cc" if shutil.which("cc") else "gcc"
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", str(out), str(folder / "counter.c"),
                    *objs, "-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc,--wrap=free",
                    "-lm"], check=True, capture_output=True)
    return out


def with_counter(step: CompiledStep):
    import ctypes

    step.lib.ampc_test_alloc_count.restype = ctypes.c_long
    step.lib.ampc_test_probe.restype = None
    return step


def linear_mpc() -> LinearMPC:
    return LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, EX.N, EX.state_constraints, U_BOX, XF)


def qp_input_tol(mpc: LinearMPC) -> float:
    eps = EXPORT_OSQP_SETTINGS["eps_abs"] + EXPORT_OSQP_SETTINGS["eps_rel"] * 1e3
    mu = 2.0 * float(np.min(np.linalg.eigvalsh(mpc.R)))
    return 10.0 * np.sqrt(mpc.qp.n) * (eps + 1e-9) / mu


@pytest.fixture(scope="module")
def linear_export(tmp_path_factory):
    if not HAVE_CC:
        pytest.skip("no C compiler (cc/gcc) and make on the PATH")
    folder = tmp_path_factory.mktemp("export") / "linear_mpc"
    res = export_controller(linear_mpc(), folder)
    build(res.path)
    return res, counted_library(res.path)


@needs_cc
def test_linear_mpc_closed_loop_matches_python(linear_export):
    res, counted = linear_export
    mpc = linear_mpc()
    c = with_counter(CompiledStep(res.path, counted))
    tol = qp_input_tol(mpc)
    assert tol < 1e-4  # a meaningful comparison, not a loose one
    rng = np.random.default_rng(3)
    x = X0.copy()
    mpc.reset(x)
    c.reset()
    c.lib.ampc_test_probe()
    assert c.lib.ampc_test_alloc_count() == 2  # the counter sees heap calls
    before = c.lib.ampc_test_alloc_count()
    for k in range(25):
        a = mpc.act(x, k)
        u_c, info = c.step(x)
        assert a.info.status == SolveStatus.OPTIMAL
        assert info["status"] == "optimal" and info["fallback"] is None
        assert info["primal_residual"] <= mpc.qp.residual_tol
        np.testing.assert_allclose(u_c, a.inputs[0], atol=tol, rtol=0)
        assert abs(info["cost"] - a.info.cost) <= 1e-6 * (1.0 + abs(a.info.cost))
        w = rng.uniform(-0.05, 0.05, 2)
        x = A_STAR @ x + B_STAR @ a.inputs[0] + w
    assert c.lib.ampc_test_alloc_count() == before, "ampc_step allocated on the heap"


@needs_cc
def test_linear_mpc_own_closed_loop_meets_constraints(linear_export):
    res, _ = linear_export
    c = CompiledStep(res.path)
    c.reset()
    H, h = halfspaces("state_constraints", EX.state_constraints, 2)
    x = X0.copy()
    for _ in range(30):
        u, info = c.step(x)
        assert info["status"] == "optimal"
        assert abs(u[0]) <= 1.5 + 1e-7
        x = A_STAR @ x + B_STAR @ u
        assert np.all(H @ x <= h + 1e-7)
    assert np.linalg.norm(x) < 1e-2  # regulated to the origin


@needs_cc
def test_linear_mpc_fallback_matches_python(linear_export):
    """Infeasible states: both apply the shifted previous plan, then the terminal law."""
    res, _ = linear_export
    mpc = linear_mpc()
    c = CompiledStep(res.path)
    tol = qp_input_tol(mpc)
    x = X0.copy()
    mpc.reset(x)
    c.reset()
    for k in range(2):
        a = mpc.act(x, k)
        c.step(x)
        x = A_STAR @ x + B_STAR @ a.inputs[0]
    far = np.array([60.0, -60.0])  # outside the feasible region: the QP is infeasible
    seen = []
    for k in range(2, 2 + EX.N + 1):
        a = mpc.act(far, k)
        u_c, info = c.step(far)
        assert a.info.status == SolveStatus.FALLBACK
        assert info["status"] == "fallback"
        assert info["fallback"] == a.info.fallback
        assert np.isnan(info["cost"])
        np.testing.assert_allclose(u_c, a.inputs[0], atol=tol, rtol=0)
        seen.append(info["fallback"])
    assert seen[0] == "shifted_previous" and seen[-1] == "terminal_law"
    # a solve that succeeds again is applied, and the plan is renewed
    a = mpc.act(x, 20)
    u_c, info = c.step(x)
    assert info["status"] == "optimal"
    np.testing.assert_allclose(u_c, a.inputs[0], atol=tol, rtol=0)
    # after a reset there is no plan: the terminal law at once, as in Python
    mpc.reset(x)
    c.reset()
    a = mpc.act(far, 0)
    u_c, info = c.step(far)
    assert info["fallback"] == a.info.fallback == "terminal_law"
    np.testing.assert_allclose(u_c, a.inputs[0], atol=1e-12, rtol=0)


DRIVER_C = r"""
#include <stdio.h>
#include "ampc.h"

int main(void) {
  double x[AMPC_N_STATE] = {8.0, 8.0}, u[AMPC_N_INPUT];
  ampc_info info;
  int k;
  ampc_reset();
  for (k = 0; k < 3; ++k) {
    if (ampc_step(x, NULL, u, &info) != 0) return 1;
    printf("%.17g %d %d\n", u[0], info.status, info.fallback);
    x[0] = 0.5 * x[0];
    x[1] = 0.5 * x[1];
  }
  return 0;
}
"""


@needs_cc
def test_static_library_links_into_a_c_program(linear_export):
    """The documented call from C: a program linked with libampc.a, as ampc.h shows."""
    res, _ = linear_export
    folder = res.path
    (folder / "driver.c").write_text(DRIVER_C)
    cc = "cc" if shutil.which("cc") else "gcc"
    exe = folder / "driver"
    subprocess.run([cc, "-std=c99", "-Wall", "-Werror", "-I", str(folder), "-o", str(exe),
                    str(folder / "driver.c"), str(folder / "libampc.a"), "-lm"],
                   check=True, capture_output=True)
    lines = subprocess.run([str(exe)], check=True, capture_output=True,
                           text=True).stdout.split("\n")
    c = CompiledStep(res.path)
    c.reset()
    x = np.array([8.0, 8.0])
    for line in lines[:3]:
        u_txt, status, fallback = line.split()
        u_ct, info = c.step(x)
        assert float(u_txt) == u_ct[0]  # the same code, statically linked: bit-identical
        assert (int(status), int(fallback)) == (0, 0)
        x = 0.5 * x


@needs_cc
def test_invalid_state_is_refused(linear_export):
    res, _ = linear_export
    c = CompiledStep(res.path)
    with pytest.raises(ValueError, match="invalid state"):
        c.step([np.nan, 0.0])


def test_export_writes_one_documented_entry_point(tmp_path):
    res = export_controller(linear_mpc(), tmp_path / "out")
    header = (res.path / "ampc.h").read_text()
    assert "int ampc_step(const double *state, const double *parameters," in header
    assert {"Makefile", "ampc.h", "ampc_step.c", "ampc_data.c", "ampc_export.json"} <= set(
        res.files)
    assert res.manifest["n_x"] == 2 and res.manifest["n_p"] == 0
    assert res.source_bytes > 0
    with pytest.raises(FileExistsError, match="not empty"):
        export_controller(linear_mpc(), tmp_path / "out")


def test_unsupported_controller_is_refused_in_one_line(tmp_path):
    from ampc.control.base import Controller

    class Explicit(Controller):
        n_x, n_u = 1, 1

        def reset(self, x0):
            pass

        def act(self, x, k, estimate=None):
            raise NotImplementedError

    with pytest.raises(ExportError) as err:
        export_controller(Explicit(), tmp_path / "x")
    assert "\n" not in str(err.value) and "Explicit" in str(err.value)
    assert not (tmp_path / "x").exists()


# ------------------------------------------------------------------- NonlinearMPC

NL = ch4_nonlinear_example()
NL_U = (np.array([[1.0], [-1.0]]), np.array([1.5, 1.5]))
NL_X = (np.vstack([np.eye(2), -np.eye(2)]), np.full(4, 5.0))
NL_X0 = np.array([0.5, -0.3])


def nonlinear_mpc(solver: str) -> NonlinearMPC:
    return NonlinearMPC(NL.system, NL.Q, NL.R, NL.N, NL.P, NL_X, NL_U, NL.c_f,
                        terminal_gain=NL.K_f, solver=solver)


def nlp_input_tol(mpc: NonlinearMPC) -> float:
    """Both solvers stop at a KKT residual <= ``tol`` (IPOPT: its scaled NLP error and
    ``constr_viol_tol``; the generated SQP: ``tol_pr``, ``tol_du``): each solution is within
    ``tol / mu`` per coordinate of the KKT point, ``mu = 2 lambda_min(R)``; the test
    allows 10 sqrt(n_w) times the sum of the two."""
    mu = 2.0 * float(np.min(np.linalg.eigvalsh(mpc.R)))
    return 10.0 * np.sqrt(mpc.nlp.n_w) * 2.0 * mpc.tol / mu


@pytest.fixture(scope="module")
def nonlinear_export(tmp_path_factory):
    if not HAVE_CC:
        pytest.skip("no C compiler (cc/gcc) and make on the PATH")
    folder = tmp_path_factory.mktemp("export") / "nonlinear_mpc"
    res = export_controller(nonlinear_mpc("ipopt"), folder)
    build(res.path)
    return res, counted_library(res.path)


@needs_cc
@pytest.mark.parametrize("solver", ["ipopt", "sqp"])
def test_nonlinear_mpc_closed_loop_matches_python(nonlinear_export, solver):
    """The same NLP: the Python controller with IPOPT (exported as SQP) or with SQP."""
    res, counted = nonlinear_export
    assert res.manifest["python_solver"] == "ipopt"  # exported from the IPOPT controller
    mpc = nonlinear_mpc(solver)
    c = with_counter(CompiledStep(res.path, counted))
    tol = nlp_input_tol(mpc)
    assert tol < 1e-5
    x = NL_X0.copy()
    mpc.reset(x)
    c.reset()
    before = c.lib.ampc_test_alloc_count()
    for k in range(12):
        a = mpc.act(x, k)
        u_c, info = c.step(x)
        assert a.info.status == SolveStatus.OPTIMAL and info["status"] == "optimal"
        assert info["primal_residual"] <= mpc.feas_tol
        np.testing.assert_allclose(u_c, a.inputs[0], atol=tol, rtol=0)
        assert abs(info["cost"] - a.info.cost) <= 1e-6 * (1.0 + abs(a.info.cost))
        assert info["iterations"] >= 1
        x = NL.system.step(x, a.inputs[0])
    assert c.lib.ampc_test_alloc_count() == before, "ampc_step allocated on the heap"


@needs_cc
def test_nonlinear_mpc_parameters_are_the_estimate_and_reference(nonlinear_export):
    """p_model = theta_hat of the estimate; a reference window tracked as in Python.

    Compared with the SQP controller: with this estimate and reference the NLP has two
    local minima, and IPOPT converges to the other one (cost 58.9 against 50.2) -- the
    exported step solves the same NLP, by the same method as ``solver="sqp"``."""
    from ampc.estimation import ParameterEstimate

    res, _ = nonlinear_export
    N, n_x = NL.N, 2
    x_ref = np.tile([0.2, -0.1], (N + 1, 1))
    u_ref = np.zeros((N, 1))
    mpc = NonlinearMPC(NL.system, NL.Q, NL.R, NL.N, NL.P, NL_X, NL_U, NL.c_f,
                       terminal_gain=NL.K_f, reference=x_ref[:1].repeat(40, axis=0),
                       solver="sqp")
    c = CompiledStep(res.path)
    assert c.n_p == 2 + (N + 1) * n_x + N
    theta_hat = np.array([0.3, -0.3])
    p = np.concatenate([theta_hat, x_ref.ravel(), u_ref.ravel()])
    x = NL_X0.copy()
    mpc.reset(x)
    c.reset()
    tol = nlp_input_tol(mpc)
    for k in range(6):
        a = mpc.act(x, k, ParameterEstimate(theta_hat))
        u_c, info = c.step(x, p)
        assert info["status"] == "optimal"
        np.testing.assert_allclose(u_c, a.inputs[0], atol=tol, rtol=0)
        x = NL.system.step(x, a.inputs[0])


@needs_cc
def test_nonlinear_mpc_fallback_matches_python(nonlinear_export):
    res, _ = nonlinear_export
    mpc = nonlinear_mpc("sqp")
    c = CompiledStep(res.path)
    tol = nlp_input_tol(mpc)
    x = NL_X0.copy()
    mpc.reset(x)
    c.reset()
    for k in range(2):
        a = mpc.act(x, k)
        c.step(x)
        x = NL.system.step(x, a.inputs[0])
    far = np.array([7.0, 0.0])  # x_0 outside the state box: the NLP is infeasible
    names = []
    for k in range(2, 2 + NL.N + 1):
        a = mpc.act(far, k)
        u_c, info = c.step(far)
        assert a.info.status == SolveStatus.FALLBACK and info["status"] == "fallback"
        assert info["fallback"] == a.info.fallback
        np.testing.assert_allclose(u_c, a.inputs[0], atol=tol, rtol=0)
        names.append(info["fallback"])
    assert names[0] == "shifted_previous" and names[-1] == "terminal_law"
    a = mpc.act(x, 20)
    u_c, info = c.step(x)  # cold start again after the failures, as in Python
    assert info["status"] == "optimal"
    np.testing.assert_allclose(u_c, a.inputs[0], atol=tol, rtol=0)


# ------------------------------------------------------------------- tube MPCs

@functools.cache
def tube_example(disturbance: float):
    from ampc.control import TubeMPCProblem
    from ampc.sets import Ellipsoid, Polytope

    ex = ch3_linear_example()
    F, G = ex.mixed_constraints
    W = Polytope.box(-disturbance * np.ones(2), disturbance * np.ones(2))
    # the homothetic-level terminal tube: the generated QP solver refuses the RPI one
    pb = TubeMPCProblem(ex.system, F=F, G=G, theta_set=Ellipsoid.ball(np.zeros(2), 1.0),
                        Q=ex.Q, R=ex.R, N=ex.N, K=ex.K, disturbance_set=W, terminal_steps=2,
                        contraction=0.9, terminal_set="level")
    return ex, pb


def tube_controllers():
    from ampc.control import AdaptiveElasticTubeMPC, ElasticTubeMPC, HomotheticTubeMPC

    _, pb = tube_example(0.02)
    return {"RMPC1": lambda: ElasticTubeMPC(pb), "RMPC2": lambda: HomotheticTubeMPC(pb),
            "Remark3.4": lambda: AdaptiveElasticTubeMPC(pb, simplified=True)}


def tube_input_tol(ctrl) -> float:
    eps = EXPORT_OSQP_SETTINGS["eps_abs"] + EXPORT_OSQP_SETTINGS["eps_rel"] * 1e3
    n = ctrl.n_x
    mu = 2.0 * float(np.min(np.linalg.eigvalsh(np.asarray(ctrl.data["W"])[n:, n:])))
    return 10.0 * np.sqrt(ctrl.qp.nz) * (eps + 1e-9) / mu


class _Exports(dict):
    """Tube exports built on first use (one compile per controller and module)."""

    def __init__(self, factory):
        super().__init__()
        self.factory = factory

    def __missing__(self, name):
        folder = self.factory.mktemp("export") / name
        res = export_controller(tube_controllers()[name](), folder)
        build(res.path)
        self[name] = (res, counted_library(res.path))
        return self[name]


@pytest.fixture(scope="module")
def tube_exports(tmp_path_factory):
    if not HAVE_CC:
        pytest.skip("no C compiler (cc/gcc) and make on the PATH")
    return _Exports(tmp_path_factory)


@needs_cc
@pytest.mark.parametrize("name", [pytest.param("RMPC1", marks=pytest.mark.slow), "RMPC2",
                                  pytest.param("Remark3.4", marks=pytest.mark.slow)])
def test_tube_mpc_closed_loop_matches_python(tube_exports, name):
    """Closed loop with the set-membership estimator: the C step gets theta_hat and the
    vertices the Python controller used (its estimator-side work stays in Python)."""
    from ampc.control.export.steps import tube_parameters
    from ampc.estimation import PolytopicSetMembership

    ex, pb = tube_example(0.02)
    res, counted = tube_exports[name]
    ctrl = tube_controllers()[name]()
    c = with_counter(CompiledStep(res.path, counted))
    tol = tube_input_tol(ctrl)
    assert tol < 1e-4
    W = pb.disturbance_set
    est = PolytopicSetMembership(ex.system, pb.Theta0, W, directions=pb.Theta0.A)
    A, B = ex.system.A(ex.theta_true), ex.system.B(ex.theta_true)
    rng = np.random.default_rng(4)
    x = np.asarray(ex.x0, dtype=float)
    ctrl.reset(x)
    c.reset()
    est.reset()
    before = c.lib.ampc_test_alloc_count()
    for k in range(15):
        a = ctrl.act(x, k, est.estimate if ctrl.uses_estimate else None)
        p = tube_parameters(ctrl)
        u_c, info = c.step(x, p if p.size else None)
        assert a.info.status == SolveStatus.OPTIMAL, (k, a.info.solver_status)
        assert info["status"] == "optimal", (k, info)
        assert info["primal_residual"] <= 1e-7
        np.testing.assert_allclose(u_c, a.inputs[0], atol=tol, rtol=0)
        assert abs(info["cost"] - a.info.cost) <= 1e-6 * (1.0 + abs(a.info.cost))
        x_next = A @ x + B @ a.inputs[0] + rng.uniform(-0.02, 0.02, 2)
        est.update(x, a.inputs, x_next)
        x = x_next
    assert c.lib.ampc_test_alloc_count() == before, "ampc_step allocated on the heap"


def test_tube_mpc_with_the_rpi_terminal_tube_is_refused(tmp_path):
    from ampc.control import HomotheticTubeMPC, TubeMPCProblem
    from ampc.sets import Ellipsoid

    ex = ch3_linear_example()
    F, G = ex.mixed_constraints
    pb = TubeMPCProblem(ex.system, F=F, G=G, theta_set=Ellipsoid.ball(np.zeros(2), 1.0),
                        Q=ex.Q, R=ex.R, N=ex.N, K=ex.K, contraction=0.9, terminal_set="rpi")
    with pytest.raises(ExportError, match="terminal_set='level'"):
        export_controller(HomotheticTubeMPC(pb), tmp_path / "out")
    assert not (tmp_path / "out").exists()


@needs_cc
def test_tube_mpc_fallback_matches_python(tube_exports):
    """The candidate of Theorem 3.1 (u = K x + shifted v, then v = 0), as in Python."""
    from ampc.control.export.steps import tube_parameters
    from ampc.estimation import PolytopicSetMembership

    ex, pb = tube_example(0.02)
    res, _ = tube_exports["RMPC2"]
    ctrl = tube_controllers()["RMPC2"]()
    est = PolytopicSetMembership(ex.system, pb.Theta0, pb.disturbance_set,
                                 directions=pb.Theta0.A)
    c = CompiledStep(res.path)
    tol = tube_input_tol(ctrl)
    x = np.asarray(ex.x0, dtype=float)
    ctrl.reset(x)
    c.reset()
    a = ctrl.act(x, 0, est.estimate)
    c.step(x, tube_parameters(ctrl))
    far = np.array([50.0, -50.0])  # infeasible: OSQP detects it, both apply the candidate
    for k in range(1, pb.N + 3):
        a = ctrl.act(far, k, est.estimate)
        u_c, info = c.step(far, tube_parameters(ctrl))
        assert a.info.status == SolveStatus.FALLBACK and info["status"] == "fallback"
        assert info["fallback"] == a.info.fallback == "shifted_previous"
        np.testing.assert_allclose(u_c, a.inputs[0], atol=tol, rtol=0)


def test_tube_mpc_with_online_lmi_is_refused(tmp_path):
    from ampc.control import AdaptiveElasticTubeMPC

    _, pb = tube_example(0.02)
    with pytest.raises(ExportError, match="LMI") as err:
        export_controller(AdaptiveElasticTubeMPC(pb), tmp_path / "alg31")
    assert "\n" not in str(err.value)
    assert not (tmp_path / "alg31").exists()


# ------------------------------------------------------------------- ALMPC / RMPC

def almpc_controller(kind: str, solver: str):
    from ampc.control.almpc import ALMPC, RMPC, ALMPCConfig
    from ampc.models.agv import lemniscate_reference

    return (ALMPC if kind == "ALMPC" else RMPC)(ALMPCConfig(solver=solver),
                                                 lemniscate_reference())


@pytest.fixture(scope="module")
def almpc_export(tmp_path_factory):
    if not HAVE_CC:
        pytest.skip("no C compiler (cc/gcc) and make on the PATH")
    folder = tmp_path_factory.mktemp("export") / "almpc"
    res = export_controller(almpc_controller("ALMPC", "ipopt"), folder)
    build(res.path)
    return res, counted_library(res.path)


#: input tolerance against each Python solver of (6.16) (tol 1e-12): the SQP controller
#: runs the same method from the same start (agreement to rounding; 1e3 x tol allowed);
#: IPOPT solves the problem with its bounds relaxed by bound_relax_factor = 1e-8 (then
#: clipped), so its inputs differ from the exact KKT point by that order: 100 x 1e-8.
ALMPC_TOL = {"sqp": 1e-9, "ipopt": 1e-6}


@needs_cc
@pytest.mark.parametrize("kind,solver", [("ALMPC", "sqp"), ("ALMPC", "ipopt"),
                                         ("RMPC", "sqp")])
def test_almpc_closed_loop_matches_python(almpc_export, kind, solver):
    """The dead-zone RLS estimate enters as parameters (r_hat and the radii (6.15))."""
    from ampc.control.export.steps import almpc_parameters
    from ampc.models.agv import euler_step

    res, counted = almpc_export
    ctl = almpc_controller(kind, solver)
    est = ctl.default_estimator(0.004)
    c = with_counter(CompiledStep(res.path, counted))
    x = np.array([0.2, -0.2, np.pi / 2])
    rng = np.random.default_rng(0)
    ctl.reset(x)
    c.reset()
    est.reset()
    before = c.lib.ampc_test_alloc_count()
    slack_seen = False
    for k in range(12):
        e = est.estimate
        a = ctl.act(x, k, e)
        u_c, info = c.step(x, almpc_parameters(ctl, k, e))
        assert a.info.status == SolveStatus.OPTIMAL and info["status"] == "optimal"
        np.testing.assert_allclose(u_c, a.inputs[0], atol=ALMPC_TOL[solver], rtol=0)
        assert abs(info["cost"] - a.info.cost) <= 1e3 * ALMPC_TOL[solver]
        assert info["slack_active"] == a.info.slack_active
        slack_seen |= info["slack_active"]
        d = rng.uniform(-0.002, 0.002, 3) * np.array([1.0, 1.0, 0.0])
        x_next = euler_step(x, a.inputs[0], 0.68, 0.1) + d
        est.update(x, a.inputs, x_next)
        x = x_next
    assert slack_seen  # the soft robustness constraints were active at the start
    assert c.lib.ampc_test_alloc_count() == before, "ampc_step allocated on the heap"


@needs_cc
def test_almpc_terminal_law_is_6_13(almpc_export):
    """The generated fallback law equals the Python (6.13) around the reference."""
    import ctypes

    from ampc.control.export.steps import almpc_parameters
    from ampc.estimation import ParameterEstimate
    from ampc.models.agv import position_error, terminal_control_law

    res, _ = almpc_export
    ctl = almpc_controller("ALMPC", "sqp")
    lib = ctypes.CDLL(str((res.path / "libampc.so").resolve()))
    c = ctl.config
    for k in (0, 7):
        p = almpc_parameters(ctl, k, ParameterEstimate(theta_hat=np.array([0.62]),
                                                       radius=0.1))
        eta = np.array([0.3, -0.1, 1.2])
        eta_s, u_s = ctl.reference.window(k, c.T, c.dt)
        r_hat = p[3 * (c.T + 1) + 2 * c.T]
        want = terminal_control_law(position_error(eta, eta_s[0]), eta_s[0, 2] - eta[2],
                                    u_s[0], r_hat, c.K)
        full = np.concatenate([eta, p])
        out = np.zeros(2)
        dp = ctypes.POINTER(ctypes.c_double)
        args = (dp * 2)(eta.ctypes.data_as(dp), full.ctypes.data_as(dp))
        outs = (dp * 1)(out.ctypes.data_as(dp))
        iw = (ctypes.c_longlong * 64)()
        w = (ctypes.c_double * 4096)()
        assert lib.ampc_terminal(args, outs, iw, w, 0) == 0
        np.testing.assert_allclose(out, np.ravel(want), atol=1e-12)


def test_rmpc_exports_the_almpc_problem(tmp_path):
    """RMPC is the ALMPC's NLP with other parameter values: the same generated solver."""
    a = export_controller(almpc_controller("ALMPC", "sqp"), tmp_path / "a")
    r = export_controller(almpc_controller("RMPC", "sqp"), tmp_path / "r")
    assert (a.path / "ampc_solver.c").read_text() == (r.path / "ampc_solver.c").read_text()
    # on the prior (r0_bar, sigma_check) alpha of (6.14) is RMPC's 1/xi_alpha: the same data
    np.testing.assert_allclose(a.manifest["p_default"], r.manifest["p_default"], rtol=1e-12)


# ------------------------------------------------------------------- LipschitzRobustNMPC

def lipschitz_nmpc(**cfg):
    import casadi as ca

    from ampc.control.lipschitz_nmpc import (
        LipschitzNMPCConfig,
        LipschitzRobustNMPC,
        linearise,
        terminal_ingredients,
    )
    from ampc.models.quadrotor import ibvs_dynamics, ibvs_study

    st = ibvs_study()
    xr, ur = np.array([*st.s_ref, 0.0, 0.0, 0.0]), np.zeros(4)
    x, u = ca.SX.sym("x", 7), ca.SX.sym("u", 4)
    f = ca.Function("f", [x, u], [ibvs_dynamics(x, u, st.desired_depth)])
    Q, R = np.diag(st.Q), np.diag(st.R)
    ti = terminal_ingredients(*linearise(f, xr, ur), Q, R, kappa=0.1)
    xm, um = np.array(st.x_max), np.array(st.u_max)
    return LipschitzRobustNMPC(
        f, x_r=xr, u_r=ur, x_bounds=(-xm, xm), u_bounds=(-um, um), Q=Q, R=R, P=ti.P,
        K=ti.K, epsilon=st.epsilon, L=st.lipschitz, omega_bar=st.omega_bar,
        delta=st.delta, horizon_steps=4, config=LipschitzNMPCConfig(**cfg))


@pytest.fixture(scope="module")
def lipschitz_export(tmp_path_factory):
    if not HAVE_CC:
        pytest.skip("no C compiler (cc/gcc) and make on the PATH")
    folder = tmp_path_factory.mktemp("export") / "lipschitz"
    res = export_controller(lipschitz_nmpc(), folder)
    build(res.path)
    return res, counted_library(res.path)


@needs_cc
def test_lipschitz_nmpc_closed_loop_matches_python(lipschitz_export):
    """Algorithm 5.1 from a far start: softened steps with the hard re-solve, then the
    unsoftened ones; the same generated SQP as the Python fast path (to its iteration
    limit, where one side may stop one iteration earlier: both usable, inputs within
    10 tol / (2 lambda_min(R)))."""
    res, counted = lipschitz_export
    ctl = lipschitz_nmpc()
    c = with_counter(CompiledStep(res.path, counted))
    tol = 10 * 1e-8 / (2 * float(np.min(np.linalg.eigvalsh(ctl.R))))
    x = np.array([0.881, 0.764, 3.0, 0.174, 0.0, 0.0, 0.0])
    ctl.reset(x)
    c.reset()
    rng = np.random.default_rng(0)
    before = c.lib.ampc_test_alloc_count()
    softened = []
    for k in range(14):
        a = ctl.act(x, k)
        u_c, info = c.step(x)
        assert a.info.status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL)
        assert info["status"] in ("optimal", "suboptimal")
        assert info["slack_active"] == a.info.slack_active
        np.testing.assert_allclose(u_c, a.inputs[0], atol=tol, rtol=0)
        softened.append(info["slack_active"])
        x = np.asarray(ctl.F(x, a.inputs[0])[0]).ravel() + rng.uniform(-1e-3, 1e-3, 7)
    assert softened[0]  # the far start needs the soft terminal constraint
    assert c.lib.ampc_test_alloc_count() == before, "ampc_step allocated on the heap"


@needs_cc
def test_lipschitz_nmpc_dual_mode_is_latched(lipschitz_export):
    res, _ = lipschitz_export
    ctl = lipschitz_nmpc()
    c = CompiledStep(res.path)
    x = ctl.x_r + 1e-3 * np.ones(7)
    ctl.reset(x)
    c.reset()
    a = ctl.act(x, 0)
    u_c, info = c.step(x)
    assert a.info.status == SolveStatus.NO_SOLVE and info["status"] == "no_solve"
    np.testing.assert_allclose(u_c, a.inputs[0], atol=1e-12)
    far = ctl.x_r + np.array([0.5, 0, 0, 0, 0, 0, 0])
    assert c.step(far)[1]["status"] == "no_solve"  # latched, as Algorithm 5.1


def test_lipschitz_nmpc_wall_clock_guard_is_refused(tmp_path):
    with pytest.raises(ExportError, match="deadline") as err:
        export_controller(lipschitz_nmpc(deadline=0.05), tmp_path / "l")
    assert "\n" not in str(err.value) and not (tmp_path / "l").exists()
