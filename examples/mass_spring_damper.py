"""Mass-spring-damper with uncertain stiffness and damping: adaptive vs robust tube MPC.

A user's own system, not in the thesis: ``m q'' + c q' + k q = u`` with
``k = k0 + dk``, ``c = c0 + dc``, ``theta = (dk, dc)`` unknown in a box ``Theta_0``,
discretised by forward Euler (``x = (q, q')``, period ``dt``) into the form (3.1)
``x+ = A(theta) x + B(theta) u + w`` with an additive ``||w||_inf <= wbar``.

Controllers (Ch. 3 of the thesis): :class:`~ampc.control.AdaptiveElasticTubeMPC`
(Algorithm 3.1, its parameter set from :class:`~ampc.estimation.PolytopicSetMembership`
since there is a disturbance) against the robust :class:`~ampc.control.ElasticTubeMPC`
(Fleming et al. 2015, the set stays ``Theta_0``) and the homothetic
:class:`~ampc.control.HomotheticTubeMPC` (Lorenzen et al. 2019, which learns the set too
but keeps a constant cost). Prints each controller's cost ``J`` and its
guarantee audit and saves ``mass_spring_damper.png`` (states and inputs).

Run: ``python examples/mass_spring_damper.py [--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ampc.control import (  # noqa: E402
    AdaptiveElasticTubeMPC,
    ElasticTubeMPC,
    HomotheticTubeMPC,
    TubeMPCProblem,
)
from ampc.estimation import PolytopicSetMembership  # noqa: E402
from ampc.models import LinearParametricPlant, LinearParametricSystem  # noqa: E402
from ampc.sets import Polytope  # noqa: E402
from ampc.sim import ConstraintSpec, UniformBox, simulate  # noqa: E402
from ampc.sim import metrics as m  # noqa: E402

DT = 0.2            # sampling period [s]
MASS = 1.0          # [kg]
K0, C0 = 1.0, 0.4   # nominal stiffness [N/m] and damping [N s/m]
DK, DC = 0.5, 0.3   # Theta_0 = [-DK, DK] x [-DC, DC]
THETA_TRUE = np.array([0.4, -0.25])   # the plant is stiffer and less damped
WBAR = 0.005        # ||w||_inf
Q_MAX, V_MAX, U_MAX = 2.0, 2.0, 1.5
X0 = np.array([0.5, 0.0])   # inside every controller's feasible region (homothetic: smallest)


def system() -> LinearParametricSystem:
    """Forward-Euler discretisation, affine in ``theta = (dk, dc)``."""
    A0 = np.array([[1.0, DT], [-DT * K0 / MASS, 1.0 - DT * C0 / MASS]])
    B0 = np.array([[0.0], [DT / MASS]])
    A_dk = np.array([[0.0, 0.0], [-DT / MASS, 0.0]])
    A_dc = np.array([[0.0, 0.0], [0.0, -DT / MASS]])
    zero = np.zeros((2, 1))
    return LinearParametricSystem(A0, (A_dk, A_dc), B0, (zero, zero))


def constraints() -> tuple[np.ndarray, np.ndarray]:
    """``|q| <= Q_MAX``, ``|q'| <= V_MAX``, ``|u| <= U_MAX`` as ``F x + G u <= 1`` (3.2)."""
    F = np.array([[1 / Q_MAX, 0], [-1 / Q_MAX, 0], [0, 1 / V_MAX], [0, -1 / V_MAX],
                  [0, 0], [0, 0]])
    G = np.array([[0], [0], [0], [0], [1 / U_MAX], [-1 / U_MAX]])
    return F, G



def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few steps only")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"),
                    help="folder of the figure (default: examples/out/)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    steps = 6 if args.quick else 40
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    sys_ = system()
    F, G = constraints()
    Theta0 = Polytope.box([-DK, -DC], [DK, DC])
    W = Polytope.box(-WBAR * np.ones(2), WBAR * np.ones(2))
    Q, R = np.eye(2), 0.1 * np.eye(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # CVXPY "inaccurate" (checked in ampc)
        pb = TubeMPCProblem(sys_, F=F, G=G, theta_set=Theta0, Q=Q, R=R, N=10,
                            disturbance_set=W)
    controllers = {
        "adaptive (Alg. 3.1)": AdaptiveElasticTubeMPC(pb, name="adaptive"),
        "elastic (robust)": ElasticTubeMPC(pb, name="elastic"),
        "homothetic (adaptive)": HomotheticTubeMPC(pb, name="homothetic"),
    }
    results = {}
    clean = True
    for label, ctrl in controllers.items():
        plant = LinearParametricPlant(sys_, theta_true=THETA_TRUE,
                                      disturbance=UniformBox.symmetric(WBAR, 2), dt=DT)
        # the elastic tube MPC is robust (keeps Theta_0); the other two learn the set
        est = (None if type(ctrl) is ElasticTubeMPC else
               PolytopicSetMembership(sys_, pb.Theta0, W, directions=pb.Theta0.A))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            res = simulate(plant, ctrl, X0, steps, estimator=est,
                           constraints=ConstraintSpec(mixed=(F, G)), seed=args.seed,
                           weights=(Q, R))
        results[label] = res
        J = m.cumulative_quadratic_cost(res.state, res.input, Q, R)
        audit = res.audit.as_dict()
        clean = clean and res.audit.clean
        size = "" if res.set_size is None else (
            f"   set size {res.set_size[0]:.4g} -> {res.set_size[-1]:.4g}")
        print(f"{label:22s} J = {J:9.4f}{size}   audit {audit}")

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 7))
    for label, res in results.items():
        t = DT * np.arange(res.state.shape[0])
        axes[0].plot(t, res.state[:, 0], label=label)
        axes[1].plot(t, res.state[:, 1], label=label)
        axes[2].step(t[:-1], res.input[:, 0], where="post", label=label)
    for ax, name, bound in zip(axes, ("position q", "velocity q'", "force u"),
                               (Q_MAX, V_MAX, U_MAX), strict=True):
        ax.axhline(bound, color="k", lw=0.5, ls="--")
        ax.axhline(-bound, color="k", lw=0.5, ls="--")
        ax.set_ylabel(name)
    axes[0].legend()
    axes[2].set_xlabel("time [s]")
    fig.suptitle(f"mass-spring-damper, theta = (dk, dc) unknown, ||w|| <= {WBAR:g}")
    fig.tight_layout()
    path = out / "mass_spring_damper.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"figure: {path}")
    return 0 if clean else 3


if __name__ == "__main__":
    sys.exit(main())
