"""The cycle-time lower bound holds for every candidate of a planned route, per measured section too."""
import numpy as np
import pytest

from scancell.service.planning.cycle import lower_bound, segment_bounds_s
from tests.helpers import small_joint_result


def test_the_bound_holds_for_every_candidate_of_the_paper_route(cell):
    res = small_joint_result(cell)
    b = lower_bound(res)
    assert b.passes_s == 0.0 and b.per_pass_s == ()
    assert 0.0 < b.total_s <= min(c.time_s for c in res.candidates)
    for c in res.candidates:                  # segment by segment, not only in total
        assert np.all(np.asarray(c.durations_s) >= segment_bounds_s(res.via_points, res.limits.velocity_rad_s) - 1e-9)


@pytest.fixture(scope="module")
def strip(cell):
    from scancell.service.planning.plan import plan

    task = {"task_id": "cycle-strip", "waypoints": {"scan": {"region": {"bounds_m": [[0.1, -0.1], [0.2, 0.1]]},
                                                                "coverage": 0.5}},
            "end": "start", "optimizer": {"population": 8, "generations": 3}}
    return plan(task, cell)


def test_the_bound_holds_for_a_scan_route_pass_by_pass(strip):
    res = strip
    b = lower_bound(res)
    assert len(b.per_pass_s) == len(res.scan.passes) > 0 and b.transitions_s > 0
    v_top = res.scan.max_tcp_speed_m_s
    for c in res.candidates:
        assert c.time_s >= b.total_s - 1e-9
        knots = np.concatenate([[0.0], np.cumsum(c.durations_s)])
        for p, bound in zip(res.scan.passes, b.per_pass_s):
            a, e = p.via_window
            assert knots[e] - knots[a] >= bound - 1e-9
            assert bound >= p.length_m / v_top - 1e-12
    path = np.asarray(res.scan.passes[0].path_m)
    assert abs(np.linalg.norm(np.diff(path, axis=0), axis=1).sum() - res.scan.passes[0].length_m) < 0.01


def test_a_result_without_limits_is_refused(cell):
    import dataclasses

    with pytest.raises(ValueError, match="no limits"):
        lower_bound(dataclasses.replace(small_joint_result(cell), limits=None))
