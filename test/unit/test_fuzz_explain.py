"""campaign/fuzz.py: what the campaign did in a runaway iteration keeps the actions that change something."""
from fts_control.campaign import fuzz


def test_asking_calls_are_left_off_first_and_every_action_that_acts_is_kept():
    f = object.__new__(fuzz.Fuzzer)
    asks = [(1.0 + i * 1e-3, "call /c/controller/describe_parameters: Req()") for i in range(300)]
    acts = [(2.0, "call /c/controller/change_state: ChangeState_Request(transition=Transition(id=4))"),
            (2.5, "took effect /c/controller/change_state: deactivate"), (3.0, "kill -9 controller (scheduled)"),
            (3.1, "msg tool_path: String(data='{}')"), (3.2, "msg encoder: JointState()")]
    f.timeline = sorted(asks + acts)
    did = f.explain(0.0, 10.0)
    assert [a.split(" s ", 1)[1] for a in did["actions"]] == [w for _, w in acts[:4]]
    assert did["actions_left_off"] == 300 and did["messages"] == {"tool_path": 1, "encoder": 1}
