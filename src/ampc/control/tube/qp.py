"""Problem P of Sec. 3.4.4 as one sparse QP, built once and updated in place.

Decision vector ``(v_0..v_{N-1}, z_0..z_L, alpha_0..alpha_L, sigma_0..sigma_L, b,
z_b, sigma_b)`` with ``L = N + M`` (``sigma`` for homothetic tubes only, ``b`` with the
``"rpi"`` terminal set only, ``z_b, sigma_b`` for both); rows:

* ``z_0 = x_k`` (the constraint of P);
* (3.13) ``z_{l+1} = phi_hat z_l + B_hat v_l`` (``v_l = 0`` for ``l >= N``), with
  ``phi_hat = A(theta_hat) + B(theta_hat) K``: the nominal model under ``u = K x + v``
  (elastic tubes only; see ``homothetic`` below);
* (3.15a) ``H alpha_l + (F + G K) z_l + G v_l <= 1`` for ``l = 0..L``;
* (3.15b) ``alpha_{l+1} >= H^j alpha_l + V (Dphi^j z_l + DB^j v_l) + w_bar`` for every
  vertex slot ``j`` and ``l = 0..L-1`` (``w_bar = h_W(V_i)``, zero without a disturbance);
* ``alpha_0 >= 0`` (``e_{0|k} = 0`` lies in ``S_{0|k}``);
* terminal (``terminal_set="rpi"``, the default of :class:`TubeMPCProblem`): the last
  cross-section ``X_L = {x : V x <= beta_L}``, ``beta_L = alpha_L + V z_L``, lies in a
  terminal tube ``{x : V x <= b}`` whose sizes ``b`` are decision variables in the robust
  positively invariant set of the tube dynamics under ``u = K x``,
  ``B = {b : H b <= 1, b >= H^j b + w_bar for every vertex slot j}``:
  ``beta_L <= b``, ``H b <= 1``, ``(I - H^j) b >= w_bar``. Since ``H^j >= 0``, every
  ``beta <= b`` with ``b`` in ``B`` has the successor ``b`` again (``H^j beta + w_bar <=
  H^j b + w_bar <= b``) and meets (3.15a) (``H beta <= H b <= 1``), so the set
  ``{beta : beta <= b, b in B}`` is RPI for the tube sizes; it contains the homothetic
  level ``gamma 1`` of the ``"level"`` terminal set whenever that one is admissible. For
  the homothetic tubes ``b = sigma_b 1 + V z_b`` (one more free centre and size).
  ``terminal_set="level"``: ``0 <= alpha_L + V z_L <= gamma 1`` with ``gamma = 1 /
  ||H||_inf`` -- the tube inside ``gamma {x : V x <= 1}``, invariant for every
  ``phi(theta)`` when ``max_j ||H^j||_inf gamma + w_bar <= gamma`` (see
  ``docs/reproduction.md``: this is how (3.20a,b) are made rigorous);
* with ``homothetic=True`` (RMPC2) the rows ``alpha_{l,i} - sigma_l = 0``, i.e.
  ``alpha_l = sigma_l 1`` (the decision vector then ends with ``sigma_0..sigma_L``), and,
  as in Lorenzen, Cannon, Allgöwer (2019), the tube centres ``z_1..z_L`` are decision
  variables (no (3.13)): (3.15b) is written directly for the tube
  ``X_l = {x : V x <= beta_l}``, ``beta_l = alpha_l + V z_l``, as
  ``beta_{l+1} >= H^j beta_l + V B^j v_l + w_bar`` (``H^j V = V phi^j``). Tying a
  homothetic tube's centre to the nominal model would break recursive feasibility: the
  candidate's centres ``z'_l`` differ from ``z*_{l+1}`` by the one-step prediction
  error and the scalar ``sigma`` cannot absorb that shift (see
  :meth:`TubeQP.shifted_candidate` for the candidate that works).

Cost ``J_k = xi' W xi`` with ``xi = (z_0, v) = (x_k, v)`` (problem P): ``v' W_vv v +
2 x' W_xv v`` plus the constant ``x' W_xx x``.

Vertex slots: the QP has a fixed number of vertex slots; a parameter set with fewer
vertices repeats its first vertex (repeated rows are redundant).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from ampc.control.ocp import DEFAULT_QP_SOLVER, ParametricQP, QPSolution

__all__ = ["TubeQP", "ray_directions"]


def ray_directions(n: int, n_rays: int) -> np.ndarray:
    """Unit directions of the feasible-region rays: ``n_rays`` even angles in 2-D; the
    ``2 n`` axis directions and ``n_rays`` seeded Gaussian ones otherwise."""
    if n == 2:
        ang = 2 * np.pi * np.arange(n_rays) / n_rays
        return np.column_stack([np.cos(ang), np.sin(ang)])
    D = np.random.default_rng(0).standard_normal((n_rays, n))
    D = np.vstack([np.eye(n), -np.eye(n), D])
    return D / np.linalg.norm(D, axis=1, keepdims=True)


class _Builder:
    """COO triplets with named blocks whose entries are parameters."""

    def __init__(self) -> None:
        self.r: list[np.ndarray] = []
        self.c: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.params: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {}
        self.m = 0

    def block(self, r0: int, c0: int, M: np.ndarray, param: str | None = None) -> None:
        M = np.atleast_2d(np.asarray(M, dtype=float))
        ii, jj = np.meshgrid(np.arange(M.shape[0]), np.arange(M.shape[1]), indexing="ij")
        rr, cc = (ii + r0).ravel(), (jj + c0).ravel()
        self.r.append(rr)
        self.c.append(cc)
        self.v.append(M.ravel())
        if param is not None:
            pr, pc = self.params.setdefault(param, ([], []))
            pr.append(rr)
            pc.append(cc)

    def matrix(self, n: int) -> sp.csc_matrix:
        """CSC with every declared entry structural (scipy keeps explicit zeros here)."""
        r, c, v = (np.concatenate(a) for a in (self.r, self.c, self.v))
        A = sp.csc_matrix((v, (r, c)), shape=(self.m, n))
        A.sum_duplicates()
        A.sort_indices()
        return A


class TubeQP:
    """The QP of problem P for one :class:`~ampc.control.tube.design.TubeMPCProblem`.

    Parameters
    ----------
    problem
        The problem and its offline design.
    n_slots
        Number of parameter-vertex slots.
    solver
        Backend of :class:`~ampc.control.ocp.ParametricQP` (an exact one: the tube
        guarantees need a primal residual <= 1e-7).
    """

    def __init__(self, problem: Any, n_slots: int, solver: str = DEFAULT_QP_SOLVER,
                 homothetic: bool = False) -> None:
        d = problem.design
        self.problem = problem
        n, m, N, M = problem.n_x, problem.n_u, problem.N, problem.M
        L = N + M
        V, H, FK = d["V"], d["H"], d["FK"]
        nv, nF = V.shape[0], FK.shape[0]
        self.n, self.m_u, self.N, self.L, self.nv, self.n_slots = n, m, N, L, nv, n_slots
        iv = 0
        iz = N * m
        ia = iz + (L + 1) * n
        isg = ia + (L + 1) * nv
        self.rpi_terminal = d.get("terminal_set", "level") == "rpi"
        ib = isg + ((L + 1) if homothetic else 0)
        izb = ib + (nv if self.rpi_terminal else 0)
        nz = izb + ((n + 1) if (self.rpi_terminal and homothetic) else 0)
        self.homothetic = bool(homothetic)
        self.iv, self.iz, self.ia, self.isg, self.nz = iv, iz, ia, isg, nz
        self.ib, self.izb = ib, izb

        def vi(l: int) -> int:
            return iv + l * m

        def zi(l: int) -> int:
            return iz + l * n

        def ai(l: int) -> int:
            return ia + l * nv

        b = _Builder()
        lo: list[np.ndarray] = []
        hi: list[np.ndarray] = []
        bparams: dict[str, np.ndarray] = {}

        def rows(k: int, lower: np.ndarray | float, upper: np.ndarray | float,
                 name: str | None = None) -> int:
            r0 = b.m
            b.m += k
            lo.append(np.broadcast_to(np.asarray(lower, dtype=float), (k,)).copy())
            hi.append(np.broadcast_to(np.asarray(upper, dtype=float), (k,)).copy())
            if name is not None:
                bparams[name] = np.concatenate([bparams.get(name, np.zeros(0, int)),
                                                np.arange(r0, r0 + k)])
            return r0

        eye_n = np.eye(n)
        # z_0 = x_k
        r = rows(n, 0.0, 0.0, "x0")
        b.block(r, zi(0), eye_n)
        # (3.13) -- elastic tubes only: the homothetic tubes' centres z_1..z_L are free
        phi0 = d["phis0"][0]
        B0 = problem.system.B0
        for ell in range(0 if homothetic else L):
            r = rows(n, 0.0, 0.0)
            b.block(r, zi(ell + 1), eye_n)
            b.block(r, zi(ell), -phi0, "phi_hat")
            if ell < N:
                b.block(r, vi(ell), -B0, "B_hat")
        # (3.15a)
        for ell in range(L + 1):
            r = rows(nF, -np.inf, 1.0)
            b.block(r, ai(ell), H)
            b.block(r, zi(ell), FK)
            if ell < N:
                b.block(r, vi(ell), problem.G)
        # (3.15b)
        w_bar = d["w_bar"]
        for ell in range(L):
            for _j in range(n_slots):
                r = rows(nv, w_bar, np.inf)
                b.block(r, ai(ell + 1), np.eye(nv))
                if homothetic:  # beta_{l+1} = alpha_{l+1} + V z_{l+1}
                    b.block(r, zi(ell + 1), V)
                b.block(r, ai(ell), -np.ones((nv, nv)) * 0.0, "Hj")
                b.block(r, zi(ell), np.zeros((nv, n)), "dphi")
                if ell < N:
                    b.block(r, vi(ell), np.zeros((nv, m)), "dB")
        # alpha_0 >= 0
        r = rows(nv, 0.0, np.inf)
        b.block(r, ai(0), np.eye(nv))
        if self.rpi_terminal:
            # terminal tube sizes b in B: beta_L <= b, H b <= 1, (I - H^j) b >= w_bar
            r = rows(nv, -np.inf, 0.0)
            b.block(r, ai(L), np.eye(nv))
            b.block(r, zi(L), V)
            b.block(r, ib, -np.eye(nv))
            r = rows(nF, -np.inf, 1.0)
            b.block(r, ib, H)
            for _j in range(n_slots):
                r = rows(nv, w_bar, np.inf)
                b.block(r, ib, np.eye(nv), "IHj")
            if homothetic:  # b = sigma_b 1 + V z_b
                r = rows(nv, 0.0, 0.0)
                b.block(r, ib, np.eye(nv))
                b.block(r, izb, -V)
                b.block(r, izb + n, -np.ones((nv, 1)))
        else:
            # terminal 0 <= alpha_L + V z_L <= gamma
            r = rows(nv, 0.0, d["gamma_box"])
            b.block(r, ai(L), np.eye(nv))
            b.block(r, zi(L), V)
        # homothetic rows alpha_l = sigma_l 1 (RMPC2 only)
        if homothetic:
            for ell in range(L + 1):
                r = rows(nv, 0.0, 0.0)
                b.block(r, ai(ell), np.eye(nv))
                b.block(r, isg + ell, -np.ones((nv, 1)))
        A = b.matrix(nz)
        self._param_rc = {k: (np.concatenate(v[0]), np.concatenate(v[1]))
                          for k, v in b.params.items()}
        # cost: v' W_vv v (P = 2 W_vv) on the v block
        Nm = N * m
        P = sp.lil_matrix((nz, nz))
        W0 = d["W0"]
        P[:Nm, :Nm] = 2.0 * W0[n:, n:] + 1e-12 * np.eye(Nm)
        P = sp.csc_matrix(P)
        iu = np.triu_indices(Nm)
        q = np.zeros(nz)
        self.qp = ParametricQP(P, q, A, np.concatenate(lo), np.concatenate(hi),
                               solver=solver, residual_tol=1e-7, name="tube MPC (problem P)")
        for k, (rr, cc) in self._param_rc.items():
            self.qp.add_parameter(k, "A", (rr, cc))
        for k, idx in bparams.items():
            self.qp.add_parameter(k, "bounds", idx)
        self.qp.add_parameter("W_vv", "P", iu)
        self.qp.add_parameter("q_v", "q", np.arange(Nm))
        self._iu = iu
        self.W = W0
        self.x = np.zeros(n)
        self.theta_hat = np.asarray(d["theta_hat0"], dtype=float).copy()
        self._ampc_loaded: tuple[Any, Any] = (None, None)
        self.set_cost(W0)

    # ------------------------------------------------------------------ updates

    def set_state(self, x: np.ndarray) -> None:
        """``z_0 = x_k`` and the linear cost term ``2 W_vx x``."""
        self.x = np.asarray(x, dtype=float).copy()
        n = self.n
        self.qp.set_parameters(x0=self.x, q_v=2.0 * self.W[n:, :n] @ self.x)

    def set_cost(self, W: np.ndarray) -> None:
        """``W_{k+1}`` of Lemma 3.2."""
        n = self.n
        self.W = np.asarray(W, dtype=float)
        Wvv = 2.0 * self.W[n:, n:] + 1e-12 * np.eye(self.W.shape[0] - n)
        self.qp.set_parameters(W_vv=Wvv[self._iu], q_v=2.0 * self.W[n:, :n] @ self.x)

    def set_model(self, theta_hat: np.ndarray, vertices: np.ndarray,
                  Hj: list[np.ndarray]) -> None:
        """Nominal model ``theta_hat`` and the vertices ``theta^j`` with multipliers ``H^j``."""
        pb = self.problem
        s, K, V = pb.system, pb.K, pb.V
        N, L = self.N, self.L
        Ah, Bh = s.A(theta_hat), s.B(theta_hat)
        phi_hat = Ah + Bh @ K
        verts = np.asarray(vertices, dtype=float)
        nvtx = verts.shape[0]
        if nvtx > self.n_slots:
            raise ValueError(f"{nvtx} vertices for {self.n_slots} slots")
        idx = list(range(nvtx)) + [0] * (self.n_slots - nvtx)
        dphi, dB = [], []
        # elastic rows are written relative to the nominal model, homothetic rows in
        # beta = alpha + V z (free centres): theta_hat does not enter them
        ref_phi = 0.0 if self.homothetic else phi_hat
        ref_B = 0.0 if self.homothetic else Bh
        for j in range(nvtx):
            Aj, Bj = s.A(verts[j]), s.B(verts[j])
            dphi.append(V @ (Aj + Bj @ K - ref_phi))
            dB.append(V @ (Bj - ref_B))
        hj, dp, db = [], [], []
        for ell in range(L):
            for j in idx:
                hj.append((-Hj[j]).ravel())
                dp.append((-dphi[j]).ravel())
                if ell < N:
                    db.append((-dB[j]).ravel())
        model = {"Hj": np.concatenate(hj), "dphi": np.concatenate(dp),
                 "dB": np.concatenate(db)}
        if self.rpi_terminal:
            eye = np.eye(self.nv)
            model["IHj"] = np.concatenate([(eye - Hj[j]).ravel() for j in idx])
        if not self.homothetic:
            model["phi_hat"] = np.concatenate([(-phi_hat).ravel()] * L)
            model["B_hat"] = np.concatenate([(-Bh).ravel()] * N)
        self.theta_hat = np.asarray(theta_hat, dtype=float).copy()
        self.qp.set_parameters(**model)

    # ------------------------------------------------------------------ solve

    def solve(self) -> QPSolution:
        """Solve with the current data (the residual is checked by ParametricQP)."""
        return self.qp.solve()

    def shifted_candidate(self, zvec: np.ndarray, x_next: np.ndarray) -> np.ndarray:
        """The candidate of Theorem 3.1 at ``k + 1`` from the solution ``zvec`` at ``k``.

        Built for the data now loaded (the new ``theta_hat``, vertices, ``H^j``) and the
        measured ``x_next``, in ``beta_l = alpha_l + V z_l`` (the upper bounds
        ``V x <= beta_l`` of the tube cross-sections):

        * ``v' = (v*_1, ..., v*_{N-1}, 0)``;
        * elastic: ``z'`` from ``x_next`` by the new nominal model (3.13),
          ``beta'_l = beta*_{l+1}`` (``l < L``) -- the same sets ``X_{l|k+1} = X*_{l+1|k}``
          as in the proof -- and ``beta'_L = gamma 1``;
        * homothetic: ``z'_0 = x_next``, ``sigma'_0 = 0``; ``(z'_l, sigma'_l) =
          (z*_{l+1}, sigma*_{l+1})`` for ``0 < l < L``; ``z'_L = 0``, ``sigma'_L = gamma``.

        Why it satisfies the new constraints (no dependence on ``theta_hat``): with
        ``H(theta)`` affine, every row of (3.15b), ``beta_{l+1} >= H(theta) beta_l +
        V B(theta) v_l + w_bar``, is affine in ``theta``, so the old rows on the vertices of
        ``Theta_k`` imply those on any ``Theta_{k+1} subset Theta_k``. ``x_next`` lies in the
        old first cross-section (``theta*`` in ``Theta_k``), hence ``V x_next <= beta*_1``
        and, ``H(theta) >= 0``, ``H(theta) V x_next <= H(theta) beta*_1``; (3.15a) at
        ``l = 0`` follows the same way from ``H >= 0``; the appended ``gamma 1`` satisfies
        the last tube row because ``max_j ||H^j||_inf gamma + w_bar <= gamma`` (checked at
        design) and ``0 <= beta*_L <= gamma 1``, and (3.15a) there because
        ``||H||_inf gamma = 1``.

        With the ``"rpi"`` terminal set (free terminal sizes ``b`` in ``B``, see the
        module docstring) the appended cross-section is the old terminal tube itself:
        ``beta'_L = b*`` and ``b' = b*`` (homothetic: ``(z'_L, sigma'_L) = (z_b*,
        sigma_b*)``, the same ``(z_b, sigma_b)``). The last tube row holds because
        ``beta*_L <= b*`` and ``H(theta) >= 0`` give ``H(theta) beta*_L + w_bar <=
        H(theta) b* + w_bar <= b*``; (3.15a) at ``l = L`` because ``H b* <= 1``; and
        ``b*`` stays in ``B`` for the new vertices because its rows, too, are affine in
        ``theta`` -- so Theorem 3.1 holds with this terminal set, and Theorem 3.2's cost
        argument, which uses only this candidate's ``v'``, is unchanged.
        """
        d = self.problem.design
        V, gamma = d["V"], float(d["gamma_box"])
        N, L, n, m = self.N, self.L, self.n, self.m_u
        zvec = np.asarray(zvec, dtype=float)
        old = self.split(zvec)
        beta = old["alpha"] + old["z"] @ V.T
        v = np.vstack([old["v"][1:], np.zeros((1, m))])
        out = np.zeros(self.nz)
        out[self.iv:self.iz] = v.ravel()
        if self.rpi_terminal:  # the terminal tube's data are kept
            out[self.ib:] = zvec[self.ib:]
            b_term = zvec[self.ib:self.izb]
        z = np.zeros((L + 1, n))
        z[0] = np.asarray(x_next, dtype=float)
        if self.homothetic:
            sigma = np.zeros(L + 1)
            sig_old = zvec[self.isg:self.isg + L + 1]
            z[1:L] = old["z"][2:L + 1]
            sigma[1:L] = sig_old[2:L + 1]
            if self.rpi_terminal:
                z[L] = zvec[self.izb:self.izb + n]
                sigma[L] = zvec[self.izb + n]
            else:
                sigma[L] = gamma
            alpha = np.outer(sigma, np.ones(self.nv))
            out[self.isg:self.isg + L + 1] = sigma
        else:
            s, K = self.problem.system, self.problem.K
            Bh = s.B(self.theta_hat)
            phi_hat = s.A(self.theta_hat) + Bh @ K
            for ell in range(L):
                z[ell + 1] = phi_hat @ z[ell] + (Bh @ v[ell] if ell < N else 0.0)
            last = b_term if self.rpi_terminal else gamma * np.ones(self.nv)
            beta_new = np.vstack([beta[1:], last[None, :]])
            alpha = beta_new - z @ V.T
        out[self.iz:self.ia] = z.ravel()
        out[self.ia:self.isg] = alpha.ravel()
        return out

    def constraint_violation(self, zvec: np.ndarray) -> float:
        """Largest violation of the loaded constraints ``l <= A z <= u`` at ``zvec``."""
        q = self.qp
        Az = q.A @ np.asarray(zvec, dtype=float)
        return float(max(np.max(q.l - Az), np.max(Az - q.u), 0.0))

    def split(self, zvec: np.ndarray) -> dict[str, np.ndarray]:
        """``v (N, n_u)``, ``z (L+1, n_x)``, ``alpha (L+1, n_v)`` of a solution vector."""
        return {
            "v": zvec[self.iv:self.iz].reshape(self.N, self.m_u),
            "z": zvec[self.iz:self.ia].reshape(self.L + 1, self.n),
            "alpha": zvec[self.ia:self.isg].reshape(self.L + 1, self.nv),
            "b": zvec[self.ib:self.izb],
        }

    def ray_lengths(self, directions: np.ndarray, radius_cap: float = 1e4) -> np.ndarray:
        """``t*(d) = max {t in [0, radius_cap] : P feasible at x = t d}`` per row ``d`` of
        ``directions`` (one LP each, HiGHS, with the data now loaded; 0 when infeasible).

        The feasible region of P is the projection of a polyhedron (convex, containing
        the origin when P is feasible there), so the hull of the points ``t* d`` is an inner
        estimate of it, exact at those points.
        """
        import scipy.optimize

        q = self.qp
        A = q.A.tocsc()
        lo, up = q.l.copy(), q.u.copy()
        x0_rows = q._params["x0"].index
        lo[x0_rows], up[x0_rows] = 0.0, 0.0
        fin_u, fin_l = np.isfinite(up), np.isfinite(lo)
        out = []
        for dvec in np.atleast_2d(np.asarray(directions, dtype=float)):
            col = np.zeros(A.shape[0])
            col[x0_rows] = -dvec
            Aa = sp.hstack([sp.csc_matrix(col[:, None]), A]).tocsr()
            A_ub = sp.vstack([Aa[fin_u], -Aa[fin_l]])
            b_ub = np.concatenate([up[fin_u], -lo[fin_l]])
            c = np.zeros(Aa.shape[1])
            c[0] = -1.0
            bounds = [(0.0, radius_cap)] + [(None, None)] * A.shape[1]
            res = scipy.optimize.linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=bounds,
                                         method="highs")
            out.append(float(res.x[0]) if res.status == 0 else 0.0)
        return np.array(out)

    def cost(self, zvec: np.ndarray) -> float:
        """``J_k = xi' W xi`` with ``xi = (x_k, v)``."""
        xi = np.concatenate([self.x, zvec[self.iv:self.iz]])
        return float(xi @ self.W @ xi)
