"""``DriveClient``: typed access to one servotwin drive over CANopen (SDO, NMT, 402).

Every SDO transfer goes through :meth:`DriveClient._transfer`: canopen's ``SdoClient``
with a response timeout and its own request retries, wrapped in bounded whole-transfer
retries for the failures a lost frame causes (no response, toggle / sequence / CRC /
command-specifier aborts). Any other abort stops with
:class:`~protocol.errors.SdoAbortError` carrying the drive's CiA 301 code and reason.
After the last retry :class:`ServotwinTimeoutError`.

The controller set is written as one packed DOMAIN (0x2106), read back and compared
byte for byte, and only then committed (0x2102); the active set's id and CRC-32 (0x2103)
are read back and compared with :func:`protocol.paramset.crc32`. The commit is
the only switch: a failed or partial write never changes the active set.

A boot-up frame (0x700 + id, data 0) seen after :meth:`DriveClient.watch` marks the
drive as rebooted; :meth:`DriveClient.check_alive` then raises
:class:`DriveRebootedError` (also when heartbeats stop for ``heartbeat_timeout``).
"""
from __future__ import annotations

import binascii
import math
import queue
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence, TypeVar

import canopen
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from protocol import codecs, paramset
from protocol.codecs import RecorderData
from protocol.errors import (ChecksumError, ConfigError, ProtocolError, SdoAbortError,
                             ServotwinTimeoutError)
from protocol.od import (
    CONTROLLER_OBJECTS, OD, SAVE_SIGNATURE, ControllerObjects, Controlword, DataType, Loop,
    ModeOfOperation, NmtState, RecorderState, SdoAbort, State402, Statusword, decode_value,
    encode_value, state_from_statusword,
)
from protocol.plant import PlantModel
from tuner.commissioning.records import ActiveSet, Identity, LoopConfig

#: the position loop's set objects (0x2100-0x2106), the default of the set methods
POSITION_SET = CONTROLLER_OBJECTS[Loop.POSITION]

EDS_PATH = Path(__file__).resolve().parents[2] / "protocol" / "servotwin.eds"

#: aborts a lost or late frame can cause: the whole transfer is retried
TRANSIENT_ABORTS = frozenset({SdoAbort.TOGGLE_BIT, SdoAbort.TIMEOUT,
                              SdoAbort.COMMAND_SPECIFIER, SdoAbort.INVALID_BLOCK_SIZE,
                              SdoAbort.INVALID_SEQUENCE, SdoAbort.CRC_ERROR})
#: on a write, a length the drive did not receive as sent: the encoding follows the
#: object dictionary, so a lost segment is the cause; retried, and reported as the
#: drive's abort when every attempt ends so
LENGTH_ABORTS = frozenset({SdoAbort.LENGTH_MISMATCH, SdoAbort.LENGTH_TOO_HIGH,
                           SdoAbort.LENGTH_TOO_LOW})
T = TypeVar("T")


class DriveRebootedError(ProtocolError):
    """The drive sent a boot-up frame (or stopped its heartbeat) while we worked."""


@dataclass
class _Monitor:
    boots: int = 0
    last_state: int | None = None
    last_seen: float = field(default_factory=time.monotonic)
    boot_time: float | None = None


class DriveClient:
    """One drive on a ``canopen.Network``.

    Parameters
    ----------
    network : canopen.Network
        Connected network (:func:`tuner.master.bus.open_network`).
    node_id : int
        1..127.
    sdo_timeout : float
        Response timeout of one SDO request [s].
    retries : int
        Whole-transfer retries after a transient failure (>= 0).
    heartbeat_timeout : float, optional
        No heartbeat for this long counts as lost [s] (None: not monitored).
    """

    def __init__(self, network: canopen.Network, node_id: int, sdo_timeout: float = 0.3,
                 retries: int = 4, heartbeat_timeout: float | None = None) -> None:
        if isinstance(node_id, bool) or not isinstance(node_id, int) or not 1 <= node_id <= 127:
            raise ConfigError(f"node id (={node_id!r}) must be an integer in [1, 127]")
        if not math.isfinite(sdo_timeout) or not 0.001 <= sdo_timeout <= 60:
            raise ConfigError(f"sdo_timeout (={sdo_timeout!r}) must be in [0.001, 60] s")
        if isinstance(retries, bool) or not isinstance(retries, int) or not 0 <= retries <= 50:
            raise ConfigError(f"retries (={retries!r}) must be an integer in [0, 50]")
        self.network = network
        self.node_id = node_id
        self.node = canopen.RemoteNode(node_id, str(EDS_PATH))
        network.add_node(self.node)
        self.sdo = self.node.sdo
        self.sdo.RESPONSE_TIMEOUT = sdo_timeout
        self.sdo.MAX_RETRIES = 2          # request resends inside one transfer
        self.sdo.RETRY_DELAY = 0.01
        self.retries = retries
        self.heartbeat_timeout = heartbeat_timeout
        self.transfer_retries = 0         # statistics: whole-transfer retries used
        self.upload_rereads = 0           # statistics: recorder captures read again
        self._mon = _Monitor()
        self._watch_boots = 0
        self._lock = threading.Lock()
        network.subscribe(0x700 + node_id, self._on_heartbeat)

    def close(self) -> None:
        """Unsubscribe from the network (the drive is not touched)."""
        try:
            self.network.unsubscribe(0x700 + self.node_id, self._on_heartbeat)
        except (KeyError, ValueError):
            pass
        if self.network.get(self.node_id) is self.node:
            del self.network[self.node_id]

    # ------------------------------------------------------------------ NMT
    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not data:
            return
        with self._lock:
            st = data[0] & 0x7F
            if st == NmtState.INITIALISING:
                self._mon.boots += 1
                self._mon.boot_time = time.monotonic()
            self._mon.last_state = st
            self._mon.last_seen = time.monotonic()

    @property
    def boots_seen(self) -> int:
        """Boot-up frames received since this client was created."""
        return self._mon.boots

    @property
    def nmt_state(self) -> int | None:
        """Last NMT state from a heartbeat / boot-up (None: nothing heard)."""
        return self._mon.last_state

    def watch(self) -> None:
        """From now on a boot-up frame makes :meth:`check_alive` raise."""
        with self._lock:
            self._watch_boots = self._mon.boots
            self._mon.last_seen = time.monotonic()

    def check_alive(self, what: str = "") -> None:
        """Raise :class:`DriveRebootedError` if the drive rebooted since :meth:`watch`."""
        with self._lock:
            boots, seen = self._mon.boots, self._mon.last_seen
        if boots > self._watch_boots:
            raise DriveRebootedError(
                f"drive {self.node_id} rebooted (boot-up frame received)"
                f"{' during ' + what if what else ''}"
                ": commissioning stopped; the drive restarts with its stored set")
        if self.heartbeat_timeout is not None and \
                time.monotonic() - seen > self.heartbeat_timeout:
            raise DriveRebootedError(
                f"drive {self.node_id}: no heartbeat for {self.heartbeat_timeout:g} s"
                f"{' during ' + what if what else ''}: commissioning stopped")

    def nmt_start(self) -> None:
        """NMT start remote node (TPDOs only go out in OPERATIONAL)."""
        self.network.send_message(0x000, bytes([0x01, self.node_id]))

    def nmt_reset(self) -> None:
        """NMT reset node (the drive reboots with its stored parameters)."""
        self.network.send_message(0x000, bytes([0x81, self.node_id]))

    # ------------------------------------------------------------------ SDO core
    def _transfer(self, what: str, index: int, sub: int, fn: Callable[[], T]) -> T:
        last: Exception | None = None
        for attempt in range(self.retries + 1):
            if attempt:
                self.transfer_retries += 1
                self._drain()
            try:
                return fn()
            except SdoCommunicationError as err:
                last = err
            except SdoAbortedError as err:
                retry = err.code in TRANSIENT_ABORTS or (
                    what == "write" and err.code in LENGTH_ABORTS and attempt < self.retries)
                if not retry:
                    raise SdoAbortError(err.code, node_id=self.node_id, index=index, subindex=sub,
                                        what=what) from err
                last = err
            self.check_alive(what)
        raise ServotwinTimeoutError(
            f"drive {self.node_id}: {what} 0x{index:04X}:{sub} failed after "
            f"{self.retries + 1} attempts ({last})")

    def _drain(self) -> None:
        """Let late frames of a failed transfer arrive, then forget them."""
        time.sleep(min(0.05, self.sdo.RESPONSE_TIMEOUT))
        while not self.sdo.responses.empty():
            try:
                self.sdo.responses.get_nowait()
            except Exception:  # noqa: BLE001 - queue emptied concurrently
                break

    def _entry(self, index: int, sub: int) -> Any:
        e = OD.entry(index, sub)
        if e is None:
            raise ConfigError(f"0x{index:04X}:{sub} is not in the drive's object dictionary")
        return e

    def read_raw(self, index: int, sub: int = 0, block: bool = False) -> bytes:
        """Upload bytes (segmented, or block upload when ``block``)."""
        def up() -> bytes:
            if not block:
                return bytes(self.sdo.upload(index, sub))
            return self._block_upload(index, sub)
        return self._transfer("read", index, sub, up)

    def _block_upload(self, index: int, sub: int) -> bytes:
        """One SDO block upload (CiA 301), tolerant to lost frames.

        canopen's ``BlockUploadStream`` gives up when a retransmission request or its
        first answer is lost; here a gap in the sequence is acknowledged with the last
        segment received in order once the block has stopped arriving, a silent server
        gets the last acknowledge (or the start) again, and a lost end frame is
        recovered (the size is known from the initiate). The data length must equal
        the announced size and the CRC-16 must match, else the transfer fails (and
        :meth:`_transfer` starts it again).
        """
        sdo = self.sdo
        T = float(sdo.RESPONSE_TIMEOUT)
        # a block is taken as ended early only after a whole response timeout without a
        # frame: a shorter wait acknowledged blocks while a stalled server (a loaded
        # host) was still sending them, and its late segments were then taken for the
        # next block's (CRC-16 mismatch on every retry)
        idle = T
        blksize = 127
        init = struct.pack("<BHBBB", 0xA4, index, sub, blksize, 0).ljust(8, b"\0")
        resp = sdo.request_response(init)
        cmd, ridx, rsub = struct.unpack_from("<BHB", resp)
        if cmd & 0xE0 != 0xC0 or (ridx, rsub) != (index, sub):
            raise SdoCommunicationError(f"unexpected block upload response 0x{cmd:02X}")
        size = struct.unpack_from("<I", resp, 4)[0] if cmd & 0x02 else None
        use_crc = bool(cmd & 0x04)
        data = bytearray()
        last_msg = bytes([0xA3]) + b"\0" * 7                  # start upload
        sdo.send_request(last_msg)
        silent = 0

        def get(timeout: float) -> bytes | None:
            try:
                r = sdo.responses.get(timeout=timeout)
            except queue.Empty:
                return None
            if r[0] == 0x80:
                raise SdoAbortedError(struct.unpack_from("<I", r, 4)[0])
            return bytes(r)

        final = False
        cur = blksize                  # block size the server uses for this block
        while not final:
            got, segs, gap, r = 0, [], False, None
            while True:
                r = get(idle if gap or got else T)
                if r is None:
                    break
                seq = r[0] & 0x7F
                if seq == got + 1:
                    segs.append(r[1:8])
                    got += 1
                    if r[0] & 0x80:
                        final = True
                        break
                    if got == cur:
                        break
                else:
                    gap = True
                    # frames arrive in order: the block's last frame ends it
                    if seq == cur or r[0] & 0x80:
                        break
            if r is None and got == 0 and not gap:           # nothing came back
                silent += 1
                if silent > 2 * self.retries + 2:
                    raise SdoCommunicationError("block upload: no segment received")
                sdo.send_request(last_msg)
                continue
            silent = 0
            data.extend(b"".join(segs))
            # smaller blocks while frames get lost, back to 127 when they do not
            nxt = max(32, cur // 2) if gap or (r is None and not final) else \
                min(blksize, cur * 2)
            last_msg = bytes([0xA2, got, nxt]) + b"\0" * 5      # block acknowledge
            sdo.send_request(last_msg)
            cur = nxt
        for _ in range(2 * self.retries + 2):
            try:
                r = get(T)
            except SdoAbortedError as err:
                if err.code == SdoAbort.COMMAND_SPECIFIER and size is not None \
                        and len(data) >= size:                 # end frame was lost
                    return bytes(data[:size])
                raise
            if r is None:
                sdo.send_request(last_msg)
                continue
            if r[0] & 0xE3 != 0xC1:
                continue                                         # a late segment
            n = (r[0] >> 2) & 0x7
            crc = struct.unpack_from("<H", r, 1)[0]
            if n:
                del data[-n:]
            sdo.send_request(bytes([0xA1]) + b"\0" * 7)       # end response
            if size is not None and len(data) != size:
                raise SdoCommunicationError(f"block upload: {len(data)} bytes, "
                                            f"announced {size}")
            if use_crc and binascii.crc_hqx(bytes(data), 0) != crc:
                raise SdoCommunicationError("block upload: CRC-16 mismatch")
            return bytes(data)
        raise SdoCommunicationError("block upload: no end frame")

    def write_raw(self, index: int, sub: int, data: bytes) -> None:
        """Download bytes (expedited up to 4 bytes, else segmented)."""
        self._transfer("write", index, sub, lambda: self.sdo.download(index, sub, bytes(data)))

    def read(self, index: int, sub: int = 0) -> Any:
        """Upload and decode with the entry's CiA 301 type."""
        e = self._entry(index, sub)
        raw = self.read_raw(index, sub)
        if e.data_type not in (DataType.DOMAIN, DataType.VISIBLE_STRING,
                               DataType.OCTET_STRING):
            raw = raw[:e.size] if e.size is not None else raw
        try:
            return decode_value(e.data_type, raw)
        except ConfigError as err:
            raise ProtocolError(f"drive {self.node_id}: 0x{index:04X}:{sub}: {err}") from err

    def write(self, index: int, sub: int, value: Any) -> None:
        """Encode with the entry's type and download."""
        e = self._entry(index, sub)
        self.write_raw(index, sub, encode_value(e.data_type, value))

    # ------------------------------------------------------------------ typed
    def identity(self) -> Identity:
        """Device type, identity object, names."""
        return Identity(node_id=self.node_id, device_type=self.read(0x1000),
                        vendor_id=self.read(0x1018, 1), product_code=self.read(0x1018, 2),
                        revision=self.read(0x1018, 3), serial=self.read(0x1018, 4),
                        device_name=self.read(0x1008), software_version=self.read(0x100A))

    def declared_model(self) -> PlantModel:
        """The nominal plant model the drive declares (0x2002)."""
        blob = self.read_raw(0x2002, 0, block=True)
        try:
            return codecs.decode_plant_model(blob)
        except ConfigError as err:
            raise ProtocolError(f"drive {self.node_id}: declared model 0x2002 is not a "
                                f"valid servotwin.plant/1 JSON: {err}") from err

    def plant_name(self) -> str:
        return str(self.read(0x2000, 1))

    def loop_config(self) -> LoopConfig:
        """0x2010 and the parameter names 0x2101."""
        return LoopConfig(Ts=self.read(0x2010, 1), delay_samples=self.read(0x2010, 2),
                          structure=self.read(0x2010, 8), cycle_ratio=self.read(0x2010, 4),
                          cycle=self.read(0x2010, 5), realtime=bool(self.read(0x2010, 6)),
                          increments_per_unit=self.read(0x2010, 7),
                          param_names=codecs.split_names(self.read(0x2101)))

    def active_set(self, objects: ControllerObjects = POSITION_SET) -> ActiveSet:
        """Id, CRC-32 and values of the active controller set (of the position loop, or
        of the loop whose set ``objects`` are: ``CONTROLLER_OBJECTS[Loop.VELOCITY]``)."""
        a, o = objects.active_id, objects.active
        sid, crc, n = self.read(a, 1), self.read(a, 2), self.read(a, 3)
        vals = tuple(float(self.read(o, i)) for i in range(1, n + 1))
        return ActiveSet(sid, crc, vals)

    def param_names(self, objects: ControllerObjects = POSITION_SET) -> tuple[str, ...]:
        """The names of the set's entries (0x2101, or the loop's)."""
        return tuple(codecs.split_names(self.read(objects.names)))

    def write_staged(self, values: Sequence[float],
                     objects: ControllerObjects = POSITION_SET) -> None:
        """Write the whole staged set (0x2106, one segmented transfer) and read it back.

        Raises
        ------
        ProtocolError
            The read-back differs from what was written (nothing is committed).
        """
        data = paramset.pack(values)
        self.write_raw(objects.packed, 0, data)
        back = self.read_raw(objects.packed, 0)
        if back != data:
            raise ProtocolError(f"drive {self.node_id}: staged set read back "
                                f"{paramset.unpack(back)} != written {tuple(values)}")

    def commit(self, set_id: int, values: Sequence[float],
               objects: ControllerObjects = POSITION_SET) -> ActiveSet:
        """Commit the staged set as ``set_id`` (0x2102) and verify id and CRC (0x2103).

        Raises
        ------
        SdoAbortError
            The drive refused the set (0x06090030 range, 0x08000020 unstable or
            rejected, 0x08000022 device state); the active set is unchanged.
        ProtocolError
            The active set's id or CRC-32 is not the one committed.
        """
        self.write(objects.commit, 0, int(set_id))
        sid, crc = self.read(objects.active_id, 1), self.read(objects.active_id, 2)
        want = paramset.crc32(values)
        if sid != set_id or crc != want:
            raise ProtocolError(f"drive {self.node_id}: active set after commit is id {sid} "
                                f"CRC 0x{crc:08X}, expected id {set_id} CRC 0x{want:08X}")
        return ActiveSet(sid, crc, tuple(float(v) for v in values))

    def apply_set(self, set_id: int, values: Sequence[float],
                  objects: ControllerObjects = POSITION_SET) -> ActiveSet:
        """:meth:`write_staged` then :meth:`commit` (the commit is the only switch)."""
        self.write_staged(values, objects)
        return self.commit(set_id, values, objects)

    def store(self) -> None:
        """0x1010:1 'save': persist the parameters and the active set."""
        self.write(0x1010, 1, SAVE_SIGNATURE)

    # ------------------------------------------------------------------ CiA 402
    def statusword(self) -> int:
        return int(self.read(0x6041))

    def state402(self) -> State402:
        """Decode the statusword (CiA 402 table)."""
        return decode_state(self.statusword())

    def _controlword(self, cw: int) -> None:
        self.write(0x6040, 0, cw)

    def enable(self, mode: ModeOfOperation = ModeOfOperation.PROFILE_POSITION) -> None:
        """Fault reset if needed, shutdown, switch on, enable operation in ``mode``.

        Raises
        ------
        ProtocolError
            The drive does not reach OPERATION ENABLED.
        """
        st = self.state402()
        if st is State402.FAULT:
            self._controlword(0x0000)
            self._controlword(int(Controlword.FAULT_RESET))
        self.write(0x6060, 0, int(mode))
        if self.state402() is not State402.OPERATION_ENABLED:
            self._controlword(0x0006)                           # shutdown
            self._controlword(0x0007)                           # switch on
            self._controlword(0x000F)                           # enable operation
        st = self.state402()
        if st is not State402.OPERATION_ENABLED:
            raise ProtocolError(f"drive {self.node_id} did not reach OPERATION ENABLED "
                                f"(state {st.name})")

    def disable(self) -> None:
        """Disable operation, then shutdown (ready to switch on)."""
        self._controlword(0x0007)
        self._controlword(0x0006)

    def fault_reset(self) -> None:
        self._controlword(0x0000)
        self._controlword(int(Controlword.FAULT_RESET))

    def start_move(self, target_inc: int, velocity: int, acceleration: int,
                   relative: bool = False) -> None:
        """Profile position move: 0x607A, 0x6081, 0x6083/0x6084, new set-point edge.

        Raises
        ------
        ProtocolError
            The set-point is not acknowledged (statusword bit 12).
        """
        self.write(0x607A, 0, int(target_inc))
        self.write(0x6081, 0, int(velocity))
        self.write(0x6083, 0, int(acceleration))
        self.write(0x6084, 0, int(acceleration))
        cw = 0x000F | (int(Controlword.RELATIVE) if relative else 0)
        self._controlword(cw | int(Controlword.NEW_SETPOINT))
        sw = self.statusword()
        self._controlword(cw)
        if not sw & Statusword.SETPOINT_ACK:
            raise ProtocolError(f"drive {self.node_id} did not acknowledge the set-point "
                                f"(statusword 0x{sw:04X})")

    def position_inc(self) -> int:
        return int(self.read(0x6064))

    # ------------------------------------------------------------------ recorder
    def recorder_configure(self, signals: Sequence[str], length: int, decimation: int,
                           trigger: int) -> None:
        """0x2200:1-4 (signals, length, decimation, trigger)."""
        self.write(0x2200, 1, ",".join(signals))
        self.write(0x2200, 2, int(length))
        self.write(0x2200, 3, int(decimation))
        self.write(0x2200, 4, int(trigger))

    def recorder_arm(self) -> None:
        self.write(0x2200, 5, 1)

    def recorder_state(self) -> RecorderState:
        return RecorderState(int(self.read(0x2200, 6)))

    def recorder_upload(self, rereads: int = 3) -> RecorderData:
        """Block upload of 0x2201 and decode (magic, sizes and CRC-32 checked).

        A capture whose CRC-32 does not match -- frames lost or corrupted in a way the
        block upload's own checks let through, e.g. a lost end frame, whose CRC-16 then
        never arrives -- is read again, up to ``rereads`` times (the recorder keeps its
        capture until it is armed again); then the :class:`ChecksumError` is raised."""
        if isinstance(rereads, bool) or not isinstance(rereads, int) or \
                not 0 <= rereads <= 10:
            raise ConfigError(f"recorder rereads (={rereads!r}) must be an integer in "
                              "[0, 10]")
        for attempt in range(rereads + 1):
            blob = self.read_raw(0x2201, 0, block=True)
            try:
                return RecorderData.decode(blob)
            except ChecksumError as err:
                if attempt == rereads:
                    raise ChecksumError(f"drive {self.node_id}: {err} after "
                                        f"{rereads + 1} reads") from err
                self.upload_rereads += 1
        raise AssertionError("unreachable")

    def excitation_configure(self, kind: int, f0: float, f1: float, amplitude: float,
                             point: int, duration_s: float, seed: int) -> None:
        """0x2300:1-7."""
        self.write(0x2300, 1, int(kind))
        self.write(0x2300, 2, float(f0))
        self.write(0x2300, 3, float(f1))
        self.write(0x2300, 4, float(amplitude))
        self.write(0x2300, 5, int(point))
        self.write(0x2300, 6, float(duration_s))
        self.write(0x2300, 7, int(seed))

    def excitation_start(self) -> None:
        self.write(0x2300, 8, 1)

    def excitation_stop(self) -> None:
        self.write(0x2300, 8, 0)

    def cycles_run(self) -> int:
        """0x2400:1 communication cycles executed."""
        return int(self.read(0x2400, 1))


def decode_state(sw: int) -> State402:
    """CiA 402 state from a statusword; ProtocolError for a pattern that is no state."""
    st = state_from_statusword(sw)
    if st is None:
        raise ProtocolError(f"statusword 0x{sw:04X} encodes no CiA 402 state")
    return st
