"""Coverage bookkeeping against brute force."""
import numpy as np
import pytest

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


def _box_region(seed: int, **kw):
    from scancell.cell.geometry.coverage import sample_region
    from scancell.cell.raycast import CellScene
    from scancell.schemas.task import ScanSpec
    from tests.parts import cell_with, pose

    cell = cell_with("builtin:box", pose((0.4, 0.3, 0.0)), fixtures=[])
    return cell, sample_region(cell, ScanSpec(faces="all_visible"), CellScene(cell), np.random.default_rng(seed), **kw)


def test_a_small_face_group_is_sampled_densely_and_weighted_by_its_area():
    """The box's 16 x 12 cm ends would get ~3000 samples at the even density: they are topped up,
    each sample standing for less area, so every group's area and share stay right."""
    from scancell.cell.geometry import coverage as cov

    cell, region = _box_region(0)
    _, even = _box_region(0, min_group_samples=0)
    counts = {g: int(region.of_group(i).sum()) for i, g in enumerate(region.group_names)}
    assert min(counts.values()) >= cov.MIN_GROUP_SAMPLES and counts["+z"] == int(even.of_group(0).sum())
    area = {g: float(region.weights[region.of_group(i)].sum()) for i, g in enumerate(region.group_names)}
    assert area["+z"] == pytest.approx(0.22 * 0.16, rel=0.02) and area["+x"] == pytest.approx(0.16 * 0.12, rel=0.02)
    assert region.area_m2 == pytest.approx(sum(area.values())) == pytest.approx(even.area_m2, rel=0.02)
    assert region.weights[region.of_group(1)].max() < region.weights[region.of_group(0)].min()
    # the area fractions of a state: weighted, summing to one over the region and within each group
    state = np.where(region.group == 0, cov.COVERED, cov.GAP).astype(np.int8)
    fr = cov.fractions(region, state)
    assert sum(fr.values()) == pytest.approx(1.0) and fr["covered"] == pytest.approx(area["+z"] / region.area_m2)
    assert cov.group_fractions(region, state)["+x"]["area_m2"] == pytest.approx(area["+x"])


def test_a_coverage_figure_s_sampling_error_is_what_its_samples_allow():
    """Seeded: the share of each end of the box with x above its middle (truly 1/2), estimated from
    20 samplings, scatters as the reported error says (within 3 sigma each time, about 1 sigma RMS),
    and the error of a topped-up group is at most 0.8 point."""
    from scancell.cell.geometry import coverage as cov

    z = []
    for seed in range(20):
        cell, region = _box_region(seed)
        m = region.of_group(1)                                    # +x: its width runs along y in the part
        P = (region.points - cell.X_WP[:3, 3]) @ cell.X_WP[:3, :3]
        hit = m & (P[:, 1] > 0.0)
        se = cov.coverage_error(region, hit, m)
        assert 0.004 < se <= 0.0081
        z.append((float(hit[m].mean()) - 0.5) / se)
    assert np.max(np.abs(z)) < 3.0 and 0.4 < np.sqrt(np.mean(np.square(z))) < 1.6


def test_a_measured_coverage_is_sampled_again_until_it_is_within_half_a_point():
    """The box's +x end half covered: its 4000 samples leave 0.8 point; the denser sampling that the
    measured figure is reported on brings every group within 0.5 point, and the estimate stays right.
    A region already measured that closely is not sampled again."""
    from scancell.cell.geometry import coverage as cov
    from scancell.cell.raycast import CellScene
    from scancell.schemas.task import ScanSpec

    cell, region = _box_region(3)

    def half(r):
        P = (r.points - cell.X_WP[:3, 3]) @ cell.X_WP[:3, :3]
        return r.of_group(1) & (P[:, 1] > 0.0) | ~r.of_group(1)

    assert cov.coverage_error(region, half(region), region.of_group(1)) > 0.0075
    dense = cov.densified(cell, ScanSpec(faces="all_visible"), CellScene(cell), region, half(region),
                          np.random.default_rng(4))
    assert dense is not None and dense.group_names == region.group_names
    hit = half(dense)
    for g in range(len(dense.groups)):
        assert cov.coverage_error(dense, hit, dense.of_group(g)) <= cov.TARGET_SE
    assert float(hit[dense.of_group(1)].mean()) == pytest.approx(0.5, abs=0.015)
    assert dense.area_m2 == pytest.approx(region.area_m2, rel=0.01)
    assert cov.densified(cell, ScanSpec(faces="all_visible"), CellScene(cell), dense, half(dense),
                         np.random.default_rng(5)) is None
