"""The job journal: what a restarted service knows of the jobs it lost, and the restart
policy (pure), plus the file round trip."""
import json

import pytest

from protocol.errors import ConfigError
from tuner.service.journal import JobJournal, JournalEntry, SetRef, restart_action

PREV = SetRef(3, 0xAAAA5555, (1.0, 2.0, 3.0))


def entry(prev=PREV, **kw):
    return JournalEntry("udp-5", "j1", "e0", 100.0, {"method": "lpp-pzc"}, prev, **kw)


@pytest.mark.parametrize("prev, active, verified, kind", [
    (PREV, (0xAAAA5555, 3), False, "none"),          # the job had not switched
    (PREV, (0x12345678, 4), True, "none"),           # it had verified the new set
    (PREV, (0x12345678, 4), False, "rollback"),      # unverified with a previous set
    (SetRef(0, 0), (0x12345678, 1), False, "disable"),   # no set before
    (None, (0x12345678, 1), False, "disable"),       # the previous set was not read
])
def test_restart_policy(prev, active, verified, kind):
    act = restart_action(entry(prev, verified=verified), *active)
    assert act.kind == kind
    if kind == "rollback":
        assert act.previous == PREV and "committed back" in act.message


def test_journal_survives_a_restart_and_reports_the_open_job(tmp_path):
    path = tmp_path / "jobs.json"
    j = JobJournal(path)
    j.begin(entry())
    j.step("udp-5", "j1", "write")
    j.begin(JournalEntry("udp-6", "j2", "e0", 101.0, {}, None))
    j.end("udp-6", "j2", "accepted", "verified", 120.0, SetRef(7, 0xBEEF))
    body = json.loads(path.read_text())
    assert body["schema"] == "servotwin.job-journal/1"
    again = JobJournal(path)                         # the service restarted
    (lost,) = again.interrupted()
    assert (lost.drive, lost.job, lost.step, lost.previous) == ("udp-5", "j1", "write", PREV)
    assert again.verified("udp-6") == SetRef(7, 0xBEEF)
    again.end("udp-5", "j1", "interrupted", "the service stopped", 130.0,
              policy_pending=True)
    assert [e.job for e in again.pending("udp-5")] == ["j1"]
    again.policy_applied("udp-5", "j1", "set 3 committed back")
    assert again.pending("udp-5") == [] and JobJournal(path).interrupted() == []


def test_journal_keeps_the_last_jobs_only(tmp_path):
    j = JobJournal(tmp_path / "j.json", keep=3)
    for k in range(10):
        j.begin(JournalEntry("udp-5", f"j{k}", "e0", float(k), {}, None))
        j.end("udp-5", f"j{k}", "failed", "x", float(k) + 0.5)
    kept = JobJournal(tmp_path / "j.json")
    assert [kept.get("udp-5", f"j{k}") is not None for k in range(10)] == [False] * 7 + [True] * 3


def test_a_bad_journal_file_is_named(tmp_path):
    p = tmp_path / "j.json"
    p.write_text("{not json")
    with pytest.raises(ConfigError, match="cannot be read"):
        JobJournal(p)
    p.write_text('{"schema": "other/1"}')
    with pytest.raises(ConfigError, match="servotwin.job-journal/1"):
        JobJournal(p)
