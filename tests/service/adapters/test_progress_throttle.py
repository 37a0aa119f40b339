"""The progress throttle alone, on a clock the test drives: generations at most once per period,
the first and the last always, every other stage always."""
from scancell.schemas.messages import Stage
from scancell.service.adapters.progress_throttle import ProgressThrottle


def test_generations_are_thinned_to_the_period_but_first_last_and_other_stages_pass():
    t = [0.0]
    th = ProgressThrottle(0.2, clock=lambda: t[0])
    admitted = []
    for g in range(1, 51):                                  # 50 generations, 0.01 s apart
        t[0] += 0.01
        if th.admit(Stage.OPTIMISE, {"generation": g, "generations": 50}):
            admitted.append(g)
    assert admitted[0] == 1 and admitted[-1] == 50
    assert all(b - a >= 20 for a, b in zip(admitted[:-2], admitted[1:-1]))     # one per 0.2 s
    assert len(admitted) == 4                               # 1, 21, 41 and the last
    assert th.admit(Stage.VERIFY, {}) and th.admit(Stage.VERIFY, {})          # not a generation: always
    assert th.admit(Stage.OPTIMISE, {"best": [1.0]})                         # no generation number: always
