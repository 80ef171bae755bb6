import pytest

from protocol.bus import BusConfig
from protocol.errors import ConfigError


def test_defaults_are_udp_multicast_loopback_group():
    b = BusConfig()
    assert b.interface == "udp_multicast" and b.echoes and b.name == "udp"
    assert b.can_kwargs()["channel"] == b.channel


@pytest.mark.parametrize("kw, match", [
    (dict(interface="pcan"), "interface"), (dict(port=0), "port"), (dict(port=70000), "port"),
    (dict(channel="127.0.0.1"), "multicast"), (dict(interface="virtual", channel=""), "channel"),
])
def test_bad_bus_configs(kw, match):
    with pytest.raises(ConfigError, match=match):
        BusConfig(**kw)


def test_socketcan_name():
    assert BusConfig(interface="socketcan", channel="vcan0").name == "vcan0"
