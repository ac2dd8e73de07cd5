"""Speed of the core set operations (Polytope, Zonotope, Ellipsoid) in dimensions 2, 4, 6,
and of the invariant-set computations of :mod:`ampc.invariance` built on them.

A plain script (not a test): ``python benchmarks/sets.py``.  Each operation runs on
seeded random data (random polytopes are hulls of ``2 dim + 4`` Gaussian points); every
timing is the median over 7 repeats (3 for operations slower than 0.2 s) of the mean of
``number`` calls (``number`` chosen so one repeat lasts about 5 ms).  As a machine-independent
baseline, the same run times one ``scipy.optimize.linprog`` (HiGHS) solve of an LP of
the same size (``dim`` variables, as many rows as the benchmark polytope ``P``); the
ratio column is ``op median / LP median``.

Polytope operations start from fresh objects built from ``(A, b)`` arrays in every call,
so the cached vertices of one call do not speed up the next ("cold" timings).

Invariant sets (dimension 2: the Sec. 3.5 example of the thesis; dimension 3: seeded
random data): the maximal PI set of ``x+ = Phi(theta*) x`` and the maximal robust PI set
for the 8 vertex matrices of the circumscribed octagon, the 0.9-contractive polytope of
the same family, the maximal RPI set with a box disturbance and the epsilon = 1e-2
outer mRPI approximation.

The last line printed is one JSON object::

    {"benchmark": "sets", "median_ms": {"<op>@<dim>": ...}, "ratio_vs_lp": {...},
     "machine": "<nproc> cores"}
"""

from __future__ import annotations

import json
import os
import statistics
import time
import timeit
from collections.abc import Callable

import numpy as np
from scipy.optimize import linprog

from ampc import invariance
from ampc.models.examples import ch3_linear_example
from ampc.sets.ellipsoid import Ellipsoid
from ampc.sets.polytope import Polytope
from ampc.sets.zonotope import Zonotope, interval_matrix_zonotope_product

DIMS = (2, 4, 6)
INVARIANCE_DIMS = (2, 3)
REPEATS = 7
SLOW_REPEATS = 3  # for operations whose first call takes longer than SLOW_S
SLOW_S = 0.2
TARGET_S = 0.005  # aim for one repeat of about 5 ms
MAX_NUMBER = 200


def n_points(n: int) -> int:
    """Vertex count of the random benchmark polytopes (16 in 6-D: ~185 facets)."""
    return 2 * n + 4


def median_ms(fn: Callable[[], object]) -> float:
    """Median over the repeats of the mean time per call of ``fn``, in milliseconds."""
    t0 = time.perf_counter()
    fn()  # warm-up (imports, first-call caches of the libraries)
    first = time.perf_counter() - t0
    number = int(min(MAX_NUMBER, max(1, TARGET_S // max(first, 1e-7))))
    repeats = SLOW_REPEATS if first > SLOW_S else REPEATS
    times = timeit.repeat(fn, number=number, repeat=repeats)
    return 1e3 * statistics.median(times) / number


def random_polytope(rng: np.random.Generator, n: int, n_points: int) -> Polytope:
    """Hull of ``n_points`` Gaussian points (a random full-dimensional polytope)."""
    return Polytope.from_vertices(rng.standard_normal((n_points, n)))


def fresh(p: Polytope) -> Polytope:
    return Polytope(np.array(p.A), np.array(p.b))


def polytope_ops(rng: np.random.Generator, n: int) -> dict[str, Callable[[], object]]:
    pts = rng.standard_normal((n_points(n), n))
    P = random_polytope(rng, n, n_points(n))
    Q = Polytope.from_vertices(0.2 * rng.standard_normal((n + 3, n)))
    big = Polytope.box(-5.0 * np.ones(n), 5.0 * np.ones(n))
    # P with redundant rows: its own rows shifted outwards plus a large box.
    red_A = np.vstack([P.A, P.A, big.A])
    red_b = np.concatenate([P.b, P.b + 0.5, big.b])
    M = rng.standard_normal((n, n)) + 2.0 * np.eye(n)
    d = rng.standard_normal(n)
    Pa, Pb, Qa, Qb = P.A.copy(), P.b.copy(), Q.A.copy(), Q.b.copy()
    shifted_a, shifted_b = P.A.copy(), P.b + 0.3
    return {
        "polytope.from_vertices": lambda: Polytope.from_vertices(pts),
        "polytope.vertices": lambda: Polytope(Pa, Pb).vertices,
        "polytope.minimal": lambda: Polytope(red_A, red_b).minimal(),
        "polytope.minkowski_sum": lambda: Polytope(Pa, Pb) + Polytope(Qa, Qb),
        "polytope.pontryagin_difference": lambda: Polytope(Pa, Pb) - Polytope(Qa, Qb),
        "polytope.intersect_minimal": lambda: (
            Polytope(Pa, Pb) & Polytope(shifted_a, shifted_b) & Polytope(big.A, big.b)
        ).minimal(),
        "polytope.linear_map": lambda: M @ Polytope(Pa, Pb),
        "polytope.support": lambda: Polytope(Pa, Pb).support(d),
        "polytope.is_subset": lambda: Polytope(Pa, Pb).is_subset(Polytope(shifted_a, shifted_b)),
        "polytope.volume": lambda: Polytope(Pa, Pb).volume(),
    }


def zonotope_ops(rng: np.random.Generator, n: int) -> dict[str, Callable[[], object]]:
    z1 = Zonotope(rng.standard_normal(n), rng.standard_normal((n, 2 * n)))
    z2 = Zonotope(rng.standard_normal(n), rng.standard_normal((n, 2 * n)))
    many = Zonotope(rng.standard_normal(n), rng.standard_normal((n, 10 * n)))
    small = Zonotope(rng.standard_normal(n), rng.standard_normal((n, n + 2)))
    M = rng.standard_normal((n, n))
    jc, jr = rng.standard_normal((n, n)), rng.uniform(0.0, 0.1, (n, n))
    x = z1.sample(1, rng)[0]
    return {
        "zonotope.sum": lambda: z1 + z2,
        "zonotope.linear_map": lambda: M @ z1,
        "zonotope.reduce": lambda: many.reduce(2.0),
        "zonotope.to_polytope": lambda: small.to_polytope(),
        "zonotope.interval_matrix_map": lambda: interval_matrix_zonotope_product(jc, jr, z1),
        "zonotope.contains": lambda: z1.contains(x),
    }


def ellipsoid_ops(rng: np.random.Generator, n: int) -> dict[str, Callable[[], object]]:
    a = rng.standard_normal((n, n))
    e = Ellipsoid(rng.standard_normal(n), a @ a.T + 0.1 * np.eye(n))
    return {"ellipsoid.outer_polytope": lambda: e.outer_polytope()}


def invariance_ops(rng: np.random.Generator, n: int) -> dict[str, Callable[[], object]]:
    """Invariant-set computations: the Sec. 3.5 example in 2-D, seeded random data in 3-D."""
    if n == 2:
        ex = ch3_linear_example()
        sysm = ex.system

        def phi(t: np.ndarray) -> np.ndarray:
            return sysm.A(t) + sysm.B(t) @ ex.K

        H = np.vstack([np.eye(2), -np.eye(2), ex.K, -ex.K])
        X = Polytope(H, np.r_[17.0, 17.0, 17.0, 17.0, 4.0, 4.0])
        ang = 2 * np.pi * np.arange(8) / 8
        octagon = np.column_stack([np.cos(ang), np.sin(ang)]) / np.cos(np.pi / 8)
        family = [phi(t) for t in octagon]
        A = phi(ex.theta_true)
    else:
        X = Polytope.box(-rng.uniform(0.5, 3.0, n), rng.uniform(0.5, 3.0, n))
        family = []
        for _ in range(3):
            M = rng.standard_normal((n, n))
            family.append(0.85 * M / np.linalg.norm(M, 2))
        A = family[0]
    W = Polytope.box(-0.02 * np.ones(n), 0.02 * np.ones(n))
    stable = 0.7 * A / max(1.0, float(np.max(np.abs(np.linalg.eigvals(A)))))
    Xa, Xb = X.A.copy(), X.b.copy()
    return {
        "invariance.maximal_pi": lambda: invariance.maximal_positive_invariant(
            A, Polytope(Xa, Xb)
        ),
        "invariance.maximal_robust_pi": lambda: invariance.maximal_positive_invariant(
            family, Polytope(Xa, Xb)
        ),
        "invariance.contractive_polytope": lambda: invariance.contractive_polytope(
            family, 0.9, Polytope(Xa, Xb)
        ),
        "invariance.maximal_rpi": lambda: invariance.maximal_positive_invariant(
            A, Polytope(Xa, Xb), W=W
        ),
        "invariance.minimal_rpi_outer": lambda: invariance.minimal_rpi_outer(
            stable, W, 1e-2
        ),
    }


def lp_baseline(rng: np.random.Generator, n: int) -> float:
    """Median ms of one HiGHS solve of ``max c'x`` over a random polytope like ``P``."""
    P = random_polytope(rng, n, n_points(n))
    A, b = np.array(P.A), np.array(P.b)
    c = rng.standard_normal(n)
    bounds = [(None, None)] * n

    def solve() -> None:
        res = linprog(-c, A_ub=A, b_ub=b, bounds=bounds, method="highs")
        assert res.status == 0

    return median_ms(solve)


def main() -> None:
    start = time.perf_counter()
    medians: dict[str, float] = {}
    ratios: dict[str, float] = {}
    rows: list[tuple[str, int, float, float]] = []
    for n in sorted(set(DIMS) | set(INVARIANCE_DIMS)):
        rng = np.random.default_rng(1000 + n)
        lp_ms = lp_baseline(rng, n)
        medians[f"linprog_highs@{n}"] = round(lp_ms, 4)
        rows.append(("linprog_highs (baseline)", n, lp_ms, 1.0))
        ops: dict[str, Callable[[], object]] = {}
        if n in DIMS:
            ops = {**polytope_ops(rng, n), **zonotope_ops(rng, n), **ellipsoid_ops(rng, n)}
        if n in INVARIANCE_DIMS:
            ops.update(invariance_ops(np.random.default_rng(2000 + n), n))
        for name, fn in ops.items():
            ms = median_ms(fn)
            key = f"{name}@{n}"
            medians[key] = round(ms, 4)
            ratios[key] = round(ms / lp_ms, 3)
            rows.append((name, n, ms, ms / lp_ms))
    width = max(len(r[0]) for r in rows)
    print(f"{'operation':<{width}}  dim  median_ms  ratio_vs_lp")
    for name, n, ms, ratio in sorted(rows, key=lambda r: (r[0], r[1])):
        print(f"{name:<{width}}  {n:>3}  {ms:>9.4f}  {ratio:>11.3f}")
    print(f"total benchmark time: {time.perf_counter() - start:.1f} s")
    print(
        json.dumps(
            {
                "benchmark": "sets",
                "median_ms": medians,
                "ratio_vs_lp": ratios,
                "machine": f"{os.cpu_count()} cores",
            }
        )
    )


if __name__ == "__main__":
    main()
