"""Helpers shared by the tests (buses registered with the leak check, designed controller
sets, unique channels and groups). Fixtures live in ``conftest.py``."""
from __future__ import annotations

import itertools
import os
import uuid

import can

from drive_emulator.node.device import DriveNode, NodeConfig
from drive_emulator.node.drive_port import servo_drive_factory
from drive_emulator.node.runner import NodeRunner
from drive_emulator.node.runner import open_bus as open_config_bus
from drive_emulator.sim.drive import DriveConfig
from drive_emulator.sim.switches import AxisSwitches
from protocol.bus import BusConfig
from protocol.catalog import get_model
from protocol.od import DEFAULT_UDP_PORT

_OPEN: list[can.BusABC] = []
_PORTS = itertools.count(45000 + (os.getpid() % 500) * 20)


def open_bus(interface: str, channel: str, port: int = DEFAULT_UDP_PORT) -> can.BusABC:
    """A bus opened as the emulator opens its own (tuned), registered with the leak
    check."""
    bus = open_config_bus(BusConfig(interface, channel, port))
    _OPEN.append(bus)
    return bus


def leaked_buses() -> list[can.BusABC]:
    return [b for b in _OPEN if not getattr(b, "_is_shutdown", True)]


def unique_channel() -> str:
    return f"st-{uuid.uuid4().hex[:12]}"


def unique_group() -> tuple[str, int]:
    """A multicast group and port no other test (or process) of this run uses."""
    n = next(_PORTS)
    return f"239.74.{(n // 250) % 250 + 1}.{n % 250 + 1}", n


def lens_params(tau: float = 0.006) -> dict[str, float]:
    """A real LPP design for the lens (tuner.design), no feedforward."""
    from tuner.design.lpp import design_lens

    d = design_lens(get_model("lens"), tau)
    return {"Kpz": d.Kpz, "az": d.az, "bz": d.bz, "cz": d.cz, "dz": 0.0, "ez": 0.0}


def lens_pzc_params() -> dict[str, float]:
    """An LPP + PZC set for the drive's declared lens model (the commissioning design)."""
    from drive_emulator.plants.discrete import plant_model
    from tuner.commissioning.design import design_lpp_pzc

    return dict(design_lpp_pzc(plant_model("lens", None), tau=6e-3).params)


def lens_node(node_id: int = 5, params: dict[str, float] | None = None) -> DriveNode:
    """A lens drive as ``drive-emulator --node ID:lens`` builds it (1 ms cycle)."""
    from drive_emulator.cli import NodeSpec, build_node

    return build_node(NodeSpec(node_id, "lens", params=params), 1e-3, False)


def arm_pid_params(pole: float = -150.0) -> dict[str, float]:
    """An LPP digital 2DOF PID for the one-mass arm (tuner.design)."""
    from tuner.design.lpp import design_digital_pid

    d = design_digital_pid(get_model("arm-onemass"), pole)
    return {"Kp": d.Kp, "Ki": d.Ki, "Kd": d.Kd, "alpha": d.alpha, "beta": d.beta}


def arm_velocity_params(tau: float = 0.01) -> dict[str, float]:
    """A velocity-pi set for the one-mass arm Gp / (s (T0 s + 1)): the PI zero cancels
    the velocity pole (Ki = 1 / T0), Kp = T0 / (Gp tau) gives the velocity loop the time
    constant tau."""
    p = get_model("arm-onemass").params
    return {"Kp": p["T0"] / (p["Gp"] * tau), "Ki": 1.0 / p["T0"]}


def make_node(node_id: int = 5, store=None, realtime: bool = False,
              params: dict[str, float] | None = None, plant: str = "lens",
              structure: str = "lpp",
              velocity_params: dict[str, float] | None = None,
              switches: AxisSwitches = AxisSwitches()) -> DriveNode:
    cfg = DriveConfig(plant=plant, structure=structure, cycle_ratio=10, params=params,
                      velocity_params=velocity_params)
    return DriveNode(NodeConfig(node_id, increments_per_unit=100.0, realtime=realtime,
                                switches=switches),
                     servo_drive_factory(cfg), store)


def served(bus: can.BusABC, nodes: list[DriveNode], realtime: bool = False,
           echoes: bool = False) -> NodeRunner:
    return NodeRunner(bus, nodes, realtime=realtime, echoes=echoes).start_thread()


class LinkProxy:
    """A TCP relay on 127.0.0.1 between two Zenoh routers: a real link that a test can
    cut (:meth:`cut`: the listener and every relayed connection closed) and heal
    (:meth:`heal`: listening again on the same port)."""

    def __init__(self, target_port: int, port: int | None = None) -> None:
        import socket
        import threading

        self._socket, self._threading = socket, threading
        self.target = ("127.0.0.1", target_port)
        self.port = port or _free_tcp_port()
        self._lock = threading.Lock()
        self._conns: list = []
        self._listener = None
        self.heal()

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def heal(self) -> None:
        s = self._socket.socket()
        s.setsockopt(self._socket.SOL_SOCKET, self._socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", self.port))
        s.listen(8)
        self._listener = s
        self._threading.Thread(target=self._accept, args=(s,), daemon=True).start()

    def cut(self) -> None:
        with self._lock:
            listener, self._listener = self._listener, None
            conns, self._conns = self._conns, []
        for c in ([listener] if listener else []) + conns:
            try:
                c.shutdown(self._socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()

    close = cut

    def _accept(self, listener) -> None:
        while True:
            try:
                a, _ = listener.accept()
            except OSError:
                return                                      # cut
            try:
                b = self._socket.create_connection(self.target, timeout=5)
                b.settimeout(None)
            except OSError:
                a.close()
                continue
            with self._lock:
                if self._listener is not listener:           # cut meanwhile
                    a.close()
                    b.close()
                    return
                self._conns += [a, b]
            for src, dst in ((a, b), (b, a)):
                self._threading.Thread(target=self._pump, args=(src, dst),
                                       daemon=True).start()

    @staticmethod
    def _pump(src, dst) -> None:
        try:
            while True:
                data = src.recv(65536)
                if not data:
                    break
                dst.sendall(data)
        except OSError:
            pass
        for s in (src, dst):
            try:
                s.close()
            except OSError:
                pass


def _free_tcp_port() -> int:
    from drive_emulator.testing import free_port

    return free_port()
