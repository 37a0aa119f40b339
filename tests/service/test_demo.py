"""The demo report's inspection section, from a quality report laid out as the assembler writes it
(the figures of a bolted housing with a hole missing and one shifted)."""
import numpy as np

from scancell.service.demo import _inspection_section


def test_the_report_tables_every_hole_with_its_status_and_what_was_measured():
    insp = {"verdict": "fail", "inspected": 0.93, "findings": [],
            "registration": {"fitness": 1.0, "rmse_m": 6e-5, "offset_m": 0.002, "rotation_deg": 0.4},
            "groups": [{"name": "flange", "verdict": "fail", "tolerance_m": 2e-4, "points": 9000, "mean_m": 1e-6,
                        "std_m": 4e-5, "min_m": -2e-4, "max_m": 2e-4, "out_of_tolerance": 0.0, "inspected": 0.95}],
            "defects": [],
            "holes": [{"name": "hole_1", "face_group": "flange", "status": "missing", "center_W": [0.3, -0.3, 0.015],
                       "diameter_m": 0.011},
                      {"name": "hole_2", "face_group": "flange", "status": "shifted", "center_W": [0.5, -0.3, 0.015],
                       "diameter_m": 0.011, "measured_center_W": [0.5015, -0.301, 0.015],
                       "measured_diameter_m": 0.01169, "position_error_m": float(np.hypot(1.5e-3, 1e-3))}]}
    text = "\n".join(_inspection_section(insp))
    assert "**Verdict: fail**" in text
    assert "| hole_1 | flange | missing | — | 11.0 / — mm |" in text
    assert "| hole_2 | flange | shifted | 1.80 mm | 11.0 / 11.7 mm |" in text
    assert "| hole |" not in "\n".join(_inspection_section({**insp, "holes": []}))
