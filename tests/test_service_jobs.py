"""Job bookkeeping of the service (pure): the job's fraction from the workflow's
detailed progress."""
from tuner.service.backend import detail_message
from tuner.service.jobs import STEPS, JobProgress, fraction


def test_fraction_of_a_job_moves_within_a_step_and_never_back():
    p = JobProgress()
    lo, hi = fraction("verify", False), fraction("verify", True)
    assert p.update("verify", None) == lo
    inside = [p.update("verify", w) for w in (0.1, 0.5, 1.0)]
    assert lo < inside[0] < inside[1] < inside[2] == hi
    # a second wait of the same step starts at 0 again: the job's fraction holds
    assert p.update("verify", 0.2) == hi
    assert p.update("accept", None) == fraction("accept", False) >= hi
    assert p.update("accept", None, done=True) == fraction("accept", True)
    assert p.update("no-such-step", 0.5) is None


def test_every_step_of_the_workflow_has_a_share():
    from tuner.master import commission

    src = open(commission.__file__).read()
    names = {n for n, _ in STEPS}
    import re

    used = set(re.findall(r'self\.step\("(\w+)"', src))
    assert used and used <= names, used - names


def test_detail_message_names_the_wait_and_its_times():
    m = detail_message("verify step", {"done": 40, "total": 200, "sim_s": 0.04,
                                       "wall_s": 1.25})
    assert m == "verify step: 40/200 cycles, 0.040 s simulated, 1.2 s wall in the step"
    assert detail_message("upload", {"sim_s": 0.0, "wall_s": 0.5}).startswith("upload: 0.000")
