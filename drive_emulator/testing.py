"""pytest plugin: emulated servotwin drives, a Zenoh router and the tuner service as fixtures.

Registered under the ``pytest11`` entry point (``servotwin``), so installing servotwin
makes these fixtures available to any test suite. All fixtures are function scoped,
use a fresh CAN channel and free loopback ports each, turn multicast scouting off, and
close what they opened (a leaked process or bus would fail the next test).

Fixtures
--------
``servotwin_router``
    An embedded Zenoh router on ``tcp/127.0.0.1:<free port>`` (:class:`Router`).
``servotwin_virtual_drives``
    Factory: ``servotwin_virtual_drives("5:lens", "6:arm")`` starts the drives in this
    process on a fresh python-can ``virtual`` channel (:class:`VirtualDrives`).
``servotwin_udp_drives``
    Factory: the ``drive-emulator`` CLI in a subprocess on a fresh ``udp_multicast``
    group/port, ready when it printed its ready line (:class:`EmulatorProcess`, with
    ``kill()`` and ``restart()``).
``servotwin_service``
    Factory: ``servotwin_service(bus_config, remote_tuning=True)`` runs
    :class:`tuner.service.TunerService` in this process as a Zenoh client of
    ``servotwin_router`` (lockstep SYNC, as fast as the drives answer).
``servotwin_zenoh``
    Factory: a Zenoh client session on the router (closed at teardown).
``LockstepSync(network, node)``
    Not a fixture: a background SYNC producer that waits for the drive's TPDO before
    the next SYNC, for a master's blocking calls (``BaseNode402.homing()``) on a
    lockstep drive.
``servotwin_stack``
    The whole thing, ready: one lens drive (node 5) on a virtual channel, the service,
    the router and a client session (:class:`Stack`), e.g.::

        def test_my_drive_software(servotwin_stack):
            st = servotwin_stack
            st.wait_alive("virtual-5")
            batch = st.next_telemetry("virtual-5")
            assert batch.statusword[-1] & 0x40          # switch on disabled
            reply = st.tune("virtual-5", {"method": "lpp-pzc", "model": "declared"})
            assert reply["result"]["verified"]

See docs/testing.md for a complete example.
"""
from __future__ import annotations

import dataclasses
import json
import os
import queue
import random
import socket
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

import pytest

from protocol.launcher import EmulatorProcess

READY_TIMEOUT = 20.0


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_udp_bus() -> tuple[str, int]:
    """A fresh (multicast group, port) pair for udp_multicast."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    return f"239.74.{random.randint(164, 250)}.{random.randint(1, 254)}", port


def wait_until(pred: Callable[[], bool], timeout: float = 10.0, step: float = 0.02) -> bool:
    """Poll ``pred`` until true or ``timeout`` [s] (test helper; never in product code)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


# ------------------------------------------------------------------ router
@dataclass
class Router:
    """An embedded Zenoh router on loopback."""

    endpoint: str
    session: Any

    def client_settings(self, user: str | None = None, password: str | None = None) -> Any:
        from tuner.service import ZenohSettings

        return ZenohSettings(mode="client", connect=(self.endpoint,), listen=(), user=user,
                             password=password)

    def client(self) -> Any:
        import zenoh

        return zenoh.open(self.client_settings().to_config())


def open_router(port: int | None = None) -> Router:
    import zenoh

    from tuner.service import ZenohSettings

    ep = f"tcp/127.0.0.1:{port or free_port()}"
    s = zenoh.open(ZenohSettings(mode="router", listen=(ep,)).to_config())
    return Router(ep, s)


@pytest.fixture
def servotwin_router() -> Iterator[Router]:
    r = open_router()
    try:
        yield r
    finally:
        r.session.close()


# ------------------------------------------------------------ virtual drives
@dataclass
class VirtualDrives:
    """Drives running in this process on a ``virtual`` channel."""

    bus_config: Any
    runner: Any
    nodes: list[Any]
    bus: Any

    def close(self) -> None:
        self.runner.stop()
        self.bus.shutdown()


def node_spec(text: str) -> Any:
    """``ID[:PLANT[:VARIANT]]`` or ``ID:PLANT_FILE.json`` (as ``drive-emulator --node``)
    to a NodeSpec."""
    from drive_emulator.cli import _node_arg

    return _node_arg(text, "lens", None)


def start_virtual_drives(*specs: str, channel: str | None = None,
                         cycle: float = 1e-3, structure: str | None = None,
                         limit_switches: str | None = None,
                         index_pulse: str | None = None) -> VirtualDrives:
    """Start ``ID:PLANT[:VARIANT]`` drives (lockstep) on a fresh virtual channel;
    ``structure``: the position loop's (lpp, pid, sac; default lpp);
    ``limit_switches`` ``"NEG,POS"`` and ``index_pulse`` ``"POS[,PERIOD]"``: the axis
    switches of every drive (as ``drive-emulator --limit-switches / --index-pulse``)."""
    from dataclasses import replace

    from drive_emulator.cli import build_node, switches_arg
    from drive_emulator.node.runner import NodeRunner, open_bus
    from protocol.bus import BusConfig

    cfg = BusConfig("virtual", channel or f"servotwin-{os.getpid()}-{free_port()}")
    parsed = [node_spec(s) for s in specs or ("5:lens",)]
    if structure is not None:
        parsed = [replace(p, structure=structure) for p in parsed]
    if limit_switches is not None or index_pulse is not None:
        sw = switches_arg(limit_switches, index_pulse)
        parsed = [replace(p, switches=sw) for p in parsed]
    nodes = [build_node(p, cycle, False) for p in parsed]
    bus = open_bus(cfg)
    runner = NodeRunner(bus, nodes).start_thread()
    return VirtualDrives(cfg, runner, nodes, bus)


@pytest.fixture
def servotwin_virtual_drives() -> Iterator[Callable[..., VirtualDrives]]:
    made: list[VirtualDrives] = []

    def make(*specs: str, cycle: float = 1e-3, channel: str | None = None,
             structure: str | None = None, limit_switches: str | None = None,
             index_pulse: str | None = None) -> VirtualDrives:
        v = start_virtual_drives(*specs, cycle=cycle, channel=channel, structure=structure,
                                 limit_switches=limit_switches, index_pulse=index_pulse)
        made.append(v)
        return v

    try:
        yield make
    finally:
        for v in made:
            v.close()


class LockstepSync:
    """A background SYNC producer for a lockstep drive that never runs ahead of it: the
    next SYNC goes out only once ``node``'s TPDO (by default the one with the
    statusword 0x6041) of the previous cycle has arrived, or after ``timeout`` [s].

    A free-running ``network.sync.start(period)`` queues SYNCs whenever the drive takes
    longer than the period for a cycle, and a master that waits for "the next
    statusword" then reads one from before its own controlword (canopen's
    ``BaseNode402.homing()`` takes the homing bits of such a stale one for
    "interrupted"). Here at most one SYNC is in flight: a controlword sent now is seen
    by the second statusword from now at the latest. Use it as a context manager::

        with LockstepSync(net, node):
            assert node.homing(timeout=60)
    """

    def __init__(self, network: Any, node: Any, pdo: Any = None,
                 timeout: float = 1.0) -> None:
        import threading

        if pdo is None:
            ptr = getattr(node, "tpdo_pointers", {}).get(0x6041)
            pdo = ptr.pdo_parent if ptr is not None else node.tpdo[1]
        self.network, self.pdo, self.timeout = network, pdo, float(timeout)
        self.cycles = 0
        self._arrived = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lockstep-sync",
                                        daemon=True)

    def _on_pdo(self, _map: Any) -> None:
        self._arrived.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._arrived.clear()
            self.network.sync.transmit()
            self.cycles += 1
            self._arrived.wait(self.timeout)

    def __enter__(self) -> "LockstepSync":
        self.pdo.add_callback(self._on_pdo)
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._arrived.set()
        self._thread.join(5.0)
        if self._on_pdo in self.pdo.callbacks:
            self.pdo.callbacks.remove(self._on_pdo)


# ------------------------------------------------------------- udp emulator
@pytest.fixture
def servotwin_udp_drives() -> Iterator[Callable[..., EmulatorProcess]]:
    from protocol.bus import BusConfig

    made: list[EmulatorProcess] = []

    def make(*specs: str, mode: str = "lockstep", extra: Sequence[str] = ()
             ) -> EmulatorProcess:
        group, port = free_udp_bus()
        args: list[str] = []
        for s in specs or ("5:lens",):
            args += ["--node", s]
        args += ["--interface", "udp_multicast", "--channel", group, "--port", str(port),
                 "--mode", mode, *extra]
        e = EmulatorProcess(args, bus_config=BusConfig("udp_multicast", group, port),
                            ready_timeout=READY_TIMEOUT)
        made.append(e)
        return e.start()

    try:
        yield make
    finally:
        for e in made:
            e.stop()


# ----------------------------------------------------------------- service
@pytest.fixture
def servotwin_service(servotwin_router: Router) -> Iterator[Callable[..., Any]]:
    from tuner.service import ServiceConfig, SyncSettings, TunerService

    made: list[Any] = []

    def make(bus_config: Any, remote_tuning: bool = True, sync: str = "lockstep",
             speed: float | None = None, max_cycles: int | None = None,
             lockstep_timeout: float | None = None, **kw: Any) -> Any:
        settings = SyncSettings(sync, speed=speed, max_cycles=max_cycles)
        if lockstep_timeout is not None:
            settings = dataclasses.replace(settings, lockstep_timeout=lockstep_timeout)
        cfg = ServiceConfig(bus=bus_config, sync=settings,
                            zenoh=servotwin_router.client_settings(),
                            enable_remote_tuning=remote_tuning, **kw)
        svc = TunerService(cfg).__enter__()
        made.append(svc)
        return svc

    try:
        yield make
    finally:
        for s in made:
            s.close()


@pytest.fixture
def servotwin_zenoh(servotwin_router: Router) -> Iterator[Callable[[], Any]]:
    made: list[Any] = []

    def make() -> Any:
        s = servotwin_router.client()
        made.append(s)
        return s

    try:
        yield make
    finally:
        for s in made:
            s.close()


# ------------------------------------------------------------------- stack
@dataclass
class Stack:
    """A ready servotwin stack: drives, service, router and a client session."""

    router: Router
    drives: Any
    service: Any
    zenoh: Any

    def alive(self) -> list[str]:
        from protocol.keys import split_key

        return [split_key(str(r.ok.key_expr))[0]
                for r in self.zenoh.liveliness().get("servo/@v1/*/alive", timeout=2.0)
                if r.ok is not None]

    def wait_alive(self, drive: str, timeout: float = 10.0) -> None:
        if not wait_until(lambda: drive in self.alive(), timeout, 0.1):
            raise AssertionError(f"{drive} not alive within {timeout} s")

    def next_telemetry(self, drive: str, timeout: float = 10.0) -> Any:
        """The next telemetry batch of ``drive`` (subscribes, waits, unsubscribes; gap
        records on the way are skipped)."""
        from protocol.keys import key
        from tuner.service import decode_telemetry

        q: queue.Queue[Any] = queue.Queue()
        sub = self.zenoh.declare_subscriber(key(drive, "telemetry"),
                                            lambda s: q.put(decode_telemetry(s)))
        end = time.monotonic() + timeout
        try:
            while True:
                rec = q.get(timeout=max(0.0, end - time.monotonic()))
                if hasattr(rec, "position"):
                    return rec
        finally:
            sub.undeclare()

    def get_json(self, drive: str, topic: str, payload: Any = None,
                 timeout: float = 60.0, selector: str = "") -> dict[str, Any]:
        """Query ``params`` or ``tune``; the decoded reply (``{"error": ...}`` replies
        are returned too, with ``"ok": False``). ``selector``: e.g. ``?wait=1``."""
        from protocol.keys import key

        body = None if payload is None else json.dumps(payload).encode()
        for r in self.zenoh.get(key(drive, topic) + selector, payload=body,
                                timeout=timeout):
            if r.ok is not None:
                return {"ok": True, **json.loads(r.ok.payload.to_bytes())}
            return {"ok": False, **json.loads(r.err.payload.to_bytes())}
        raise AssertionError(f"no reply from {key(drive, topic)} within {timeout} s")

    def tune(self, drive: str, request: dict[str, Any], timeout: float = 120.0,
             wait: bool = True) -> dict[str, Any]:
        """Send a tune request; with ``wait`` (default) the reply is the job's final
        record (``?wait=1``: ``state`` accepted / rejected / failed, ``result``), else
        its ``started`` record."""
        req = {"schema": "servotwin.tune-request/1", **request}
        return self.get_json(drive, "tune", req, timeout, "?wait=1" if wait else "")


@pytest.fixture
def servotwin_stack(servotwin_router: Router, servotwin_virtual_drives: Any,
                    servotwin_service: Any, servotwin_zenoh: Any) -> Iterator[Stack]:
    from protocol.bus import BusConfig

    # the service first, so that it sees the drive's boot-up (no wait for a heartbeat)
    channel = f"servotwin-{os.getpid()}-{free_port()}"
    svc = servotwin_service(BusConfig("virtual", channel))
    drives = servotwin_virtual_drives("5:lens", channel=channel)
    st = Stack(servotwin_router, drives, svc, servotwin_zenoh())
    st.wait_alive("virtual-5")
    yield st
