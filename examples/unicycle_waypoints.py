"""A differential-drive robot following a closed path through the user's own waypoints:
adaptive learning MPC (ALMPC, Ch. 6 of the thesis) vs its robust counterpart.

The waypoints are not in the thesis. The path through them is their trigonometric
interpolant (period ``PERIOD``): a sum of sines and cosines written with CasADi
operations, so :class:`~ampc.models.PathReference` derives the reference heading, speed
and turn rate of eq. (6.3) by algorithmic differentiation. The head-point distance ``r*``
of the vehicle is unknown in ``R0 = [0.45, 0.95]``; :class:`~ampc.control.ALMPC` learns it
with the dead-zone RLS estimator of Alg. 6.1 (:meth:`~ampc.control.ALMPC.default_estimator`,
prior ``r = 0.7``, ``sigma = 0.25``), :class:`~ampc.control.RMPC` uses the nominal
``r = 0.7`` and the whole ``R0``. Prints ``J_p``, ``MSE_x``, ``MSE_u`` and the audit of each
and saves ``unicycle_waypoints.png`` (paths and position errors).

Run: ``python examples/unicycle_waypoints.py [--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ampc.control import ALMPC, RMPC, ALMPCConfig  # noqa: E402
from ampc.models import (  # noqa: E402
    AGVPlant,
    PathReference,
    closed_loop_errors,
    trigonometric_path,
)
from ampc.sets import Polytope  # noqa: E402
from ampc.sim import ConstraintSpec, simulate  # noqa: E402

#: The user's waypoints (metres), visited in order on a closed path.
WAYPOINTS = np.array([[1.0, 0.0], [0.6, 0.7], [-0.2, 0.6], [-0.9, 0.1],
                      [-0.5, -0.6], [0.4, -0.7]])
PERIOD = 60.0        # seconds per lap: slow enough for |v| <= 0.6, |omega| <= pi/8
R_STAR = 0.55        # true head-point distance (unknown to the controllers)
D_MAX = 0.004        # disturbance bound |d_p| <= D_MAX (the estimator's dead zone)



def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few steps only")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"),
                    help="folder of the figure (default: examples/out/)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    cfg = ALMPCConfig(solver="sqp")
    steps = 8 if args.quick else int(PERIOD / cfg.dt)
    ref = PathReference(trigonometric_path(WAYPOINTS, PERIOD), name="waypoints")
    t_grid = np.arange(steps + 1) * cfg.dt
    u_s = ref.input(t_grid)
    print(f"reference: max v_s = {np.max(np.abs(u_s[:, 0])):.3f} (<= {cfg.v_max}), "
          f"max |omega_s| = {np.max(np.abs(u_s[:, 1])):.3f} (<= {cfg.omega_max:.3f})")
    eta0 = ref.state(np.array([0.0]))[0] + np.array([-0.1, 0.1, 0.0])
    box = Polytope.box([-cfg.v_max, -cfg.omega_max], [cfg.v_max, cfg.omega_max])
    results, clean = {}, True
    for label in ("ALMPC", "RMPC"):
        plant = AGVPlant(R_STAR, dt=cfg.dt, disturbance_bound=D_MAX)
        ctrl = ALMPC(cfg, ref) if label == "ALMPC" else RMPC(cfg, ref)
        est = ctrl.default_estimator(D_MAX) if label == "ALMPC" else None
        res = simulate(plant, ctrl, eta0, steps, estimator=est,
                       constraints=ConstraintSpec(input=box), seed=args.seed)
        results[label] = res
        pe, du = closed_loop_errors(ref, res.state, res.input, res.dt, R_STAR)  # (6.8)
        mse_x = float(np.sum(pe**2) / steps)
        mse_u = float(np.sum(du**2) / steps)
        J_p = 0.02 * float(np.sum(pe**2)) + 0.1 * float(np.sum(du**2))
        r_hat = "" if res.theta_hat is None else f"  r_hat = {res.theta_hat[-1, 0]:.3f}"
        audit = res.audit.as_dict()
        clean = clean and res.audit.clean
        print(f"{label:6s} J_p = {J_p:.4f}  MSE_x = {mse_x:.2e}  MSE_u = {mse_u:.2e}{r_hat}"
              f"   audit {audit}")

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4.5))
    tt = np.linspace(0.0, PERIOD, 400)
    eta_ref = ref.state(tt)
    ax0.plot(eta_ref[:, 0], eta_ref[:, 1], "k--", lw=0.8, label="reference")
    ax0.plot(WAYPOINTS[:, 0], WAYPOINTS[:, 1], "ks", ms=5, label="waypoints")
    for label, res in results.items():
        ax0.plot(res.state[:, 0], res.state[:, 1], label=label)
        pe, _ = closed_loop_errors(ref, res.state, res.input, res.dt, R_STAR)
        ax1.semilogy(res.time, np.linalg.norm(pe, axis=1), label=label)
    ax0.set_aspect("equal")
    ax0.legend()
    ax0.set_title("midpoint path")
    ax1.set_xlabel("time [s]")
    ax1.set_ylabel("||p_e||")
    ax1.legend()
    fig.tight_layout()
    path = out / "unicycle_waypoints.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"figure: {path}")
    return 0 if clean else 3


if __name__ == "__main__":
    sys.exit(main())
