"""The numba kernels of the timing problem's evaluation: exact per-segment peaks of velocity,
acceleration and jerk of a population of quintic splines, and sampled positions, velocities and
rigid-body torques (Pinocchio's model as arrays, :func:`scancell.cell.dynamics.rnea_point`)."""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from scancell.cell.dynamics import rnea_point


@njit(cache=True, nogil=True, inline="always")
def _cubic_roots(a3, a2, a1, a0, roots):  # pragma: no cover
    """Real roots of a3 s^3 + a2 s^2 + a1 s + a0 into roots (3,); returns their count. Closed form
    (trigonometric / Cardano), then two Newton steps each for full precision."""
    scale = max(abs(a3), abs(a2), abs(a1), abs(a0))
    if scale == 0.0:
        return 0
    if abs(a3) <= 1e-12 * scale:
        if abs(a2) <= 1e-12 * scale:
            if a1 == 0.0:
                return 0
            roots[0] = -a0 / a1
            return 1
        disc = a1 * a1 - 4.0 * a2 * a0
        if disc < 0.0:
            return 0
        sq = np.sqrt(disc)
        qq = -0.5 * (a1 + (sq if a1 >= 0.0 else -sq))
        roots[0] = qq / a2
        if qq == 0.0:
            return 1
        roots[1] = a0 / qq
        return 2
    b, c, d = a2 / a3, a1 / a3, a0 / a3
    p = c - b * b / 3.0
    q = 2.0 * b * b * b / 27.0 - b * c / 3.0 + d
    shift = -b / 3.0
    disc = q * q / 4.0 + p * p * p / 27.0
    if disc > 0.0:
        sq = np.sqrt(disc)
        u = np.cbrt(-q / 2.0 + sq)
        v = np.cbrt(-q / 2.0 - sq)
        roots[0] = u + v + shift
        count = 1
    elif p == 0.0:
        roots[0] = shift
        count = 1
    else:
        r = 2.0 * np.sqrt(-p / 3.0)
        arg = 3.0 * q / (p * r)
        arg = min(1.0, max(-1.0, arg))
        phi = np.arccos(arg) / 3.0
        for k in range(3):
            roots[k] = r * np.cos(phi - 2.0 * np.pi * k / 3.0) + shift
        count = 3
    for k in range(count):
        x = roots[k]
        for _ in range(2):
            f = ((a3 * x + a2) * x + a1) * x + a0
            df = (3.0 * a3 * x + 2.0 * a2) * x + a1
            if df != 0.0:
                x -= f / df
        roots[k] = x
    return count


@njit(cache=True, nogil=True)
def _segment_kernel(coeffs, H, vel_peak, jerk_peak, acc_peak, jerk_sq):  # pragma: no cover
    """Exact per-segment peaks of |velocity| (quartic, extremes at the real roots of the acceleration),
    |acceleration| (cubic, at the roots of the jerk) and |jerk| (quadratic), and the exact integral of
    jerk^2, from power coefficients (P, n, J, 6)."""
    P, n, J, _ = coeffs.shape
    roots = np.empty(3)
    for p in range(P):
        for i in range(n):
            h = H[p, i]
            for j in range(J):
                c1, c2, c3, c4, c5 = (coeffs[p, i, j, 1], coeffs[p, i, j, 2], coeffs[p, i, j, 3],
                                      coeffs[p, i, j, 4], coeffs[p, i, j, 5])
                e0, e1, e2 = 6.0 * c3, 24.0 * c4, 60.0 * c5           # jerk = e0 + e1 s + e2 s^2
                jp = max(abs(e0), abs(e0 + e1 * h + e2 * h * h))
                if e2 != 0.0:
                    sv = -e1 / (2.0 * e2)
                    if 0.0 < sv < h:
                        jp = max(jp, abs(e0 + e1 * sv + e2 * sv * sv))
                jerk_peak[p, i, j] = jp
                a0, a1, a2, a3 = 2.0 * c2, 6.0 * c3, 12.0 * c4, 20.0 * c5  # acc = a0 + a1 s + a2 s^2 + a3 s^3
                ap = max(abs(a0), abs(a0 + h * (a1 + h * (a2 + h * a3))))
                if e2 != 0.0:
                    disc = e1 * e1 - 4.0 * e0 * e2
                    if disc >= 0.0:
                        sq = np.sqrt(disc)
                        qq = -0.5 * (e1 + (sq if e1 >= 0.0 else -sq))
                        for r in (qq / e2, e0 / qq if qq != 0.0 else -1.0):
                            if 0.0 < r < h:
                                ap = max(ap, abs(a0 + r * (a1 + r * (a2 + r * a3))))
                elif e1 != 0.0:
                    r = -e0 / e1
                    if 0.0 < r < h:
                        ap = max(ap, abs(a0 + r * (a1 + r * (a2 + r * a3))))
                acc_peak[p, i, j] = ap
                vp = max(abs(c1), abs(c1 + h * (2.0 * c2 + h * (3.0 * c3 + h * (4.0 * c4 + h * 5.0 * c5)))))
                nr = _cubic_roots(a3, a2, a1, a0, roots)
                for k in range(nr):
                    r = roots[k]
                    if 0.0 < r < h:
                        vp = max(vp, abs(c1 + r * (2.0 * c2 + r * (3.0 * c3 + r * (4.0 * c4 + r * 5.0 * c5)))))
                vel_peak[p, i, j] = vp
                h2 = h * h
                jerk_sq[p, i, j] = (e0 * e0 * h + e0 * e1 * h2 + (e1 * e1 + 2.0 * e0 * e2) * h2 * h / 3.0
                                    + e1 * e2 * h2 * h2 / 2.0 + e2 * e2 * h2 * h2 * h / 5.0)


@njit(cache=True, nogil=True, fastmath=True, parallel=True)
def _sampled_kernel(R_parent, p_parent, mass, com, inertia_c, armature, gravity,
                    q, qd, qdd, qd_max, q_max, q_min, tau_max, tau_all):  # pragma: no cover
    """Per-sample inverse dynamics into tau_all (P, n, S, J), reduced in place: per segment max|qd|,
    max q, min q, max|tau| (P, n, J)."""
    P, n, S, J = q.shape
    for p in prange(P):
        F = np.empty((J, 3))
        M = np.empty((J, 3))
        tau = np.empty(J)
        cq = np.empty(J)
        sq = np.empty(J)
        for i in range(n):
            for j in range(J):
                tau_max[p, i, j] = 0.0
                qd_max[p, i, j] = 0.0
                q_max[p, i, j] = -np.inf
                q_min[p, i, j] = np.inf
            for k in range(S):
                for j in range(J):
                    cq[j] = np.cos(q[p, i, k, j])
                    sq[j] = np.sin(q[p, i, k, j])
                rnea_point(R_parent, p_parent, mass, com, inertia_c, armature, gravity,
                           cq, sq, qd[p, i, k], qdd[p, i, k], F, M, tau)
                for j in range(J):
                    v = qd[p, i, k, j]
                    t = tau[j]
                    tau_all[p, i, k, j] = t
                    qd_max[p, i, j] = max(qd_max[p, i, j], abs(v))
                    q_max[p, i, j] = max(q_max[p, i, j], q[p, i, k, j])
                    q_min[p, i, j] = min(q_min[p, i, j], q[p, i, k, j])
                    tau_max[p, i, j] = max(tau_max[p, i, j], abs(t))
