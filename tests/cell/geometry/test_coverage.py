"""Coverage bookkeeping against brute force."""
import numpy as np

from scancell.cell.geometry.coverage import Region, covered_by


def test_covered_by_is_any_point_within_the_radius_as_brute_force_finds():
    """Seeded: clustered returns (a scan line's dense points) over a plate of samples, with points exactly
    on, just inside and just outside the radius; empty inputs cover nothing."""
    rng = np.random.default_rng(5)
    for trial in range(20):
        N, M, r = int(rng.integers(1, 400)), int(rng.integers(0, 3000)), float(rng.uniform(5e-4, 5e-3))
        S = rng.uniform([0, 0, 0], [0.2, 0.1, 0.002], (N, 3))
        centres = rng.uniform([0, 0, 0], [0.2, 0.1, 0.002], (max(M // 200, 1), 3))
        P = centres[rng.integers(0, len(centres), M)] + rng.normal(0, 0.01, (M, 3))
        if M and N:
            u = rng.normal(size=3)
            P[0] = S[0] + u / np.linalg.norm(u) * r * (1 - 1e-9)
            P[-1] = S[-1] + u / np.linalg.norm(u) * r * (1 + 1e-6)
        region = Region(S, np.tile([0.0, 0.0, 1.0], (N, 1)), np.ones(N, bool), 0.02, 0.001, np.zeros(N, int), ())
        want = np.zeros(N, bool)
        for i in range(0, M, 500):
            d = np.linalg.norm(S[:, None, :] - P[None, i:i + 500, :], axis=2)
            want |= (d <= r).any(axis=1)
        np.testing.assert_array_equal(covered_by(region, P, r), want, err_msg=f"trial {trial}")
