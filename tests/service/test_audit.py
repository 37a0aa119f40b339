"""The audit against a committed recording (tests/data/golden.mcap, written by make_golden_mcap.py):
the chain of its task with its figures, and what a damaged copy of it is reported as."""
import json
from pathlib import Path

import numpy as np
import pytest

from scancell.schemas.messages import JointState, PlanRequest, SelectionAck
from scancell.schemas.results import PlanResult
from scancell.service import audit

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden.mcap"


def test_the_golden_recording_reads_back_as_its_task_s_chain():
    text, chain = audit.report(GOLDEN, "golden")
    assert chain["integrity"].startswith("OK") and chain["messages"] == 49 and not chain["malformed"]
    assert chain["request"]["operator"] == "ann" and chain["request"]["kind"] == "joints"
    assert chain["front"]["candidates"] == 6 and chain["front"]["recommended"] == 1
    assert chain["front"]["recommended_objectives"] == pytest.approx([20.4424, 38.5, 41.4], abs=0.05)
    assert chain["selection"] == {"operator": "ann", "candidate": 1, "trajectory_id": "golden-traj",
                                  "stamp_ns": chain["selection"]["stamp_ns"], "robot_alive": None,
                                  "selected_by": {"operator": "ann", "proof": "open cell: not verified"}}
    assert chain["authenticity"] == {"trust": "open cell (no keys): nothing verified", "ok": True,
                                     "verdicts": {"unsigned": 4}, "flagged": []}
    assert chain["trajectory"]["equals_selected_candidate"] and chain["trajectory"]["duration_s"] == pytest.approx(
        20.4424, abs=1e-3)
    assert chain["execution"]["joint_states"] == 40 and chain["execution"]["executed_equals_selected"]
    assert chain["robot"] == {"final_state": "done", "complete": True, "faults": []}
    assert len(chain["selections"]) == 1 and "INCOMPLETE" not in text and "WARNING" not in text
    assert "equals the selected candidate: yes" in text


def test_the_recorded_messages_are_the_typed_contract():
    rec = audit.read(GOLDEN)
    (_, result), = rec.of(PlanResult)
    assert result.task_id == "golden" and len(result.candidates) == 6 and result.limits.name == "paper"
    assert result.verification.ok and result.verification.candidate == 1
    (_, ack), = rec.of(SelectionAck)
    assert ack.candidate == 1
    (_, req), = rec.of(PlanRequest)
    assert req.task["task_id"] == "golden"
    assert len(rec.of(JointState)) == 40
    assert {a[0] for a in rec.attachments} == {"cell.yaml", "robot.urdf", "workpiece_plate.ply"}


def test_a_truncated_copy_is_reported_truncated_with_what_it_recovered(tmp_path):
    data = GOLDEN.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rec = audit.read(cut)
    assert audit.integrity(rec).startswith("TRUNCATED") and 0 < len(rec.messages) < 49


def test_a_modified_copy_is_reported_corrupt(tmp_path):
    data = bytearray(GOLDEN.read_bytes())
    rec = audit.read(GOLDEN)
    # flip a byte inside the last chunk's compressed records (the summary and footer stay intact)
    i = len(data) // 2
    data[i] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    got = audit.read(bad)
    assert audit.integrity(got).startswith("CORRUPT"), audit.integrity(got)
    assert len(got.messages) < len(rec.messages)


def test_a_run_without_done_and_a_second_selection_are_reported(tmp_path):
    """A copy of the golden chain cut before the robot's 'done', with a forged second selection: the
    audit says the run is incomplete and shows both selectors."""
    from scancell.cell import model
    from scancell.schemas.keys import CellKeys
    from scancell.service.recorder import McapLog

    k = CellKeys("cell1")
    rec = audit.read(GOLDEN)
    log = McapLog(tmp_path, model.load())
    for topic, t, data in rec.messages:
        if topic == k.robot_status and b'"done"' in data:
            continue
        log.write(topic, k.relative(topic), data, t)
    forged = SelectionAck("golden", 0, "golden-forged", "mallory\n", 1)
    log.write(k.selection("golden"), k.relative(k.selection("golden")), forged.to_wire(), rec.messages[-1][1] + 1)
    log.close()
    text, chain = audit.report(log.path, "golden")
    assert chain["robot"]["complete"] is False and "INCOMPLETE" in text
    assert len(chain["selections"]) == 2 and "WARNING: 2 selections" in text and "mallory\\n" in text and "mallory\n" not in text


def test_the_log_time_is_the_message_s_own_stamp_unless_its_clock_is_far_off():
    from scancell.service.recorder import log_stamp

    now = 1_800_000_000_000_000_000
    assert log_stamp(b'{"stamp_ns": 1800000000500000000, "x": 1}', now) == now + 500_000_000
    assert log_stamp(b'{"timestamp": {"sec": 1800000001, "nsec": 5}, "frame_id": "world"}', now) == now + 10**9 + 5
    assert log_stamp(b'{"stamp_ns": 5}', now) == now                   # an epoch-zero clock
    assert log_stamp(b'{"task_id": "t"}', now) == now                  # no stamp: when it arrived


def test_the_audit_states_the_recorded_verdict_and_escapes_what_it_quotes(tmp_path):
    """A recording whose scan quality carries an inspection: the audit gives the verdict and its
    defects, says what was not inspected is not passed, and a hostile recorded text cannot forge a line."""
    from scancell.cell import model
    from scancell.scanner_sim.assembler import foxglove_cloud
    from scancell.schemas.keys import CellKeys
    from scancell.service.recorder import McapLog

    k = CellKeys("cell1")
    rec = audit.read(GOLDEN)
    log = McapLog(tmp_path, model.load())
    inspection = {"verdict": "fail", "inspected": 0.776, "findings": ["forged\nline"],
                  "defects": [{"kind": "dent", "peak_deviation_m": -4.3e-4, "face_group": "top\nOK"}],
                  "holes": [{"name": "hole_1", "status": "ok"}, {"name": "hole_2\nOK", "status": "missing"}]}
    for topic, t, data in rec.messages:
        log.write(topic, k.relative(topic), data, t)
    traj = next(json.loads(d) for topic, _, d in rec.messages if topic == k.trajectory)
    q = {"coverage": 0.8, "coverage_radius_m": 0.002, "accuracy_rms_m": 5e-5, "accuracy_p95_m": 9e-5,
         "cloud_points": 3, "inspection": inspection}
    stamp = rec.messages[-1][1] + 1
    cloud = foxglove_cloud(np.zeros((3, 3)), stamp, "golden", traj["trajectory_id"], q)   # as the assembler sends it
    log.write(k.cloud("golden"), k.relative(k.cloud("golden")), cloud.to_wire(), stamp)
    log.close()
    text, _ = audit.report(log.path, "golden")
    line = next(x for x in text.splitlines() if "inspection:" in x)
    assert "FAIL, 1 defect(s): dent 0.43 mm on top\\nOK; hole_2\\nOK missing; 77.6% of the region inspected" in line
    assert "hole_1" not in line                                       # a good hole is not news
    assert "not passed" in line and "forged\\nline" in line and "forged\nline" not in text
