"""The shipped secure configuration through a real router: who can open a session, what each role
can do, and what valid credentials without the right signing key achieve (nothing, and flagged)."""
import copy
import json
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
import yaml
import zenoh

from scancell.cell import model as cell_model
from scancell.cell.config import DEFAULT_CELL, read_yaml
from scancell.cell.motion.trajectory import Trajectory
from scancell.scanner_sim.robot import RobotSimulator
from scancell.schemas.keys import CellKeys
from scancell.schemas.messages import FrontCandidate, ParetoFront
from scancell.schemas.signing import SigningKey, TrustStore
from scancell.schemas.transport.client import PlannerClient
from scancell.schemas.transport.session import wait_alive
from scancell.service import audit, security
from scancell.service.adapters.zenoh_service import PlannerService
from scancell.service.recorder import Recorder
from tests.conftest import PAPER_VIA_POINTS
from tests.helpers import eventually, free_port, paper_task

K = CellKeys("cell1")
OTHERS = {role: [r for r in security.ROLES if r != role] for role in security.ROLES}


class SecureCell:
    def __init__(self, root, operators=("alice",)):
        self.ep = f"tcp/127.0.0.1:{free_port()}"
        doc = read_yaml(DEFAULT_CELL)
        doc2 = {**copy.deepcopy(doc), "cell_id": "cell2"}
        self.b = security.init(root / "bundle", [(doc, DEFAULT_CELL.parent), (doc2, DEFAULT_CELL.parent)],
                               [self.ep], [self.ep], list(operators))
        self.router = zenoh.open(zenoh.Config.from_file(str(self.b.router)))
        self.cell = cell_model.load(self.b.cell_file("cell1"))
        self.trust = TrustStore.of(self.cell.config.trust)
        self.sessions: list = []
        self.planner = PlannerService(self.cell, self.session("planner"),
                                      signer=SigningKey.load(self.b.planner_key("cell1")))
        self.robot = RobotSimulator(self.cell, self.session("robot"), speed=40.0, q0=PAPER_VIA_POINTS[0])
        self.recorder = Recorder(self.cell, self.session("recorder"), root / "rec", chunk_s=0.2)
        self.controller = PlannerClient(self.session("controller"), "cell1", trust=self.trust,
                                        signer=SigningKey.load(self.b.controller_key("cell1")))
        self.operator = PlannerClient(self.session("operator"), "cell1", trust=self.trust,
                                      signer=SigningKey.load(self.b.operator_key("cell1", "alice")))
        self.status: list = []
        self.operator.session.declare_subscriber(K.robot_status,
                                                 lambda s: self.status.append(json.loads(s.payload.to_bytes())))
        wait_alive(self.controller.session, "cell1", {"planner", "robot", "recorder"}, 60)

    def session(self, role: str, cell_id: str = "cell1") -> zenoh.Session:
        s = zenoh.open(zenoh.Config.from_file(str(self.b.config(cell_id, role))))
        self.sessions.append(s)
        return s

    def close(self):
        self.planner.close(1.0)
        self.robot.close()
        self.recorder.close()
        for s in self.sessions:
            s.close()
        self.router.close()


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    c = SecureCell(tmp_path_factory.mktemp("secure"))
    yield c
    c.close()


def _client_conf(ep: str, user: str | None, password: str | None) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return conf


def test_sessions_without_valid_credentials_are_refused(secure):
    users = dict(line.split(":", 1) for line in (secure.b.root / "users.txt").read_text().split())
    for user, password in ((None, None), ("cell1.planner", "wrong"), ("nobody", "x"),
                           ("cell1.planner", users["cell1.robot"])):
        with pytest.raises(zenoh.ZError):
            zenoh.open(_client_conf(secure.ep, user, password))
    zenoh.open(_client_conf(secure.ep, "cell1.robot", users["cell1.robot"])).close()   # the control


def test_the_bundle_is_private_and_the_acl_is_an_allow_list(secure):
    for path in [secure.b.root / "users.txt", secure.b.router, secure.b.config("cell1", "planner"),
                 secure.b.planner_key("cell1"), secure.b.controller_key("cell1"), secure.b.operator_key("cell1", "alice")]:
        assert path.stat().st_mode & 0o077 == 0, path
    acl = json.loads(secure.b.router.read_text().split("\n", 1)[1])["access_control"]
    assert acl["default_permission"] == "deny" and {r["permission"] for r in acl["rules"]} == {"allow"}
    # every key in a cell's root, but the ROS 2 mirror's, which are its role's alone
    from scancell.service.ros2 import KEYS

    mirror = {k.format(cell=c) for k in KEYS.values() for c in ("cell1", "cell2")}
    for r in acl["rules"]:
        for k in r["key_exprs"]:
            assert k.startswith(("scancell/cell1/", "scancell/cell2/")) or (k in mirror and ".ros2/" in r["id"]), r


def test_wrong_roles_cannot_plan_select_move_stop_or_impersonate(secure):
    task = json.dumps(paper_task("acl-probe")).encode()
    plans0, selected0 = secure.planner.counts["plan_requests"], secure.planner.counts["selected"]
    askers = {r: PlannerClient(secure.session(r), "cell1") for r in security.ROLES}
    with ThreadPoolExecutor(len(askers) * 2) as pool:
        plans = {r: pool.submit(askers[r].plan, task, 1.5) for r in OTHERS["controller"]}
        sels = {r: pool.submit(askers[r].select, "acl-probe", 0, None, None, 1.5) for r in OTHERS["operator"]}
        for r, f in {**plans, **sels}.items():
            ok, doc = f.result()
            assert not ok and doc["code"] == "TIMEOUT", (r, doc)
    assert secure.planner.counts["plan_requests"] == plans0 and secure.planner.counts["selected"] == selected0

    counts0 = dict(secure.robot.counts)
    traj = Trajectory.through(PAPER_VIA_POINTS[:2], [2.0]).to_message("acl-traj", "acl", secure.cell.joint_names, 0.05)
    for r in OTHERS["planner"]:
        askers[r].session.put(K.trajectory, traj.to_wire(), congestion_control=zenoh.CongestionControl.BLOCK)
    for r in ("planner", "robot", "scanner", "assembler", "recorder"):
        askers[r].session.put(K.robot_stop, b"{}")
    # the controls, sent after the probes through the same router: the planner's account reaches the robot
    # (and is refused: it is unsigned); the operator can stop. Once they have landed, a probe that got
    # through would have landed too: exactly one refusal and one stop, nothing accepted.
    askers["planner"].session.put(K.trajectory, traj.to_wire(), congestion_control=zenoh.CongestionControl.BLOCK)
    askers["operator"].session.put(K.robot_stop, b"{}")
    eventually(lambda: secure.robot.counts["refused"] >= counts0["refused"] + 1, 60, "the control's refusal")
    eventually(lambda: secure.robot.counts["stops"] >= counts0["stops"] + 1, 60, "the operator's stop")
    assert secure.robot.counts["refused"] == counts0["refused"] + 1
    assert secure.robot.counts["stops"] == counts0["stops"] + 1
    assert secure.robot.counts["accepted"] == counts0["accepted"]


def test_only_the_planner_account_of_a_cell_declares_its_planner_token(secure):
    watcher = secure.session("controller", "cell2")
    key = CellKeys("cell2").alive("planner")
    tokens = [secure.session(r, "cell2").liveliness().declare_token(key) for r in OTHERS["planner"]]
    tokens.append(secure.session("planner", "cell1").liveliness().declare_token(key))   # another cell's planner
    time.sleep(0.5)
    assert not [r for r in watcher.liveliness().get(key, timeout=2) if r.ok is not None]
    tokens.append(secure.session("planner", "cell2").liveliness().declare_token(key))   # the control
    assert eventually(lambda: [r for r in watcher.liveliness().get(key, timeout=2) if r.ok is not None], 60,
                      "the cell2 planner's token")


@pytest.mark.slow
def test_the_legitimate_flow_works_and_forgeries_are_refused_and_flagged(secure, tmp_path):
    ok, result = secure.controller.plan(json.dumps(paper_task("sec-1")).encode(), 120)
    assert ok, result
    assert result["signature"]["key_id"] == "planner"

    # forged selections: unsigned, signed by an unlisted key, or naming another operator
    bare = PlannerClient(secure.operator.session, "cell1", trust=secure.trust)
    mallory = PlannerClient(secure.operator.session, "cell1", signer=SigningKey.generate("operator:mallory"))
    alice_as_bob = secure.operator
    for client, operator in ((bare, "alice"), (mallory, "mallory"), (alice_as_bob, "bob")):
        ok, doc = client.select("sec-1", 0, None, operator, 10)
        assert not ok and doc["code"] == "UNAUTHORIZED", doc

    ok, ack = secure.operator.select("sec-1", 1, None, None, 30)
    assert ok and ack["operator"] == "alice" and ack["robot_alive"] is True and ack["signature"]["key_id"] == "planner"
    tid = ack["trajectory_id"]
    eventually(lambda: [s for s in secure.status if s.get("trajectory_id") == tid and s["state"] == "done"], 60,
               "the selected trajectory done")

    # a session holding the planner's credentials but not its key
    thief = secure.session("planner")
    counts0 = dict(secure.robot.counts)
    forged = Trajectory.through(PAPER_VIA_POINTS[-2:], [3.0]).to_message(
        "forged-traj", "sec-1", secure.cell.joint_names, 0.05)
    thief.put(K.trajectory, forged.to_wire(signer=SigningKey.generate("planner")),
              congestion_control=zenoh.CongestionControl.BLOCK)
    eventually(lambda: secure.robot.counts["refused"] == counts0["refused"] + 1, 60, "the forged trajectory refused")
    fault = eventually(lambda: [s for s in secure.status if s["state"] == "fault" and s.get("reason") and
                                s["reason"].get("claimed_trajectory_id") == "forged-traj"], 60, "its fault")[-1]
    assert fault["reason"]["check"] == "signature" and fault["reason"]["verdict"] == "forged"
    assert "trajectory_id" not in fault and secure.robot.counts["accepted"] == counts0["accepted"]
    # the genuine trajectory sent again (a replay, taken from the recording) does not run twice
    genuine = eventually(lambda: [d for t, _, d in _recorded(secure) if t == K.trajectory and tid.encode() in d], 60,
                         "the genuine trajectory in the recording")[-1]
    thief.put(K.trajectory, genuine, congestion_control=zenoh.CongestionControl.BLOCK)
    eventually(lambda: [s for s in secure.status if s.get("reason") and s["reason"].get("check") == "replay" and
                        s["reason"].get("claimed_trajectory_id") == tid], 60, "the replay refused")
    assert secure.robot.counts["accepted"] == counts0["accepted"]
    front = ParetoFront("sec-1", time.time_ns(), ("time_s", "jerk_deg_s3", "energy_j"), 0,
                        (FrontCandidate(0, 1.0, 1.0, 1.0, 0.02),))
    thief.put(K.pareto("sec-1"), front.to_wire(signer=SigningKey.generate("planner")))
    q = thief.declare_queryable(K.pareto_all, lambda query: (query.reply(K.pareto("sec-1"), front.to_wire()),
                                                             query.drop()))
    answered = []

    def forged_reply_refused():
        answered.append(secure.operator.pareto("sec-1", 3))   # until the thief's queryable has answered too
        return any(r["verdict"] == "unsigned" for r in secure.operator.refused)

    eventually(forged_reply_refused, 60, "the thief's unsigned front refused")
    q.undeclare()
    fronts = answered[-1]
    assert [f["task_id"] for f in fronts] == ["sec-1"] and fronts[0]["signature"]["key_id"] == "planner"

    # the audit of the recording
    eventually(lambda: sum(1 for t, _, _ in _recorded(secure) if t.endswith("pareto/sec-1")) >= 2, 60,
               "the forged front in the recording")
    text, chain = audit.report(_last_mcap(secure), "sec-1")
    assert chain["selection"]["selected_by"] == {"operator": "alice", "proof": "operator signature valid"}
    assert chain["robot"]["final_state"] == "done" and chain["trajectory"]["equals_selected_candidate"]
    flagged = {(f["topic"].rsplit("/", 2)[-2:][0] if "pareto" in f["topic"] else f["topic"].rsplit("/", 1)[-1],
                f["verdict"]) for f in chain["authenticity"]["flagged"]}
    assert ("pareto", "forged") in flagged and ("trajectory", "forged") in flagged
    assert not chain["authenticity"]["ok"] and "FORGED" in text
    refused = chain["refused_selections"]
    assert [r["code"] for r in refused] == ["UNAUTHORIZED"] * 3
    assert {r["claimed_operator"] for r in refused} == {"alice", "mallory", "bob"}
    assert "REFUSED selection by mallory (key operator:mallory, signature unknown_key)" in text
    assert chain["request"]["signed_by"]["verdict"] == "valid" and "signed by the cell controller" in text
    # one clock: every joint state is stamped on the wall clock and logged at its stamp
    states = [(t, json.loads(d)) for topic, t, d in _recorded(secure) if topic == K.joint_states]
    assert states and all(t == js["stamp_ns"] for t, js in states)
    assert abs(states[-1][0] - time.time_ns()) < 30e9


def _recorded(secure):
    """What the recorder has flushed so far (it closes a chunk every 0.2 s)."""
    return audit.read(_last_mcap(secure)).messages


def _last_mcap(secure):
    return sorted(secure.recorder.mcap.files)[-1]


def test_the_roles_file_is_the_allow_list_and_is_checked(tmp_path):
    table = security.grants()
    acl = security.acl(["cellx"])
    rule = next(r for r in acl["rules"] if r["id"] == "cellx.robot/publish/ingress")
    assert rule["key_exprs"] == [f"scancell/cellx/{k}" for k in table["robot"]["publish"]]
    assert rule["messages"] == ["put", "delete"] and rule["permission"] == "allow"
    bad = tmp_path / "roles.yaml"
    bad.write_text(yaml.safe_dump({**table, "robot": {"teleport": ["**"]}}))
    with pytest.raises(ValueError, match="unknown operations"):
        security.grants(bad)
    bad.write_text(yaml.safe_dump({k: v for k, v in table.items() if k != "recorder"}))
    with pytest.raises(ValueError, match="roles must be exactly"):
        security.grants(bad)


def test_an_unsigned_error_reply_does_not_win_over_the_planner_s_signed_answer(secure):
    """Someone holding the planner's account (not its key) answers every plan request at once with an
    unsigned BUSY: the controller skips it, waits, and gets the planner's signed result; a signed error
    of the planner still comes through (and reads without its signature)."""
    from scancell.schemas.messages import ErrorReply

    thief = secure.session("planner")
    busy = ErrorReply("sec-err", "BUSY", "all planning slots are taken; retry shortly", {"capacity": 2}).to_wire()
    answered = []

    def on_query(query):
        answered.append(1)
        query.reply_err(busy)
        query.drop()

    q = thief.declare_queryable(K.plan, on_query)
    try:
        # until the router routes plan queries to the thief too (an empty task: the planner refuses it)
        eventually(lambda: (list(secure.controller.session.get(K.plan, payload=b"{}", timeout=10)), answered)[1],
                   60, "the thief's queryable reachable")
        answered.clear()
        ok, result = secure.controller.plan(json.dumps(paper_task("sec-err")).encode(), 180)
        assert answered, "the thief's queryable never answered: the test proves nothing"
        assert ok and result["task_id"] == "sec-err" and result["signature"]["key_id"] == "planner", result
        assert any(r["key"].endswith("planner/plan") for r in secure.controller.refused)
        ok, err = secure.controller.plan(json.dumps({"task_id": "sec-bad", "waypoints": {}}).encode(), 60)
        assert not ok and err["code"] == "INVALID_REQUEST" and "signature" not in err, err
    finally:
        q.undeclare()


def test_the_ros2_role_mirrors_the_secure_cell_and_can_do_nothing_else(secure):
    """`scancell ros2` with the ros2 account: the arm's joint states reach it, its ROS 2 CDR reaches a bridge
    with the same account, and it can neither move the arm nor read the planner's answers."""
    from scancell.service import ros2

    mirror_s, bridge = secure.session("ros2"), secure.session("ros2")
    got = []
    sub = bridge.declare_subscriber("cell1/joint_states", lambda s: got.append(s.payload.to_bytes()))
    mirror = ros2.Mirror("cell1", mirror_s)
    try:
        eventually(lambda: len(got) >= 3, 60, "ROS 2 joint states through the secure router")
        msg = ros2.from_cdr(got[-1], ros2.JOINT_STATE)
        assert list(msg.name) == list(secure.cell.joint_names)
        # nothing but its own keys: a trajectory put is dropped, a plan query goes unanswered
        n = len(secure.robot.counts) and secure.robot.counts["refused"] + secure.robot.counts["accepted"]
        mirror_s.put(K.trajectory, b"{}")
        assert not list(mirror_s.get(K.plan, payload=b"{}", timeout=2.0))
        assert secure.robot.counts["refused"] + secure.robot.counts["accepted"] == n
    finally:
        mirror.close()
        sub.undeclare()
