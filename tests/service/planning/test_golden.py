"""Golden plans: the paper task and a small scan task planned as they were when the golden files were
written (tests/data/make_golden_results.py), within tolerances: exactly on the platform they were
written on, by the front's quality on another (see RTOL_HYPERVOLUME). A refactoring must leave them
as they are; a change that is meant to change the plans regenerates them and says so."""
import json
from pathlib import Path

import numpy as np
import pytest

from scancell.service.planning.plan import plan
from tests.helpers import SMALL, example

GOLDEN = Path(__file__).resolve().parents[2] / "data" / "golden"
CASES = {
    "paper": example("paper_joints.json", task_id="golden-paper", optimizer=SMALL, selection={"mode": "operator"}),
    "door_strip": {"task_id": "golden-strip", "end": "start", "optimizer": {"population": 10, "generations": 5, "seed": 3},
                   "selection": {"mode": "operator"},
                   "waypoints": {"scan": {"region": {"bounds_m": [[0.1, -0.1], [0.2, 0.1]]}, "coverage": 0.5}}},
}
# the numbers are deterministic for a given build on a given CPU: relative 1e-6 on objectives, 1e-7 rad
# on paths. On another CPU (numpy's and numba's kernels pick other vector instructions, so sums round
# differently in the last bits) NSGA-II amplifies those bits into another front of the same quality:
# seen on an AMD EPYC for goldens written on another machine, the paper's front differed by up to 54 %
# member by member, its hypervolume by 3.2 % and its extremes by 0.5 %. There the test holds the
# front's quality (hypervolume in the golden's normalisation, extremes) and pins the rest exactly.
RTOL_OBJECTIVES, ATOL_RAD = 1e-6, 1e-7
RTOL_HYPERVOLUME, RTOL_EXTREMES = 0.06, 0.01


def platform() -> str:
    """What the bits of a plan depend on beyond the code: the CPU and the numeric libraries' versions."""
    import platform as pf

    import numba

    info = Path("/proc/cpuinfo")
    lines = info.read_text().splitlines() if info.exists() else []
    cpu = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")), "")
    return f"{pf.machine()} {cpu or pf.processor()}; numpy {np.__version__}; numba {numba.__version__}"


def figures(result) -> dict:
    """What a golden plan pins: the via-points, every candidate's objectives and durations, the
    recommendation and the verification's verdict."""
    return {"platform": platform(), "task_id": result.task_id, "via_points": np.asarray(result.via_points).tolist(),
            "objectives": np.asarray(result.F).tolist(),
            "durations_s": [list(map(float, c.durations_s)) for c in result.candidates],
            "recommended": int(result.recommended),
            "verified": bool(result.verification is not None and result.verification.ok)}


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_plan_is_the_golden_one(cell, name):
    want = json.loads((GOLDEN / f"{name}.json").read_text())
    got = figures(plan(CASES[name], cell))
    assert got["task_id"] == want["task_id"] and got["verified"] and want["verified"]
    np.testing.assert_allclose(got["via_points"], want["via_points"], rtol=0, atol=ATOL_RAD)
    assert len(got["objectives"]) == len(want["objectives"])
    if want.get("platform") == got["platform"]:
        np.testing.assert_allclose(got["objectives"], want["objectives"], rtol=RTOL_OBJECTIVES)
        for a, b in zip(got["durations_s"], want["durations_s"]):
            np.testing.assert_allclose(a, b, rtol=RTOL_OBJECTIVES)
        assert got["recommended"] == want["recommended"]
        return
    from pymoo.indicators.hv import HV

    W, G = np.asarray(want["objectives"]), np.asarray(got["objectives"])
    lo, hi = W.min(axis=0), W.max(axis=0)
    hv = HV(ref_point=np.full(W.shape[1], 1.1))
    assert hv((G - lo) / (hi - lo)) >= (1.0 - RTOL_HYPERVOLUME) * hv((W - lo) / (hi - lo))
    np.testing.assert_allclose(G.min(axis=0), lo, rtol=RTOL_EXTREMES)
    assert 0 <= got["recommended"] < len(G)
