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


def test_socket_options_of_a_udp_bus_only():
    import socket

    from protocol.bus import UDP_RECEIVE_BUFFER

    udp = BusConfig().socket_options(socket.AF_INET)
    assert (socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER) in udp
    assert len(udp) == 2 and udp[1][0] == socket.IPPROTO_IP and udp[1][2] == 0
    assert len(BusConfig().socket_options(socket.AF_INET6)) == 1   # no IPv4 option
    assert BusConfig("virtual", "x").socket_options() == ()


@pytest.mark.bus
def test_the_emulator_tunes_its_udp_socket():
    """The emulator's opener applies the description; the tuner's leaves python-can's
    socket as it is (see BusConfig.socket_options)."""
    import socket

    from drive_emulator.node.runner import open_bus as emulator_open
    from drive_emulator.testing import free_udp_bus
    from tuner.master.bus import open_bus as tuner_open

    group, port = free_udp_bus()
    cfg = BusConfig("udp_multicast", group, port)
    for opener, tuned in ((emulator_open, True), (tuner_open, False)):
        bus = opener(cfg)
        try:
            sock = bus._multicast._socket
            # Linux doubles the value it is given (bookkeeping), capped by rmem_max
            big = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) > 2 * 212992
            assert big == tuned or int(open("/proc/sys/net/core/rmem_max").read()) <= 212992
            assert sock.getsockopt(socket.IPPROTO_IP, 49) == (0 if tuned else 1)
        finally:
            bus.shutdown()


def test_an_unopenable_bus_is_a_config_error_on_both_sides():
    from drive_emulator.node.runner import open_bus as emulator_open
    from tuner.master.bus import open_bus as tuner_open

    cfg = BusConfig("socketcan", "nosuchcan0")
    for opener in (emulator_open, tuner_open):
        with pytest.raises(ConfigError, match="cannot open socketcan bus 'nosuchcan0'"):
            opener(cfg)
