import pytest
from hypothesis import given, strategies as st

from protocol.errors import ConfigError
from protocol.keys import Topic, any_drive, drive_id, job_key, key, parse_drive_id, split_key

buses = st.from_regex(r"[a-z][a-z0-9_]{0,10}", fullmatch=True)


@given(bus=buses, node=st.integers(1, 127), topic=st.sampled_from(
    [t for t in Topic if t is not Topic.JOBS]))
def test_round_trip(bus, node, topic):
    d = drive_id(bus, node)
    assert parse_drive_id(d) == (bus, node)
    assert split_key(key(d, topic)) == (d, topic, None)


def test_examples():
    assert key("can0-5", "telemetry") == "servo/@v1/can0-5/telemetry"
    assert job_key("can0-5", "j1") == "servo/@v1/can0-5/jobs/j1"
    assert split_key("servo/@v1/can0-5/jobs/j1") == ("can0-5", Topic.JOBS, "j1")
    assert any_drive(Topic.ALIVE) == "servo/@v1/*/alive"


@pytest.mark.parametrize("bus, node", [("CAN0", 5), ("can0", 0), ("can0", 128), ("", 1),
                                       ("can/0", 1), ("can0", True)])
def test_bad_drive_ids(bus, node):
    with pytest.raises(ConfigError):
        drive_id(bus, node)


@pytest.mark.parametrize("k", ["servo/@v2/can0-5/state", "servo/@v1/can0-5/bogus",
                               "servo/@v1/can0/state", "servo/@v1/can0-5/state/x",
                               "servo/@v1/can0-5/jobs", "servo/@v1/can0-5/jobs/a b"])
def test_foreign_keys(k):
    with pytest.raises(ConfigError):
        split_key(k)
