"""Quintic interpolating splines through joint via-points, for whole populations of duration vectors.

Via-points q_0..q_n (n+1, J) are reached at knots t_i = sum(h_0..h_{i-1}); the arm is at rest at both
ends (velocity and acceleration zero). The interpolant is the C4 quintic spline with knots at the
via-points: the B-spline of degree 5 that ``scipy.interpolate.make_interp_spline`` builds with those
end conditions (:func:`bspline`, the wire form). For optimisation the same spline is computed in
piecewise-polynomial form for P duration vectors at once (:func:`population`): per segment a quintic
Hermite polynomial whose knot velocities and accelerations solve the C3/C4 continuity conditions,
a block-tridiagonal system solved in O(n) per individual.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.interpolate import BSpline, make_interp_spline

DEGREE = 5


@njit(cache=True, nogil=True)
def _knot_derivatives(QP, H, V, A):  # pragma: no cover
    """Block-Thomas solve of jerk and snap continuity at interior knots; V, A (P, n+1, J) out. Via-points
    QP (1 or P, n+1, J): one set for every individual, or each its own."""
    P, n = H.shape
    J = QP.shape[2]
    m = n - 1
    if m <= 0:
        return
    Cp = np.empty((m, 2, 2))
    Dp = np.empty((m, 2, J))
    for p in range(P):
        Q = QP[p if QP.shape[0] > 1 else 0]
        for k in range(m):
            i = k + 1
            hl = H[p, i - 1]
            hr = H[p, i]
            hl2, hr2 = hl * hl, hr * hr
            hl3, hr3 = hl2 * hl, hr2 * hr
            # rows: jerk continuity, snap continuity; columns: (v, a)
            a00, a01 = -24.0 / hl2, -3.0 / hl
            a10, a11 = -168.0 / hl3, -24.0 / hl2
            b00, b01 = -36.0 / hl2 + 36.0 / hr2, 9.0 / hl + 9.0 / hr
            b10, b11 = -192.0 / hl3 - 192.0 / hr3, 36.0 / hl2 - 36.0 / hr2
            c00, c01 = 24.0 / hr2, -3.0 / hr
            c10, c11 = -168.0 / hr3, 24.0 / hr2
            if k > 0:
                # B - A C'_{k-1}
                b00 -= a00 * Cp[k - 1, 0, 0] + a01 * Cp[k - 1, 1, 0]
                b01 -= a00 * Cp[k - 1, 0, 1] + a01 * Cp[k - 1, 1, 1]
                b10 -= a10 * Cp[k - 1, 0, 0] + a11 * Cp[k - 1, 1, 0]
                b11 -= a10 * Cp[k - 1, 0, 1] + a11 * Cp[k - 1, 1, 1]
            det = b00 * b11 - b01 * b10
            i00, i01, i10, i11 = b11 / det, -b01 / det, -b10 / det, b00 / det
            Cp[k, 0, 0] = i00 * c00 + i01 * c10
            Cp[k, 0, 1] = i00 * c01 + i01 * c11
            Cp[k, 1, 0] = i10 * c00 + i11 * c10
            Cp[k, 1, 1] = i10 * c01 + i11 * c11
            for j in range(J):
                dl = Q[i, j] - Q[i - 1, j]
                dr = Q[i + 1, j] - Q[i, j]
                r0 = 60.0 * dr / hr3 - 60.0 * dl / hl3
                r1 = -360.0 * dl / (hl3 * hl) - 360.0 * dr / (hr3 * hr)
                if k > 0:
                    r0 -= a00 * Dp[k - 1, 0, j] + a01 * Dp[k - 1, 1, j]
                    r1 -= a10 * Dp[k - 1, 0, j] + a11 * Dp[k - 1, 1, j]
                Dp[k, 0, j] = i00 * r0 + i01 * r1
                Dp[k, 1, j] = i10 * r0 + i11 * r1
        for j in range(J):
            V[p, 0, j] = 0.0
            A[p, 0, j] = 0.0
            V[p, n, j] = 0.0
            A[p, n, j] = 0.0
            xv = Dp[m - 1, 0, j]
            xa = Dp[m - 1, 1, j]
            V[p, m, j] = xv
            A[p, m, j] = xa
            for k in range(m - 2, -1, -1):
                nv = Dp[k, 0, j] - (Cp[k, 0, 0] * xv + Cp[k, 0, 1] * xa)
                na = Dp[k, 1, j] - (Cp[k, 1, 0] * xv + Cp[k, 1, 1] * xa)
                xv, xa = nv, na
                V[p, k + 1, j] = xv
                A[p, k + 1, j] = xa


@njit(cache=True, nogil=True)
def _sample_kernel(coeffs, H, u, orders, out):  # pragma: no cover
    """Derivatives ``orders`` (R,) of every segment's quintic at fractions u (S,): out (R, P, n, S, J)."""
    P, n, J, _ = coeffs.shape
    S = u.shape[0]
    for p in range(P):
        for i in range(n):
            h = H[p, i]
            for s_ in range(S):
                t = u[s_] * h
                for j in range(J):
                    c0, c1, c2, c3, c4, c5 = (coeffs[p, i, j, 0], coeffs[p, i, j, 1], coeffs[p, i, j, 2],
                                              coeffs[p, i, j, 3], coeffs[p, i, j, 4], coeffs[p, i, j, 5])
                    for r in range(orders.shape[0]):
                        o = orders[r]
                        if o == 0:
                            v = c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * c5))))
                        elif o == 1:
                            v = c1 + t * (2.0 * c2 + t * (3.0 * c3 + t * (4.0 * c4 + t * 5.0 * c5)))
                        elif o == 2:
                            v = 2.0 * c2 + t * (6.0 * c3 + t * (12.0 * c4 + t * 20.0 * c5))
                        elif o == 3:
                            v = 6.0 * c3 + t * (24.0 * c4 + t * 60.0 * c5)
                        elif o == 4:
                            v = 24.0 * c4 + t * 120.0 * c5
                        else:
                            v = 120.0 * c5
                        out[r, p, i, s_, j] = v


@dataclass(frozen=True)
class PiecewiseQuintic:
    """P splines in power form per segment: q(t_i + s) = sum_k coeffs[p, i, j, k] s^k, 0 <= s <= h[p, i].

    ``coeffs`` (P, n, J, 6), ``durations`` (P, n); knot velocities/accelerations (P, n+1, J).
    """

    coeffs: np.ndarray
    durations: np.ndarray
    knot_velocity: np.ndarray
    knot_acceleration: np.ndarray

    def evaluate(self, u: np.ndarray, order: int = 0) -> np.ndarray:
        """Derivative ``order`` (0..5) at fractions u (S,) of each segment: (P, n, S, J)."""
        return self.sample(u, (order,))[0]

    def sample(self, u: np.ndarray, orders=(0, 1, 2)) -> list[np.ndarray]:
        """Derivatives of the given orders at fractions u (S,) of each segment, each (P, n, S, J):
        Horner's rule per segment and joint, one compiled loop with no intermediate arrays."""
        u = np.ascontiguousarray(u, dtype=float)
        P, n, J, _ = self.coeffs.shape
        out = np.empty((len(orders), P, n, len(u), J))
        _sample_kernel(np.ascontiguousarray(self.coeffs), np.ascontiguousarray(self.durations), u,
                       np.asarray(orders, dtype=np.int64), out)
        return list(out)

    def segments(self, idx: np.ndarray) -> PiecewiseQuintic:
        """The same population restricted to segments ``idx`` (k,)."""
        return PiecewiseQuintic(self.coeffs[:, idx], self.durations[:, idx], self.knot_velocity[:, idx],
                                self.knot_acceleration[:, idx])

    def jerk_coeffs(self) -> np.ndarray:
        """Jerk per segment as a quadratic in s: (P, n, J, 3) with j(s) = e0 + e1 s + e2 s^2."""
        c = self.coeffs
        return np.stack([6.0 * c[..., 3], 24.0 * c[..., 4], 60.0 * c[..., 5]], axis=-1)


def population(via_points: np.ndarray, durations: np.ndarray) -> PiecewiseQuintic:
    """The rest-to-rest quintic spline for each row of ``durations`` (P, n) through via_points (n+1, J),
    or through each individual's own via-points (P, n+1, J)."""
    Q = np.ascontiguousarray(via_points, dtype=float)
    Q = Q[None] if Q.ndim == 2 else Q
    H = np.ascontiguousarray(np.atleast_2d(durations), dtype=float)
    P, n = H.shape
    if Q.shape[1] != n + 1:
        raise ValueError(f"{Q.shape[1]} via-points need {Q.shape[1] - 1} durations, got {n}")
    if Q.shape[0] not in (1, P):
        raise ValueError(f"via-points for {Q.shape[0]} individuals, durations for {P}")
    V = np.zeros((P, n + 1, Q.shape[2]))
    A = np.zeros_like(V)
    _knot_derivatives(Q, H, V, A)
    h = H[:, :, None]
    q0, q1 = Q[:, :-1, :], Q[:, 1:, :]
    v0, v1, a0, a1 = V[:, :-1], V[:, 1:], A[:, :-1], A[:, 1:]
    d = q1 - q0
    c3 = (20.0 * d - (8.0 * v1 + 12.0 * v0) * h - (3.0 * a0 - a1) * h ** 2) / (2.0 * h ** 3)
    c4 = (-30.0 * d + (14.0 * v1 + 16.0 * v0) * h + (3.0 * a0 - 2.0 * a1) * h ** 2) / (2.0 * h ** 4)
    c5 = (12.0 * d - 6.0 * (v1 + v0) * h - (a0 - a1) * h ** 2) / (2.0 * h ** 5)
    coeffs = np.stack([np.broadcast_to(q0, v0.shape), v0, a0 / 2.0, c3, c4, c5], axis=-1)
    return PiecewiseQuintic(coeffs, H, V, A)


def knots_from_durations(durations: np.ndarray) -> np.ndarray:
    """Times of the via-points (n+1,) from durations (n,), starting at 0."""
    return np.concatenate([[0.0], np.cumsum(np.asarray(durations, dtype=float))])


def bspline(via_points: np.ndarray, durations: np.ndarray) -> BSpline:
    """The same spline as a scipy BSpline (degree 5, clamped knots, control points (n+5, J))."""
    Q = np.asarray(via_points, dtype=float)
    t = knots_from_durations(durations)
    zeros = np.zeros(Q.shape[1])
    bc = ([(1, zeros), (2, zeros)], [(1, zeros), (2, zeros)])
    return make_interp_spline(t, Q, k=DEGREE, bc_type=bc)
