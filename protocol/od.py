"""The servotwin drive's CANopen object dictionary, as data, and its enums (defined once).

Everything a CANopen master needs to know about an emulated drive lives here: indices,
subindices, data types, access, value ranges, defaults (node-id relative where CiA 301
says so), PDO mappability and whether ``0x1010`` "save" persists the entry. The EDS file
``protocol/servotwin.eds`` is generated from this table by :func:`generate_eds` and
committed; a test checks that the two agree and that ``canopen.import_od`` reads it.

Profiles: CiA 301 (communication) and CiA 402 (drives): profile position (1),
profile velocity (3), interpolated position (7, linear), cyclic synchronous position
(8), velocity (9) and torque (10);
software position limits 0x607D, max torque 0x6072 and max motor speed 0x6080.
Device type ``0x1000 = 0x00020192`` (CiA 402, servo drive).

Manufacturer objects (0x2000-0x5FFF) -- each is documented in its :class:`ODObject`
``doc`` and in the EDS comments:

======  =========================================================================
0x2000  plant: catalog name, variant, names of the physical parameters
0x2001  physical parameters of the SIMULATED plant (REAL64 array, names in 0x2000:3;
        writable only when not operation enabled; a write rebuilds the simulated
        plant, the declared model 0x2002 stays the nominal catalog model)
0x2002  declared plant model (DOMAIN, JSON ``servotwin.plant/1``, see codecs)
0x2010  loop: sample period, delay, controller structure, cycle ratio, ...
0x2100  staged controller set (REAL64 array, entry i = parameter i of 0x2101)
0x2101  controller parameter names (comma separated, order of 0x2100/0x2104)
0x2102  commit (write the new set id: validate the whole staged set, swap it in)
0x2103  active set: id, CRC-32, number of entries
0x2104  active controller set (REAL64 array, read back)
0x2105  following error actual, INTEGER16 saturated (fits TPDO1 with 0x6041+0x6064)
0x2106  staged set, packed (DOMAIN: n little-endian REAL64, one segmented transfer)
0x2110  the velocity loop's set, the same objects as 0x2100-0x2106 at 0x2110-0x2116
        (staged, names, commit, active id, active set, packed; no 0x2115)
0x2200  recorder: signals, length, decimation, trigger, control, state, count
0x2201  recorder data (DOMAIN, header + samples, see codecs)
0x2300  excitation generator: type, band, amplitude, injection point, duration,...
0x2400  statistics: cycles run, overruns, SDO aborts sent, SYNC/RPDO/TPDO counts,
        the bus load of the configuration (:mod:`protocol.busload`), frames delayed
======  =========================================================================

Fault reactions: heartbeat consumer 0x1016 (EMCY 0x8130) and the abort connection
option code 0x6007 (also applied on NMT STOP while enabled), software position limits
0x607D and a runaway / non-finite loop state (FAULT, EMCY 0x8500 /
0x6100), a corrupt store (defaults, EMCY 0x6310).

Units on the bus: positions in increments (``0x2010:7`` increments per plant output
unit), velocities in increments/s (0x6080 too: the emulated axes include a linear one,
so not rpm), accelerations in increments/s^2, torques in thousandths of the rated torque
0x6076, times as CiA 301/402 say (ms, or 100 us for the TPDO inhibit time).
"""
from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass, field
from typing import Any, Iterable, Iterator, Mapping

from protocol import __version__
from protocol.errors import ConfigError

# ---------------------------------------------------------------- transport defaults
#: The project's fixed loopback bus for ``udp_multicast`` (IPv4 administrative scope;
#: works on a host without a network). Tests use their own group/port each.
DEFAULT_UDP_GROUP = "239.74.163.12"
DEFAULT_UDP_PORT = 43114

DEVICE_TYPE = 0x00020192
VENDOR_ID = 0x5E570001  # "servotwin" (not a CiA-assigned vendor id)
PRODUCT_CODE = 0x00000402
REVISION = 0x00010000
MAX_PARAMS = 32          # capacity of 0x2100 / 0x2104
MAX_PLANT_PARAMS = 16    # capacity of 0x2001
ERROR_HISTORY = 8        # depth of 0x1003
HEARTBEAT_CONSUMERS = 4  # entries of 0x1016
SAVE_SIGNATURE = 0x65766173   # "save" little-endian (CiA 301 0x1010)
LOAD_SIGNATURE = 0x64616F6C   # "load" little-endian (CiA 301 0x1011)


# ----------------------------------------------------------------------- enums
class DataType(enum.IntEnum):
    """CiA 301 data type indices."""

    BOOLEAN = 0x01
    INTEGER8 = 0x02
    INTEGER16 = 0x03
    INTEGER32 = 0x04
    UNSIGNED8 = 0x05
    UNSIGNED16 = 0x06
    UNSIGNED32 = 0x07
    REAL32 = 0x08
    VISIBLE_STRING = 0x09
    OCTET_STRING = 0x0A
    DOMAIN = 0x0F
    REAL64 = 0x11
    INTEGER64 = 0x15
    UNSIGNED64 = 0x1B


class Access(str, enum.Enum):
    """Access types as written in an EDS."""

    RO = "ro"
    WO = "wo"
    RW = "rw"
    CONST = "const"

    @property
    def readable(self) -> bool:
        return self is not Access.WO

    @property
    def writable(self) -> bool:
        return self in (Access.WO, Access.RW)


class ObjectType(enum.IntEnum):
    VAR = 7
    ARRAY = 8
    RECORD = 9


class NmtState(enum.IntEnum):
    """NMT states as carried by heartbeat / boot-up frames."""

    INITIALISING = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class NmtCommand(enum.IntEnum):
    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class FunctionCode(enum.IntEnum):
    """Pre-defined connection set: COB-ID = function code + node id.

    SYNC and EMCY share function code 0x080 (SYNC is 0x080 itself, EMCY 0x080 + node
    id), so ``EMCY`` is an alias of ``SYNC`` in this enum; compare by value.
    """

    NMT = 0x000
    SYNC = 0x080
    EMCY = 0x080  # alias of SYNC (same function code)
    TPDO1 = 0x180
    RPDO1 = 0x200
    TPDO2 = 0x280
    RPDO2 = 0x300
    TPDO3 = 0x380
    RPDO3 = 0x400
    TPDO4 = 0x480
    RPDO4 = 0x500
    SDO_TX = 0x580
    SDO_RX = 0x600
    HEARTBEAT = 0x700


class State402(enum.IntEnum):
    """CiA 402 power drive system states."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


class Command402(enum.IntEnum):
    """Device control commands decoded from the controlword (CiA 402 table)."""

    SHUTDOWN = 1
    SWITCH_ON = 2              # also "disable operation" from operation enabled
    ENABLE_OPERATION = 3       # "switch on + enable operation"
    DISABLE_VOLTAGE = 4
    QUICK_STOP = 5
    FAULT_RESET = 6


class Controlword(enum.IntFlag):
    """Bits of 0x6040."""

    SWITCH_ON = 0x0001
    ENABLE_VOLTAGE = 0x0002
    QUICK_STOP = 0x0004          # active low: 0 requests a quick stop
    ENABLE_OPERATION = 0x0008
    NEW_SETPOINT = 0x0010        # PP: rising edge latches 0x607A
    ENABLE_IP = 0x0010           # IP: enable interpolation (level)
    HOMING_START = 0x0010        # HM: rising edge starts homing, falling interrupts it
    CHANGE_SET_IMMEDIATELY = 0x0020
    RELATIVE = 0x0040            # PP: target relative to the current demand
    FAULT_RESET = 0x0080         # rising edge
    HALT = 0x0100


class Statusword(enum.IntFlag):
    """Bits of 0x6041."""

    READY_TO_SWITCH_ON = 0x0001
    SWITCHED_ON = 0x0002
    OPERATION_ENABLED = 0x0004
    FAULT = 0x0008
    VOLTAGE_ENABLED = 0x0010
    QUICK_STOP = 0x0020          # active low: 0 while a quick stop is active
    SWITCH_ON_DISABLED = 0x0040
    WARNING = 0x0080
    REMOTE = 0x0200
    TARGET_REACHED = 0x0400
    INTERNAL_LIMIT = 0x0800
    SETPOINT_ACK = 0x1000        # PP: set-point acknowledge; CSx: follows the command
    SPEED_ZERO = 0x1000          # PV: |velocity| below 0x606F for 0x6070
    IP_ACTIVE = 0x1000           # IP: interpolation active
    HOMING_ATTAINED = 0x1000     # HM: homing attained
    FOLLOWING_ERROR = 0x2000
    HOMING_ERROR = 0x2000        # HM: homing error


#: Statusword state bits (mask 0x6F) per state (CiA 402 table; bit 4 voltage enabled
#: is added where the "power" is on).
STATE_BITS: Mapping[State402, int] = {
    State402.NOT_READY_TO_SWITCH_ON: 0x00,
    State402.SWITCH_ON_DISABLED: 0x40,
    State402.READY_TO_SWITCH_ON: 0x21 | 0x10,
    State402.SWITCHED_ON: 0x23 | 0x10,
    State402.OPERATION_ENABLED: 0x27 | 0x10,
    State402.QUICK_STOP_ACTIVE: 0x07 | 0x10,
    State402.FAULT_REACTION_ACTIVE: 0x0F | 0x10,
    State402.FAULT: 0x08,
}


def state_from_statusword(sw: int) -> State402 | None:
    """The CiA 402 state a statusword shows (masks 0x4F / 0x6F of the profile), or None
    for a bit pattern that encodes no state. The one decoder of both sides."""
    for st, bits in STATE_BITS.items():
        mask = 0x4F if st in (State402.NOT_READY_TO_SWITCH_ON, State402.SWITCH_ON_DISABLED,
                              State402.FAULT, State402.FAULT_REACTION_ACTIVE) else 0x6F
        if sw & mask == bits & mask:
            return st
    return None


class ModeOfOperation(enum.IntEnum):
    """0x6060 / 0x6061 values this drive supports (and NO_MODE)."""

    NO_MODE = 0
    PROFILE_POSITION = 1
    PROFILE_VELOCITY = 3
    HOMING = 6
    INTERPOLATED_POSITION = 7
    CYCLIC_SYNC_POSITION = 8
    CYCLIC_SYNC_VELOCITY = 9
    CYCLIC_SYNC_TORQUE = 10

    @property
    def supported_bit(self) -> int:
        """The bit of 0x6502 that shows this mode (CiA 402: bit ``code - 1``)."""
        return 1 << (int(self) - 1) if self > 0 else 0


#: 0x6502 supported drive modes: one bit per mode of :class:`ModeOfOperation`.
SUPPORTED_MODES = sum(m.supported_bit for m in ModeOfOperation)


class StopOption(enum.IntEnum):
    """How a stop decelerates: the values of 0x605D halt; 0x605A quick stop uses them
    (then switch on disabled) and 5-8 as 1-4 staying in QUICK STOP ACTIVE."""

    DISABLE = 0                    # disable drive function: the motor coasts
    SLOW_DOWN_RAMP = 1             # profile deceleration 0x6084
    QUICK_STOP_RAMP = 2            # quick stop deceleration 0x6085
    CURRENT_LIMIT = 3              # the deceleration the max torque 0x6072 gives
    VOLTAGE_LIMIT = 4              # as the current limit (the drive has no electrical model)


#: 0x6098 homing methods this drive runs (0x60E3 lists them): 1 negative limit switch
#: then the index pulse, 2 positive limit switch then the index pulse, 17 / 18 the
#: negative / positive limit switch alone, 35 / 37 the current position is home.
HOMING_METHODS: tuple[int, ...] = (1, 2, 17, 18, 35, 37)


class EmcyCode(enum.IntEnum):
    """Emergency error codes (CiA 301 / CiA 402) this drive produces."""

    ERROR_RESET = 0x0000
    GENERIC = 0x1000
    SOFTWARE_INTERNAL = 0x6100    # a non-finite state in the servo loop
    PARAMETERS_LOST = 0x6310      # corrupt store: booted with defaults
    PARAMETER_ERROR = 0x6320      # enable refused: no controller set (0x2102 first)
    COMMUNICATION = 0x8100        # NMT STOP while enabled (abort connection, 0x6007)
    CAN_OVERRUN = 0x8110
    HEARTBEAT = 0x8130            # heartbeat consumer (0x1016) timeout
    PDO_LENGTH = 0x8210           # RPDO not processed: shorter than its mapping
    PDO_LENGTH_EXCEEDED = 0x8220  # RPDO longer than its mapping
    SYNC_LENGTH = 0x8240          # SYNC not processed: its length does not match 0x1019
    POSITION_CONTROL = 0x8500     # runaway: position or velocity out of range, 0x607D
    FOLLOWING_ERROR = 0x8611
    CONTROL_OVERRUN = 0x6010      # real-time pacer could not keep up (software reset class)


class ErrorRegister(enum.IntFlag):
    """Bits of 0x1001."""

    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    DEVICE_PROFILE = 0x20
    MANUFACTURER = 0x80


class SdoAbort(enum.IntEnum):
    """SDO abort codes (CiA 301 table 22)."""

    TOGGLE_BIT = 0x05030000
    TIMEOUT = 0x05040000
    COMMAND_SPECIFIER = 0x05040001
    INVALID_BLOCK_SIZE = 0x05040002
    INVALID_SEQUENCE = 0x05040003
    CRC_ERROR = 0x05040004
    OUT_OF_MEMORY = 0x05040005
    UNSUPPORTED_ACCESS = 0x06010000
    WRITE_ONLY = 0x06010001          # attempt to read a write-only object
    READ_ONLY = 0x06010002           # attempt to write a read-only object
    NO_OBJECT = 0x06020000
    NOT_MAPPABLE = 0x06040041
    PDO_LENGTH = 0x06040042
    INCOMPATIBLE = 0x06040043
    LENGTH_MISMATCH = 0x06070010
    LENGTH_TOO_HIGH = 0x06070012
    LENGTH_TOO_LOW = 0x06070013
    NO_SUBINDEX = 0x06090011
    INVALID_VALUE = 0x06090030       # value range of parameter exceeded
    VALUE_TOO_HIGH = 0x06090031
    VALUE_TOO_LOW = 0x06090032
    GENERAL = 0x08000000
    CANNOT_STORE = 0x08000020        # data cannot be transferred/stored to the application
    CANNOT_STORE_LOCAL = 0x08000021  # ... because of local control
    DEVICE_STATE = 0x08000022        # ... because of the present device state
    NO_DATA = 0x08000024


#: the drive's own recorder signals (0x2200:1 names them); the paddle adds ``u_p``
RECORDER_DRIVE_SIGNALS = ("reference", "position", "error", "command", "plant_input",
                          "excitation", "velocity", "velocity_reference", "u_p")


def plant_output_signal(name: str) -> str:
    """The recorder signal of a plant output named ``name``: the name itself, or
    ``plant_<name>`` when a drive signal has it (a plant whose output is called
    "position" must not hide the drive's feedback "position", which carries the
    encoder's quantisation and noise)."""
    return f"plant_{name}" if name in RECORDER_DRIVE_SIGNALS else name


class RecorderTrigger(enum.IntEnum):
    """0x2200:4."""

    NOW = 0
    MOVE = 1
    EXCITATION = 2


class RecorderState(enum.IntEnum):
    """0x2200:6."""

    IDLE = 0
    ARMED = 1
    RECORDING = 2
    DONE = 3


class ExcitationKind(enum.IntEnum):
    """0x2300:1."""

    OFF = 0
    CHIRP = 1
    MULTISINE = 2


class InjectionPoint(enum.IntEnum):
    """0x2300:5."""

    TORQUE = 0
    REFERENCE = 1


# ----------------------------------------------------------- names of the objects
class Index(enum.IntEnum):
    """The object indices of this drive, named once (the table below and the node use
    these names). A PDO's objects are ``<base> + n - 1`` for PDO n = 1..4."""

    # CiA 301 communication profile
    DEVICE_TYPE = 0x1000
    ERROR_REGISTER = 0x1001
    ERROR_FIELD = 0x1003                 # pre-defined error field (EMCY history)
    SYNC_COB_ID = 0x1005
    COMMUNICATION_CYCLE = 0x1006
    DEVICE_NAME = 0x1008
    HARDWARE_VERSION = 0x1009
    SOFTWARE_VERSION = 0x100A
    STORE_PARAMETERS = 0x1010
    RESTORE_DEFAULTS = 0x1011
    EMCY_COB_ID = 0x1014
    HEARTBEAT_CONSUMER = 0x1016          # consumer heartbeat time
    HEARTBEAT_TIME = 0x1017              # producer heartbeat time
    IDENTITY = 0x1018
    SYNC_OVERFLOW = 0x1019               # synchronous counter overflow value
    SDO_SERVER = 0x1200
    RPDO_COMMUNICATION = 0x1400
    RPDO_MAPPING = 0x1600
    TPDO_COMMUNICATION = 0x1800
    TPDO_MAPPING = 0x1A00
    # manufacturer objects
    PLANT = 0x2000
    PLANT_PARAMETERS = 0x2001
    PLANT_MODEL = 0x2002
    LOOP = 0x2010
    STAGED_SET = 0x2100
    PARAMETER_NAMES = 0x2101
    COMMIT = 0x2102
    ACTIVE_SET_ID = 0x2103
    ACTIVE_SET = 0x2104
    FOLLOWING_ERROR_16 = 0x2105
    STAGED_SET_PACKED = 0x2106
    VELOCITY_STAGED_SET = 0x2110         # the velocity loop's set: 0x2100 + 0x10
    VELOCITY_PARAMETER_NAMES = 0x2111
    VELOCITY_COMMIT = 0x2112
    VELOCITY_ACTIVE_SET_ID = 0x2113
    VELOCITY_ACTIVE_SET = 0x2114
    VELOCITY_STAGED_SET_PACKED = 0x2116
    RECORDER = 0x2200
    RECORDER_DATA = 0x2201
    EXCITATION = 0x2300
    STATISTICS = 0x2400
    # CiA 402 drive profile
    ABORT_CONNECTION = 0x6007            # abort connection option code
    ERROR_CODE = 0x603F
    CONTROLWORD = 0x6040
    STATUSWORD = 0x6041
    QUICK_STOP_OPTION = 0x605A
    SHUTDOWN_OPTION = 0x605B
    DISABLE_OPERATION_OPTION = 0x605C
    HALT_OPTION = 0x605D
    FAULT_REACTION_OPTION = 0x605E
    MODES_OF_OPERATION = 0x6060
    MODES_DISPLAY = 0x6061
    POSITION_DEMAND = 0x6062
    POSITION_ACTUAL = 0x6064
    FOLLOWING_ERROR_WINDOW = 0x6065
    FOLLOWING_ERROR_TIMEOUT = 0x6066
    POSITION_WINDOW = 0x6067
    POSITION_WINDOW_TIME = 0x6068
    VELOCITY_DEMAND = 0x606B
    VELOCITY_ACTUAL = 0x606C
    VELOCITY_WINDOW = 0x606D
    VELOCITY_WINDOW_TIME = 0x606E
    VELOCITY_THRESHOLD = 0x606F
    VELOCITY_THRESHOLD_TIME = 0x6070
    TARGET_TORQUE = 0x6071
    MAX_TORQUE = 0x6072
    TORQUE_DEMAND = 0x6074
    RATED_TORQUE = 0x6076
    TORQUE_ACTUAL = 0x6077
    TARGET_POSITION = 0x607A
    POSITION_RANGE_LIMIT = 0x607B
    HOME_OFFSET = 0x607C
    SOFTWARE_POSITION_LIMIT = 0x607D
    MAX_MOTOR_SPEED = 0x6080
    PROFILE_VELOCITY = 0x6081
    PROFILE_ACCELERATION = 0x6083
    PROFILE_DECELERATION = 0x6084
    QUICK_STOP_DECELERATION = 0x6085
    HOMING_METHOD = 0x6098
    HOMING_SPEEDS = 0x6099
    HOMING_ACCELERATION = 0x609A
    VELOCITY_OFFSET = 0x60B1
    TORQUE_OFFSET = 0x60B2
    INTERPOLATION_DATA = 0x60C1
    INTERPOLATION_PERIOD = 0x60C2
    SUPPORTED_HOMING_METHODS = 0x60E3
    FOLLOWING_ERROR_ACTUAL = 0x60F4
    DIGITAL_INPUTS = 0x60FD
    TARGET_VELOCITY = 0x60FF
    SUPPORTED_MODES = 0x6502


#: Number of RPDOs and of TPDOs.
PDO_COUNT = 4


class Loop(str, enum.Enum):
    """The servo loops of the drive: each has its own controller set."""

    POSITION = "position"      # PP, CSP
    VELOCITY = "velocity"      # PV, CSV on an integrating plant
    TORQUE = "torque"          # CST: the torque demand goes to the plant, no set


@dataclass(frozen=True)
class ControllerObjects:
    """The objects of one loop's controller set (the position loop's at 0x2100, the
    velocity loop's 0x10 above)."""

    staged: int
    names: int
    commit: int
    active_id: int
    active: int
    packed: int


#: The controller set objects of each loop that has a set.
CONTROLLER_OBJECTS: Mapping[Loop, ControllerObjects] = {
    Loop.POSITION: ControllerObjects(0x2100, 0x2101, 0x2102, 0x2103, 0x2104, 0x2106),
    Loop.VELOCITY: ControllerObjects(0x2110, 0x2111, 0x2112, 0x2113, 0x2114, 0x2116),
}


class PdoComm(enum.IntEnum):
    """Sub-indices of a PDO communication parameter (0x14xx / 0x18xx)."""

    COB_ID = 1
    TRANSMISSION_TYPE = 2
    INHIBIT_TIME = 3
    EVENT_TIMER = 5
    SYNC_START = 6


class PlantSub(enum.IntEnum):
    """Sub-indices of 0x2000."""

    NAME = 1
    VARIANT = 2
    PARAMETER_NAMES = 3


class LoopSub(enum.IntEnum):
    """Sub-indices of 0x2010."""

    SAMPLE_PERIOD = 1
    DELAY = 2
    STRUCTURE = 3
    CYCLE_RATIO = 4
    CYCLE = 5
    MODE = 6
    INCREMENTS_PER_UNIT = 7
    STRUCTURE_NAME = 8
    VELOCITY_STRUCTURE = 9
    VELOCITY_STRUCTURE_NAME = 10


class ActiveSetSub(enum.IntEnum):
    """Sub-indices of 0x2103."""

    SET_ID = 1
    CRC32 = 2
    COUNT = 3


class RecorderSub(enum.IntEnum):
    """Sub-indices of 0x2200."""

    SIGNALS = 1
    LENGTH = 2
    DECIMATION = 3
    TRIGGER = 4
    CONTROL = 5
    STATE = 6
    CAPTURED = 7


class ExcitationSub(enum.IntEnum):
    """Sub-indices of 0x2300."""

    TYPE = 1
    START_FREQUENCY = 2
    END_FREQUENCY = 3
    AMPLITUDE = 4
    INJECTION_POINT = 5
    DURATION = 6
    SEED = 7
    CONTROL = 8
    ACTIVE = 9


class Statistic(enum.IntEnum):
    """Sub-indices of 0x2400 (the counters)."""

    CYCLES = 1
    OVERRUNS = 2
    SDO_ABORTS = 3
    SYNC = 4
    RPDO = 5
    TPDO = 6
    SAMPLES = 7
    BUS_BITS = 8            # bits/s of this drive's configured frames (without SYNC)
    SYNC_BITS = 9           # bits/s of the SYNC it consumes
    BITRATE = 10            # of the bus the load is computed for [bit/s]
    BUS_LOAD = 11           # (BUS_BITS + SYNC_BITS) / BITRATE [0.01 %]
    FRAMES_DELAYED = 12     # frames held back to keep the bus within its bitrate


class CobId(enum.IntEnum):
    """Bits of a COB-ID entry (0x1005, 0x1014, 0x14xx:1, 0x18xx:1) above the CAN id
    (an IntEnum, not an IntFlag: masks on the frame path stay plain int operations)."""

    INVALID = 0x80000000          # PDO: not valid; EMCY: not produced
    NO_RTR = 0x40000000           # PDO: no remote request; SYNC: this node generates SYNC
    EXTENDED = 0x20000000         # 29-bit CAN identifier


#: The 11-bit CAN identifier in a COB-ID entry.
CAN_ID_MASK = 0x7FF

#: CAN identifiers no configurable COB-ID may use (CiA 301, restricted CAN-IDs): NMT,
#: the node-id ranges of the pre-defined SYNC/EMCY (1-127) and TPDO1 (0x101-0x180),
#: the SDO, LSS and NMT error control ranges. SYNC 0x080, the EMCY range 0x081-0x0FF and
#: TIME 0x100 are not restricted.
RESTRICTED_CAN_IDS: tuple[range, ...] = (
    range(0x000, 0x001), range(0x001, 0x080), range(0x101, 0x181), range(0x581, 0x600),
    range(0x601, 0x680), range(0x6E0, 0x700), range(0x701, 0x780), range(0x780, 0x800))


def is_restricted_can_id(can_id: int) -> bool:
    """Whether an 11-bit CAN identifier is in the CiA 301 restricted set."""
    return any(can_id in r for r in RESTRICTED_CAN_IDS)

#: CiA 301 areas of the object dictionary: [first, end) indices the resets restore
#: (reset communication the communication area, reset node both).
COMMUNICATION_AREA = (0x1000, 0x2000)
APPLICATION_AREA = (0x2000, 0x10000)
#: 0x6065 following error window value that switches the monitor off
FOLLOWING_ERROR_OFF = 0xFFFFFFFF


# ------------------------------------------------------------- value encoding
_STRUCTS: Mapping[DataType, struct.Struct] = {
    DataType.BOOLEAN: struct.Struct("<?"),
    DataType.INTEGER8: struct.Struct("<b"),
    DataType.INTEGER16: struct.Struct("<h"),
    DataType.INTEGER32: struct.Struct("<i"),
    DataType.INTEGER64: struct.Struct("<q"),
    DataType.UNSIGNED8: struct.Struct("<B"),
    DataType.UNSIGNED16: struct.Struct("<H"),
    DataType.UNSIGNED32: struct.Struct("<I"),
    DataType.UNSIGNED64: struct.Struct("<Q"),
    DataType.REAL32: struct.Struct("<f"),
    DataType.REAL64: struct.Struct("<d"),
}
_INT_LIMITS: Mapping[DataType, tuple[int, int]] = {
    DataType.BOOLEAN: (0, 1),
    DataType.INTEGER8: (-(1 << 7), (1 << 7) - 1),
    DataType.INTEGER16: (-(1 << 15), (1 << 15) - 1),
    DataType.INTEGER32: (-(1 << 31), (1 << 31) - 1),
    DataType.INTEGER64: (-(1 << 63), (1 << 63) - 1),
    DataType.UNSIGNED8: (0, (1 << 8) - 1),
    DataType.UNSIGNED16: (0, (1 << 16) - 1),
    DataType.UNSIGNED32: (0, (1 << 32) - 1),
    DataType.UNSIGNED64: (0, (1 << 64) - 1),
}
VARIABLE_SIZE = (DataType.VISIBLE_STRING, DataType.OCTET_STRING, DataType.DOMAIN)


def type_size(dt: DataType) -> int | None:
    """Size in bytes of a fixed-size type, None for strings and domains."""
    s = _STRUCTS.get(dt)
    return s.size if s is not None else None


def encode_value(dt: DataType, value: Any) -> bytes:
    """Encode ``value`` as CiA 301 type ``dt`` (little endian).

    Raises
    ------
    ConfigError
        When the value does not fit the type.
    """
    if dt in VARIABLE_SIZE:
        if isinstance(value, str):
            return value.encode("utf-8") if dt is not DataType.VISIBLE_STRING \
                else value.encode("latin-1", errors="replace")
        return bytes(value)
    s = _STRUCTS[dt]
    if dt in _INT_LIMITS:
        lo, hi = _INT_LIMITS[dt]
        iv = int(value)
        if not lo <= iv <= hi:
            raise ConfigError(f"value {value!r} does not fit {dt.name} [{lo}, {hi}]")
        return s.pack(bool(iv) if dt is DataType.BOOLEAN else iv)
    return s.pack(float(value))


def decode_value(dt: DataType, data: bytes) -> Any:
    """Decode bytes of type ``dt``; the length must be exact for fixed-size types."""
    if dt is DataType.VISIBLE_STRING:
        return bytes(data).decode("latin-1")
    if dt in VARIABLE_SIZE:
        return bytes(data)
    s = _STRUCTS[dt]
    if len(data) != s.size:
        raise ConfigError(f"{dt.name} needs {s.size} bytes, got {len(data)}")
    v = s.unpack(bytes(data))[0]
    return int(v) if dt is DataType.BOOLEAN else v


# ----------------------------------------------------------------- the table
@dataclass(frozen=True)
class Entry:
    """One addressable variable (index, subindex) of the object dictionary.

    Parameters
    ----------
    index, subindex : int
        Address.
    name : str
        ParameterName in the EDS.
    data_type : DataType
    access : Access
    default : int | float | str | bytes
        Power-on value (before the store file is applied). For entries with
        ``node_offset`` the value is ``default + node_id``.
    low, high : float | None
        Inclusive value range checked on every write (SDO and RPDO).
    pdo : bool
        PDO mappable.
    persist : bool
        Saved by 0x1010 and restored at power-on / reset.
    node_offset : bool
        Default is relative to the node id (``$NODEID+default`` in the EDS).
    doc : str
        What it means, with units.
    """

    index: int
    subindex: int
    name: str
    data_type: DataType
    access: Access
    default: Any = 0
    low: float | None = None
    high: float | None = None
    pdo: bool = False
    persist: bool = False
    node_offset: bool = False
    doc: str = ""

    @property
    def size(self) -> int | None:
        return type_size(self.data_type)

    @property
    def bits(self) -> int:
        s = self.size
        return 8 * s if s is not None else 0

    def default_for(self, node_id: int) -> Any:
        return self.default + node_id if self.node_offset else self.default

    def check_range(self, value: Any) -> SdoAbort | None:
        """The abort code for a value outside [low, high] (or not finite), else None."""
        if self.data_type in VARIABLE_SIZE:
            return None
        if isinstance(value, float) and not math.isfinite(value):
            return SdoAbort.INVALID_VALUE
        if self.high is not None and value > self.high:
            return SdoAbort.VALUE_TOO_HIGH
        if self.low is not None and value < self.low:
            return SdoAbort.VALUE_TOO_LOW
        return None


@dataclass(frozen=True)
class ODObject:
    """One index: a VAR (its entry at subindex 0), an ARRAY or a RECORD."""

    index: int
    name: str
    object_type: ObjectType
    entries: tuple[Entry, ...]
    doc: str = ""

    def entry(self, subindex: int) -> Entry | None:
        for e in self.entries:
            if e.subindex == subindex:
                return e
        return None


@dataclass(frozen=True)
class ObjectDictionary:
    """The whole dictionary; lookups by (index, subindex)."""

    objects: tuple[ODObject, ...]
    _by_index: Mapping[int, ODObject] = field(init=False, repr=False, compare=False)
    _by_key: Mapping[tuple[int, int], Entry] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        by_index = {o.index: o for o in self.objects}
        if len(by_index) != len(self.objects):
            raise ConfigError("duplicate index in the object dictionary")
        object.__setattr__(self, "_by_index", by_index)
        object.__setattr__(self, "_by_key", {(e.index, e.subindex): e
                                             for o in self.objects for e in o.entries})

    def __contains__(self, index: object) -> bool:
        return index in self._by_index

    def object(self, index: int) -> ODObject | None:
        return self._by_index.get(index)

    def entry(self, index: int, subindex: int) -> Entry | None:
        return self._by_key.get((index, subindex))

    def lookup(self, index: int, subindex: int) -> Entry | SdoAbort:
        """The entry, or the abort code for a missing object (0x06020000) / subindex."""
        e = self._by_key.get((index, subindex))
        if e is not None:
            return e
        return SdoAbort.NO_SUBINDEX if index in self._by_index else SdoAbort.NO_OBJECT

    def entries(self) -> Iterator[Entry]:
        for o in self.objects:
            yield from o.entries


# --------------------------------------------------------------- builders
T = DataType
RO, WO, RW, CONST = Access.RO, Access.WO, Access.RW, Access.CONST
IX = Index


def _var(index: int, name: str, dt: DataType, access: Access, default: Any = 0,
         doc: str = "", **kw: Any) -> ODObject:
    return ODObject(index, name, ObjectType.VAR,
                    (Entry(index, 0, name, dt, access, default, doc=doc, **kw),), doc)


def _count(index: int, n: int, access: Access = RO, low: int = 0) -> Entry:
    return Entry(index, 0, "Highest sub-index supported", T.UNSIGNED8, access, n,
                 low=low, high=n)


def _record(index: int, name: str, subs: Iterable[Entry], doc: str = "",
            object_type: ObjectType = ObjectType.RECORD) -> ODObject:
    subs = tuple(subs)
    return ODObject(index, name, object_type, (_count(index, max(e.subindex for e in subs)),)
                    + subs, doc)


def _e(index: int, sub: int, name: str, dt: DataType, access: Access, default: Any = 0,
       doc: str = "", **kw: Any) -> Entry:
    return Entry(index, sub, name, dt, access, default, doc=doc, **kw)


def _rpdo(n: int, cob: int, valid: bool, mapping: tuple[int, ...]) -> tuple[ODObject, ...]:
    ci, mi = IX.RPDO_COMMUNICATION + n - 1, IX.RPDO_MAPPING + n - 1
    com = _record(ci, f"RPDO {n} communication parameter", (
        _e(ci, 1, "COB-ID used by RPDO", T.UNSIGNED32, RW, cob | (0 if valid else CobId.INVALID),
           node_offset=True, persist=True,
           doc="bit 31 = PDO not valid; bits 0-10 CAN id"),
        _e(ci, 2, "Transmission type", T.UNSIGNED8, RW, 255, persist=True,
           doc="0-240: applied at the next SYNC; 254/255: applied on reception"),
    ), doc=f"RPDO {n}: COB-ID and transmission type")
    maps = _pdo_map(mi, f"RPDO {n} mapping parameter", mapping)
    return com, maps


def _tpdo(n: int, cob: int, valid: bool, mapping: tuple[int, ...], trans: int = 1
          ) -> tuple[ODObject, ...]:
    ci, mi = IX.TPDO_COMMUNICATION + n - 1, IX.TPDO_MAPPING + n - 1
    com = _record(ci, f"TPDO {n} communication parameter", (
        _e(ci, 1, "COB-ID used by TPDO", T.UNSIGNED32, RW, cob | (0 if valid else CobId.INVALID),
           node_offset=True, persist=True,
           doc="bit 31 = PDO not valid; bit 30 = no RTR (0: a remote request on the "
               "CAN id is answered with the PDO); bits 0-10 CAN id, not a restricted one"),
        _e(ci, 2, "Transmission type", T.UNSIGNED8, RW, trans, persist=True,
           doc="0: acyclic synchronous; 1-240: every n-th SYNC; 252: sampled at SYNC, sent "
               "on remote request; 253: sent on remote request; 254/255: event driven"),
        _e(ci, 3, "Inhibit time", T.UNSIGNED16, RW, 0, persist=True,
           doc="minimum time between two event-driven TPDOs [100 us]; written only while "
               "the PDO is not valid"),
        _e(ci, 5, "Event timer", T.UNSIGNED16, RW, 0, persist=True,
           doc="event-driven TPDO period, 0 = off [ms]"),
        _e(ci, 6, "SYNC start value", T.UNSIGNED8, RW, 0, high=240, persist=True,
           doc="SYNC counter value at which the first synchronous TPDO goes out (0 = any); "
               "written only while the PDO is not valid"),
    ), doc=f"TPDO {n}: COB-ID, transmission type, inhibit and event timers")
    maps = _pdo_map(mi, f"TPDO {n} mapping parameter", mapping)
    return com, maps


def _pdo_map(index: int, name: str, mapping: tuple[int, ...]) -> ODObject:
    subs = [Entry(index, 0, "Number of mapped application objects", T.UNSIGNED8, RW,
                  len(mapping), low=0, high=8, persist=True)]
    for i in range(1, 9):
        subs.append(_e(index, i, f"Application object {i}", T.UNSIGNED32, RW,
                       mapping[i - 1] if i <= len(mapping) else 0, persist=True,
                       doc="index << 16 | subindex << 8 | length in bits"))
    return ODObject(index, name, ObjectType.RECORD, tuple(subs),
                    "PDO mapping; change per CiA 301: invalidate the PDO, sub0 = 0, write "
                    "the entries, sub0 = n, validate the PDO")


def pdo_mapping(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry (0x16xx / 0x1Axx value): index, subindex, length in bits."""
    return (index << 16) | (subindex << 8) | bits


def _array_real64(index: int, name: str, n: int, access: Access, doc: str,
                  persist: bool = False) -> ODObject:
    subs = [Entry(index, 0, "Number of entries", T.UNSIGNED8, RO, 0, high=n)]
    for i in range(1, n + 1):
        subs.append(_e(index, i, f"{name} {i}", T.REAL64, access, 0.0, persist=persist))
    return ODObject(index, name, ObjectType.ARRAY, tuple(subs), doc)


def _controller_objects(loop: Loop) -> tuple[ODObject, ...]:
    """Staged set, names, commit, active id, active set and packed set of ``loop``."""
    o = CONTROLLER_OBJECTS[loop]
    which = "" if loop is Loop.POSITION else "Velocity "
    lw = loop.value
    return (
        _array_real64(o.staged, f"{which}Staged controller parameter", MAX_PARAMS, RW,
                      f"staged {lw} loop set: write entries (or 0x{o.packed:04X} at once), "
                      f"then commit 0x{o.commit:04X}"),
        _var(o.names, f"{which}Controller parameter names", T.VISIBLE_STRING, RO, "",
             f"comma separated names of the entries of 0x{o.staged:04X} / "
             f"0x{o.active:04X}"),
        _var(o.commit, f"{which}Commit staged set", T.UNSIGNED32, RW, 0,
             doc="write the new set id (>= 1, 0 is refused with 0x06090032): the whole "
                 f"staged {lw} loop set is validated (finite, closed loop stable on 0x2002"
                 + (", the declared plant integrates" if loop is Loop.VELOCITY else "")
                 + ") and swapped in between two samples. Aborts: 0x06090030 value not "
                   "finite / out of range, 0x08000020 unstable or rejected, 0x08000022 "
                   "device state (fault reaction, profile move running). Reads the id of "
                   "the last commit."),
        _record(o.active_id, f"{which}Active controller set", (
            _e(o.active_id, 1, "Set id", T.UNSIGNED32, RO, 0, pdo=True,
               doc="id given at the last successful commit (0 = power-on defaults)"),
            _e(o.active_id, 2, "CRC-32", T.UNSIGNED32, RO, 0, pdo=True,
               doc="CRC-32 (zlib) of the packed REAL64 values of the active set"),
            _e(o.active_id, 3, "Number of parameters", T.UNSIGNED8, RO, 0),
        ), doc=f"identity of the active {lw} loop set"),
        _array_real64(o.active, f"{which}Active controller parameter", MAX_PARAMS, RO,
                      f"active {lw} loop set, read back (same order as "
                      f"0x{o.names:04X})"),
        _var(o.packed, f"{which}Staged set packed", T.DOMAIN, RW, b"",
             f"the whole staged {lw} loop set as n little-endian REAL64 (n = "
             f"0x{o.staged:04X}:0), one transfer"),
    )


def _build() -> ObjectDictionary:
    objs: list[ODObject] = []
    add = objs.append
    # ------------------------------------------------------------ CiA 301
    add(_var(IX.DEVICE_TYPE, "Device type", T.UNSIGNED32, RO, DEVICE_TYPE,
             "CiA 402 servo drive: 0x00020192"))
    add(_var(IX.ERROR_REGISTER, "Error register",
             T.UNSIGNED8, RO, 0, "bit 0 generic, 4 communication, "
             "5 device profile, 7 manufacturer", pdo=True))
    hist = [Entry(IX.ERROR_FIELD, 0, "Number of errors", T.UNSIGNED8, RW, 0,
                  doc="number of entries in the history; write 0 to clear it (any other "
                      "value is refused with 0x06090030)")]
    for i in range(1, ERROR_HISTORY + 1):
        hist.append(_e(IX.ERROR_FIELD, i, f"Standard error field {i}", T.UNSIGNED32, RO, 0,
                       doc="bits 0-15 EMCY code, 16-31 manufacturer info; 1 = newest"))
    add(ODObject(IX.ERROR_FIELD, "Pre-defined error field", ObjectType.ARRAY, tuple(hist),
                 "EMCY history, newest first"))
    add(_var(IX.SYNC_COB_ID, "COB-ID SYNC message", T.UNSIGNED32, RW, 0x80, persist=True,
             doc="CAN id of the SYNC this node consumes"))
    add(_var(IX.COMMUNICATION_CYCLE, "Communication cycle period",
             T.UNSIGNED32, RW, 0, persist=True,
             doc="expected SYNC period [us], 0 = not monitored (informational)"))
    add(_var(IX.DEVICE_NAME, "Manufacturer device name", T.VISIBLE_STRING, CONST,
             "servotwin drive"))
    add(_var(IX.HARDWARE_VERSION, "Manufacturer hardware version",
             T.VISIBLE_STRING, CONST, "emulated"))
    add(_var(IX.SOFTWARE_VERSION, "Manufacturer software version",
             T.VISIBLE_STRING, CONST, __version__))
    add(_record(IX.STORE_PARAMETERS, "Store parameters", (
        _e(IX.STORE_PARAMETERS, 1, "Save all parameters", T.UNSIGNED32, RW, 1,
           doc="write 0x65766173 ('save') to store atomically; reads 1 (saves on command)"),
    ), doc="0x1010:1 'save' writes the persistent entries and the active controller set "
           "to the store file (write then rename)", object_type=ObjectType.ARRAY))
    add(_record(IX.RESTORE_DEFAULTS, "Restore default parameters", (
        _e(IX.RESTORE_DEFAULTS, 1, "Restore all default parameters", T.UNSIGNED32, RW, 1,
           doc="write 0x64616F6C ('load'): defaults become valid at the next reset"),
    ), doc="0x1011:1 'load' drops the store; defaults apply after reset node",
        object_type=ObjectType.ARRAY))
    add(_var(IX.EMCY_COB_ID, "COB-ID EMCY", T.UNSIGNED32, RO, 0x80, node_offset=True,
             doc="CAN id of this node's EMCY frames"))
    consumers = [_count(IX.HEARTBEAT_CONSUMER, HEARTBEAT_CONSUMERS)]
    for i in range(1, HEARTBEAT_CONSUMERS + 1):
        consumers.append(_e(IX.HEARTBEAT_CONSUMER, i, f"Consumer heartbeat time {i}",
                            T.UNSIGNED32, RW, 0, persist=True,
                            doc="bits 16-23 node id, bits 0-15 heartbeat time [ms] of a node "
                                "to monitor (0 = entry unused); monitoring starts at that "
                                "node's first heartbeat; a timeout sends EMCY 0x8130 and "
                                "applies 0x6007"))
    add(ODObject(IX.HEARTBEAT_CONSUMER, "Consumer heartbeat time", ObjectType.ARRAY,
                 tuple(consumers), "heartbeat consumer: the nodes this drive monitors "
                                   "(its master), one node id per entry"))
    add(_var(IX.HEARTBEAT_TIME, "Producer heartbeat time", T.UNSIGNED16, RW, 1000, persist=True,
             doc="heartbeat period [ms], 0 = off"))
    add(_record(IX.IDENTITY, "Identity object", (
        _e(IX.IDENTITY, 1, "Vendor-ID", T.UNSIGNED32, RO, VENDOR_ID),
        _e(IX.IDENTITY, 2, "Product code", T.UNSIGNED32, RO, PRODUCT_CODE),
        _e(IX.IDENTITY, 3, "Revision number", T.UNSIGNED32, RO, REVISION),
        _e(IX.IDENTITY, 4, "Serial number", T.UNSIGNED32, RO, 0, node_offset=True),
    ), doc="identity; serial number = node id"))
    add(_var(IX.SYNC_OVERFLOW, "Synchronous counter overflow value", T.UNSIGNED8, RW, 0, high=240,
             persist=True, doc="0: SYNC without counter (0 data bytes), 2-240: counter wraps "
                               "at this value (1 data byte), 1 is reserved. Written only while "
                               "0x1006 = 0. A SYNC of the other length is not processed and "
                               "sends EMCY 0x8240"))
    add(_record(IX.SDO_SERVER, "SDO server parameter", (
        _e(IX.SDO_SERVER, 1, "COB-ID client to server (rx)", T.UNSIGNED32, RO, 0x600,
           node_offset=True),
        _e(IX.SDO_SERVER, 2, "COB-ID server to client (tx)", T.UNSIGNED32, RO, 0x580,
           node_offset=True),
    ), doc="default SDO channel"))
    # PDOs (default mappings)
    objs.extend(_rpdo(1, FunctionCode.RPDO1, True, (pdo_mapping(IX.CONTROLWORD, 0, 16),
                                       pdo_mapping(IX.TARGET_POSITION, 0, 32))))
    objs.extend(_rpdo(2, FunctionCode.RPDO2, True, (pdo_mapping(IX.MODES_OF_OPERATION, 0, 8),)))
    objs.extend(_rpdo(3, FunctionCode.RPDO3, False, (pdo_mapping(IX.PROFILE_VELOCITY, 0, 32),
                                        pdo_mapping(IX.PROFILE_ACCELERATION, 0, 32))))
    objs.extend(_rpdo(4, FunctionCode.RPDO4, False, ()))
    objs.extend(_tpdo(1, FunctionCode.TPDO1, True, (pdo_mapping(IX.STATUSWORD, 0, 16),
                                       pdo_mapping(IX.POSITION_ACTUAL, 0, 32),
                                       pdo_mapping(IX.FOLLOWING_ERROR_16, 0, 16))))
    objs.extend(_tpdo(2, FunctionCode.TPDO2, True, (pdo_mapping(IX.FOLLOWING_ERROR_ACTUAL, 0, 32),
                                       pdo_mapping(IX.VELOCITY_ACTUAL, 0, 32))))
    objs.extend(_tpdo(3, FunctionCode.TPDO3, True, (pdo_mapping(IX.MODES_DISPLAY, 0, 8),
                                       pdo_mapping(IX.POSITION_DEMAND, 0, 32),
                                       pdo_mapping(IX.TORQUE_DEMAND, 0, 16))))
    objs.extend(_tpdo(4, FunctionCode.TPDO4, False, (), trans=255))
    objs.sort(key=lambda o: o.index)
    # ---------------------------------------------------- manufacturer
    add(_record(IX.PLANT, "Plant", (
        _e(IX.PLANT, 1, "Plant name", T.VISIBLE_STRING, RO, "",
           doc="catalog name of the simulated plant (lens, arm-onemass, sec23, arm, ...)"),
        _e(IX.PLANT, 2, "Plant variant", T.VISIBLE_STRING, RO, "", doc="catalog variant"),
        _e(IX.PLANT, 3, "Physical parameter names", T.VISIBLE_STRING, RO, "",
           doc="comma separated, the order of 0x2001"),
    ), doc="the simulated plant: catalog name, variant, parameter names"))
    plant = [Entry(IX.PLANT_PARAMETERS, 0, "Number of entries", T.UNSIGNED8, RO, 0,
                   high=MAX_PLANT_PARAMS)]
    for i in range(1, MAX_PLANT_PARAMS + 1):
        plant.append(_e(IX.PLANT_PARAMETERS, i, f"Physical parameter {i}", T.REAL64, RW, 0.0,
                        persist=True, doc="SI units of the catalog; writable when not "
                                          "operation enabled (device state abort otherwise)"))
    add(ODObject(IX.PLANT_PARAMETERS, "Plant physical parameters", ObjectType.ARRAY, tuple(plant),
                 "physical parameters of the simulated plant (names in 0x2000:3); "
                 "a write rebuilds the simulated plant (a perturbation); the declared "
                 "model 0x2002 stays the nominal one"))
    add(_var(IX.PLANT_MODEL, "Declared plant model", T.DOMAIN, RO, b"",
             "nominal model the drive declares, JSON servotwin.plant/1 (codecs)"))
    add(_record(IX.LOOP, "Loop", (
        _e(IX.LOOP, 1, "Sample period", T.REAL64, RO, 0.0, doc="servo sample period Ts [s]"),
        _e(IX.LOOP, 2, "Delay", T.UNSIGNED16, RO, 0, doc="computation delay [samples]"),
        _e(IX.LOOP, 3, "Controller structure", T.UNSIGNED8, RO, 0,
           doc="1 LPP (Kpz(z^2+bz z+cz)/((z-1)(z+az)) + PZC), 2 digital 2DOF PID, 3 SAC"),
        _e(IX.LOOP, 4, "Cycle ratio", T.UNSIGNED16, RO, 1,
           doc="servo samples per communication cycle k"),
        _e(IX.LOOP, 5, "Communication cycle", T.REAL64, RO, 0.0, doc="k * Ts [s]"),
        _e(IX.LOOP, 6, "Mode", T.UNSIGNED8, RO, 0, doc="0 lockstep (SYNC runs a cycle), "
                                                       "1 real time (pacer)"),
        _e(IX.LOOP, 7, "Increments per unit", T.REAL64, RO, 1.0,
           doc="position increments per plant output unit (um, rad, ...)"),
        _e(IX.LOOP, 8, "Controller structure name", T.VISIBLE_STRING, RO, ""),
        _e(IX.LOOP, 9, "Velocity controller structure", T.UNSIGNED8, RO, 0,
           doc="4 velocity PI on the backward-difference velocity (the velocity loop of "
               "PV and CSV, set at 0x2110); 0 where the declared plant's position does "
               "not integrate (its velocity modes run on the position loop)"),
        _e(IX.LOOP, 10, "Velocity controller structure name", T.VISIBLE_STRING, RO, ""),
    ), doc="the digital servo loop: sample period, delay, structures, cycle ratio, "
           "scaling"))
    objs.extend(_controller_objects(Loop.POSITION))
    objs.extend(_controller_objects(Loop.VELOCITY))
    add(_var(IX.FOLLOWING_ERROR_16, "Following error actual 16 bit", T.INTEGER16, RO, 0, pdo=True,
             doc="0x60F4 saturated to INTEGER16 [increments] (fits TPDO1)"))
    add(_record(IX.RECORDER, "Recorder", (
        _e(IX.RECORDER, 1, "Signals", T.VISIBLE_STRING, RW, "reference,position,error,command",
           persist=True, doc="comma separated signal names (reference, position, error, "
                             "command, excitation, plant outputs)"),
        _e(IX.RECORDER, 2, "Length", T.UNSIGNED32, RW, 1000, low=1, high=200000, persist=True,
           doc="samples per signal"),
        _e(IX.RECORDER, 3, "Decimation", T.UNSIGNED16, RW, 1, low=1, persist=True,
           doc="record every n-th servo sample"),
        _e(IX.RECORDER, 4, "Trigger", T.UNSIGNED8, RW, 0, high=2, persist=True,
           doc="0 now, 1 next profile move, 2 excitation start"),
        _e(IX.RECORDER, 5, "Control", T.UNSIGNED8, RW, 0, high=2,
           doc="write 1 to arm, 2 to stop/clear"),
        _e(IX.RECORDER, 6, "State", T.UNSIGNED8, RO, 0, pdo=True,
           doc="0 idle, 1 armed, 2 recording, 3 done"),
        _e(IX.RECORDER, 7, "Samples captured", T.UNSIGNED32, RO, 0, pdo=True),
    ), doc="trace recorder at the loop rate; upload 0x2201 when done"))
    add(_var(IX.RECORDER_DATA, "Recorder data", T.DOMAIN, RO, b"",
             "captured samples: header + REAL64 columns (codecs.RecorderData); "
             "segmented or block upload"))
    add(_record(IX.EXCITATION, "Excitation", (
        _e(IX.EXCITATION, 1, "Type", T.UNSIGNED8, RW, 1, low=1, high=2, persist=True,
           doc="1 chirp, 2 multisine"),
        _e(IX.EXCITATION, 2, "Start frequency", T.REAL64, RW, 1.0, low=0.0, persist=True,
           doc="f0 [Hz]"),
        _e(IX.EXCITATION, 3, "End frequency", T.REAL64, RW, 100.0, low=0.0, persist=True,
           doc="f1 [Hz], below Nyquist"),
        _e(IX.EXCITATION, 4, "Amplitude", T.REAL64, RW, 0.1, low=0.0, persist=True,
           doc="[plant input unit] (torque) or [output unit] (reference)"),
        _e(IX.EXCITATION, 5, "Injection point", T.UNSIGNED8, RW, 0, high=1, persist=True,
           doc="0 torque command, 1 position reference"),
        _e(IX.EXCITATION, 6, "Duration", T.REAL64, RW, 1.0, low=0.0, persist=True, doc="[s]"),
        _e(IX.EXCITATION, 7, "Seed", T.UNSIGNED32, RW, 0, persist=True,
           doc="multisine random phases"),
        _e(IX.EXCITATION, 8, "Control", T.UNSIGNED8, RW, 0, high=1, doc="write 1 start, 0 stop"),
        _e(IX.EXCITATION, 9, "Active", T.UNSIGNED8, RO, 0, pdo=True),
    ), doc="excitation generator (chirp or multisine) injected at torque or reference"))
    add(_record(IX.STATISTICS, "Statistics", (
        _e(IX.STATISTICS, 1, "Cycles run", T.UNSIGNED32, RO, 0, pdo=True,
           doc="communication cycles executed"),
        _e(IX.STATISTICS, 2, "Overruns", T.UNSIGNED32, RO, 0, pdo=True,
           doc="real-time cycles started late by more than one period"),
        _e(IX.STATISTICS, 3, "SDO aborts sent", T.UNSIGNED32, RO, 0, pdo=True),
        _e(IX.STATISTICS, 4, "SYNC received", T.UNSIGNED32, RO, 0, pdo=True),
        _e(IX.STATISTICS, 5, "RPDOs received", T.UNSIGNED32, RO, 0, pdo=True),
        _e(IX.STATISTICS, 6, "TPDOs sent", T.UNSIGNED32, RO, 0, pdo=True),
        _e(IX.STATISTICS, 7, "Servo samples", T.UNSIGNED32, RO, 0, pdo=True,
           doc="servo samples run (mod 2^32)"),
        _e(IX.STATISTICS, 8, "Bus load bits", T.UNSIGNED32, RO, 0,
           doc="bits per second the configured frames of this drive take on the bus (its "
               "TPDOs, the synchronous RPDOs it expects, its heartbeat), worst-case bit "
               "stuffing, without SYNC [bit/s]"),
        _e(IX.STATISTICS, 9, "SYNC bits", T.UNSIGNED32, RO, 0,
           doc="bits per second of the SYNC it consumes (shared by the drives of a bus) "
               "[bit/s]"),
        _e(IX.STATISTICS, 10, "Bitrate", T.UNSIGNED32, RO, 0,
           doc="bitrate of the bus the load is computed for (--bitrate) [bit/s]"),
        _e(IX.STATISTICS, 11, "Bus load", T.UNSIGNED16, RO, 0,
           doc="(sub 8 + sub 9) / sub 10: the load of this drive with its SYNC [0.01 %]"),
        _e(IX.STATISTICS, 12, "Frames delayed", T.UNSIGNED32, RO, 0, pdo=True,
           doc="frames held back so that the bus stays within its bitrate "
               "(--enforce-bitrate)"),
    ), doc="loop and communication statistics, the bus load of the configuration"))
    # ------------------------------------------------------------- CiA 402
    add(_var(IX.ABORT_CONNECTION, "Abort connection option code", T.INTEGER16, RW, 1,
             low=0, high=3, persist=True,
             doc="what the drive does in OPERATION ENABLED when its master is lost (heartbeat "
                 "consumer timeout) or NMT STOP arrives: 0 nothing, 1 fault, 2 disable "
                 "voltage, 3 quick stop"))
    add(_var(IX.ERROR_CODE, "Error code", T.UNSIGNED16, RO, 0, "last EMCY code of a fault",
             pdo=True))
    add(_var(IX.CONTROLWORD, "Controlword", T.UNSIGNED16, RW, 0, "CiA 402 device control",
             pdo=True))
    add(_var(IX.STATUSWORD, "Statusword", T.UNSIGNED16, RO, 0, "CiA 402 device status",
             pdo=True))
    add(_var(IX.QUICK_STOP_OPTION, "Quick stop option code", T.INTEGER16, RW, 2, low=0,
             high=8, persist=True,
             doc="0 disable drive function (the motor coasts); 1 slow down ramp 0x6084, 2 "
                 "quick stop ramp 0x6085, 3 current limit (the deceleration max torque "
                 "0x6072 gives on the declared model), 4 voltage limit (as 3), each then "
                 "switch on disabled once the axis stands (0x606F); 5-8 as 1-4, staying in "
                 "quick stop active"))
    add(_var(IX.SHUTDOWN_OPTION, "Shutdown option code", T.INTEGER16, RW, 0, low=0, high=1,
             persist=True,
             doc="shutdown from operation enabled (transition 8): 0 disable drive function "
                 "at once, 1 slow down ramp 0x6084 first (the state changes once the axis "
                 "stands)"))
    add(_var(IX.DISABLE_OPERATION_OPTION, "Disable operation option code", T.INTEGER16, RW,
             0, low=0, high=1, persist=True,
             doc="disable operation (transition 5): 0 disable drive function at once, 1 "
                 "slow down ramp 0x6084 first (the state changes once the axis stands)"))
    add(_var(IX.HALT_OPTION, "Halt option code", T.INTEGER16, RW, 1, low=1, high=4,
             persist=True,
             doc="controlword bit 8 halt in PP and PV: 1 slow down ramp 0x6084, 2 quick "
                 "stop ramp 0x6085, 3 current limit, 4 voltage limit (as 3); the drive "
                 "stays in operation enabled and holds the axis"))
    add(_var(IX.FAULT_REACTION_OPTION, "Fault reaction option code", T.INTEGER16, RW, 2,
             low=0, high=4, persist=True,
             doc="a fault while the loop is closed: 0 disable drive function at once (the "
                 "motor coasts), 1 slow down ramp 0x6084, 2 quick stop ramp 0x6085, 3 "
                 "current limit, 4 voltage limit (as 3), in FAULT REACTION ACTIVE, then "
                 "FAULT once the axis stands (0x606F); a runaway or a non-finite loop "
                 "state disables at once whatever the code"))
    add(_var(IX.MODES_OF_OPERATION, "Modes of operation", T.INTEGER8, RW, 0, pdo=True,
             doc="0 no mode, 1 profile position, 3 profile velocity, 6 homing, 7 interpolated "
                 "position, 8 / 9 / 10 cyclic "
                 "synchronous position / velocity / torque; a velocity mode without a "
                 "committed velocity loop set is refused with 0x08000022 while enabled"))
    add(_var(IX.MODES_DISPLAY, "Modes of operation display", T.INTEGER8, RO, 0, pdo=True))
    add(_var(IX.POSITION_DEMAND, "Position demand value", T.INTEGER32, RO, 0, pdo=True,
             doc="reference of the servo loop [inc] (velocity modes: the integral of the "
                 "velocity demand)"))
    add(_var(IX.POSITION_ACTUAL, "Position actual value",
             T.INTEGER32, RO, 0, pdo=True, doc="[inc]"))
    add(_var(IX.FOLLOWING_ERROR_WINDOW, "Following error window",
             T.UNSIGNED32, RW, 0xFFFFFFFF, persist=True,
             doc="[inc]; 0xFFFFFFFF switches the monitor off (position modes only)"))
    add(_var(IX.FOLLOWING_ERROR_TIMEOUT, "Following error time out",
             T.UNSIGNED16, RW, 10, persist=True,
             doc="[ms] the error must exceed the window this long to fault"))
    add(_var(IX.POSITION_WINDOW, "Position window", T.UNSIGNED32, RW, 100, persist=True,
             doc="target reached window [inc]"))
    add(_var(IX.POSITION_WINDOW_TIME, "Position window time",
             T.UNSIGNED16, RW, 0, persist=True, doc="[ms]"))
    add(_var(IX.VELOCITY_DEMAND, "Velocity demand value", T.INTEGER32, RO, 0, pdo=True,
             doc="velocity of the demand (the profile or the set-point) [inc/s]"))
    add(_var(IX.VELOCITY_ACTUAL, "Velocity actual value",
             T.INTEGER32, RO, 0, pdo=True, doc="[inc/s], over the last cycle"))
    add(_var(IX.VELOCITY_WINDOW, "Velocity window", T.UNSIGNED16, RW, 1000, persist=True,
             doc="PV target reached: |velocity actual - target velocity| within it [inc/s]"))
    add(_var(IX.VELOCITY_WINDOW_TIME, "Velocity window time", T.UNSIGNED16, RW, 0,
             persist=True, doc="... for this long [ms]"))
    add(_var(IX.VELOCITY_THRESHOLD, "Velocity threshold", T.UNSIGNED16, RW, 100, persist=True,
             doc="PV speed = 0 (statusword bit 12): |velocity actual| within it [inc/s]"))
    add(_var(IX.VELOCITY_THRESHOLD_TIME, "Velocity threshold time", T.UNSIGNED16, RW, 0,
             persist=True, doc="... for this long [ms]"))
    add(_var(IX.TARGET_TORQUE, "Target torque", T.INTEGER16, RW, 0, pdo=True,
             doc="CST: torque demand each cycle [0.1 % of 0x6076]"))
    add(_var(IX.MAX_TORQUE, "Max torque", T.UNSIGNED16, RW, 32767, persist=True, pdo=True,
             doc="the torque command of every mode is limited to it [0.1 % of 0x6076] "
                 "(statusword bit 11 while it limits)"))
    add(_var(IX.TORQUE_DEMAND, "Torque demand", T.INTEGER16, RO, 0, pdo=True,
             doc="torque command of the servo loop (after saturation) in thousandths of "
                 "the motor rated torque 0x6076, saturated to INTEGER16"))
    add(_var(IX.RATED_TORQUE, "Motor rated torque", T.UNSIGNED32, RW, 1000, low=1, persist=True,
             doc="[milli plant-input units]: 1000 = 1 A for the lens, 1 cmd for the arm"))
    add(_var(IX.TORQUE_ACTUAL, "Torque actual value", T.INTEGER16, RO, 0, pdo=True,
             doc="the torque reaching the plant (after the computation delay) [0.1 % of "
                 "0x6076]; the current loop is ideal"))
    add(_var(IX.TARGET_POSITION, "Target position", T.INTEGER32, RW, 0, pdo=True,
             doc="PP: latched on the new set-point edge; CSP: reference each cycle [inc]"))
    add(_record(IX.POSITION_RANGE_LIMIT, "Position range limit", (
        _e(IX.POSITION_RANGE_LIMIT, 1, "Min position range limit", T.INTEGER32, RW,
           -(1 << 31), persist=True, doc="[inc]"),
        _e(IX.POSITION_RANGE_LIMIT, 2, "Max position range limit", T.INTEGER32, RW,
           (1 << 31) - 1, persist=True, doc="[inc]"),
    ), doc="a modulo axis: narrower than INTEGER32, the position values (0x6062, 0x6064) "
           "wrap in [min, max] and every position target is taken modulo max - min + 1 "
           "and reached the shortest way (statusword bit 11 while a target was "
           "outside); only with the software position limits 0x607D off, min < max",
        object_type=ObjectType.ARRAY))
    add(_var(IX.HOME_OFFSET, "Home offset", T.INTEGER32, RW, 0, persist=True, pdo=True,
             doc="the position actual value 0x6064 at the home position after homing "
                 "[inc]"))
    add(_record(IX.SOFTWARE_POSITION_LIMIT, "Software position limit", (
        _e(IX.SOFTWARE_POSITION_LIMIT, 1, "Min position limit", T.INTEGER32, RW, -(1 << 31),
           persist=True, doc="[inc]; the actual position below it faults (EMCY 0x8500)"),
        _e(IX.SOFTWARE_POSITION_LIMIT, 2, "Max position limit", T.INTEGER32, RW,
           (1 << 31) - 1, persist=True,
           doc="[inc]; the actual position above it faults (EMCY 0x8500)"),
    ), doc="software position limits, min <= max", object_type=ObjectType.ARRAY))
    add(_var(IX.MAX_MOTOR_SPEED, "Max motor speed", T.UNSIGNED32, RW, 0x7FFFFFFF,
             persist=True, doc="velocity demands of every mode are limited to it [inc/s] "
                               "(statusword bit 11 while it limits)"))
    add(_var(IX.PROFILE_VELOCITY, "Profile velocity", T.UNSIGNED32, RW, 100000, low=1, pdo=True,
             persist=True, doc="PP trapezoid cruise velocity [inc/s]"))
    add(_var(IX.PROFILE_ACCELERATION, "Profile acceleration",
             T.UNSIGNED32, RW, 10000000, low=1, pdo=True,
             persist=True, doc="PP and PV acceleration [inc/s^2]"))
    add(_var(IX.PROFILE_DECELERATION, "Profile deceleration",
             T.UNSIGNED32, RW, 10000000, low=1, pdo=True,
             persist=True, doc="PP and PV deceleration, and halt (bit 8) [inc/s^2]"))
    add(_var(IX.QUICK_STOP_DECELERATION, "Quick stop deceleration",
             T.UNSIGNED32, RW, 50000000, low=1,
             persist=True, doc="[inc/s^2]"))
    add(_var(IX.HOMING_METHOD, "Homing method", T.INTEGER8, RW, 37, persist=True,
             pdo=True,
             doc="1 negative limit switch then the index pulse, 2 positive limit switch "
                 "then the index pulse, 17 / 18 the negative / positive limit switch, 35 "
                 "/ 37 the current position; another value is refused (0x06090030)"))
    add(_record(IX.HOMING_SPEEDS, "Homing speeds", (
        _e(IX.HOMING_SPEEDS, 1, "Speed during search for switch", T.UNSIGNED32, RW, 100000,
           low=1, persist=True, pdo=True, doc="[inc/s]"),
        _e(IX.HOMING_SPEEDS, 2, "Speed during search for zero", T.UNSIGNED32, RW, 10000,
           low=1, persist=True, pdo=True,
           doc="[inc/s] off the switch, to the index pulse, and to the home position"),
    ), doc="homing speeds", object_type=ObjectType.ARRAY))
    add(_var(IX.HOMING_ACCELERATION, "Homing acceleration", T.UNSIGNED32, RW, 10000000,
             low=1, persist=True, pdo=True,
             doc="every speed change of homing, and its halt (bit 8) [inc/s^2]"))
    add(_var(IX.VELOCITY_OFFSET, "Velocity offset", T.INTEGER32, RW, 0, pdo=True,
             doc="CSV: added to the target velocity; CSP: the position demand moves at it "
                 "between two set-points [inc/s]"))
    add(_var(IX.TORQUE_OFFSET, "Torque offset", T.INTEGER16, RW, 0, pdo=True,
             doc="CSP, CSV, CST: added to the torque command (feedforward) [0.1 % of "
                 "0x6076]"))
    add(_record(IX.INTERPOLATION_DATA, "Interpolation data record", (
        _e(IX.INTERPOLATION_DATA, 1, "Interpolation data 1", T.INTEGER32, RW, 0, pdo=True,
           doc="IP: the next position set-point [inc], taken at each SYNC while "
               "controlword bit 4 is set and reached linearly in the interpolation "
               "period 0x60C2; limited to 0x607D"),
    ), doc="interpolated position set-point", object_type=ObjectType.ARRAY))
    add(_record(IX.INTERPOLATION_PERIOD, "Interpolation time period", (
        _e(IX.INTERPOLATION_PERIOD, 1, "Interpolation time period value", T.UNSIGNED8, RW,
           1, low=1, persist=True),
        _e(IX.INTERPOLATION_PERIOD, 2, "Interpolation time index", T.INTEGER8, RW, -3,
           low=-6, high=0, persist=True, doc="period = value x 10^index s"),
    ), doc="IP interpolation period (normally the SYNC period)"))
    add(_record(IX.SUPPORTED_HOMING_METHODS, "Supported homing methods", tuple(
        _e(IX.SUPPORTED_HOMING_METHODS, i, f"Homing method {i}", T.INTEGER8, CONST, m)
        for i, m in enumerate(HOMING_METHODS, 1)),
        doc="the values 0x6098 takes", object_type=ObjectType.ARRAY))
    add(_var(IX.FOLLOWING_ERROR_ACTUAL, "Following error actual value",
             T.INTEGER32, RO, 0, pdo=True,
             doc="position demand - position actual [inc]"))
    add(_var(IX.DIGITAL_INPUTS, "Digital inputs", T.UNSIGNED32, RO, 0, pdo=True,
             doc="bit 0 negative limit switch, bit 1 positive limit switch (the axis "
                 "switches of the drive configuration)"))
    add(_var(IX.TARGET_VELOCITY, "Target velocity", T.INTEGER32, RW, 0, pdo=True,
             doc="PV: the ramp target; CSV: the velocity demand each cycle [inc/s]"))
    add(_var(IX.SUPPORTED_MODES, "Supported drive modes", T.UNSIGNED32, RO, SUPPORTED_MODES,
             "bit (mode - 1) for each mode of 0x6060"))
    objs.sort(key=lambda o: o.index)
    return ObjectDictionary(tuple(objs))


#: The servotwin drive's object dictionary.
OD: ObjectDictionary = _build()

M = ModeOfOperation
#: The objects each mode of operation uses besides the device control (0x6040, 0x6041,
#: 0x6060, 0x6061, the option codes 0x605A-0x605E, 0x6085, 0x6072, 0x607B, 0x607D):
#: set-points and parameters first, then the values it shows. The EDS comments and the README
#: carry this table (:func:`mode_object_table`).
MODE_OBJECTS: Mapping[ModeOfOperation, tuple[int, ...]] = {
    M.PROFILE_POSITION: (IX.TARGET_POSITION, IX.PROFILE_VELOCITY, IX.PROFILE_ACCELERATION,
                         IX.PROFILE_DECELERATION, IX.POSITION_WINDOW,
                         IX.POSITION_WINDOW_TIME, IX.FOLLOWING_ERROR_WINDOW,
                         IX.POSITION_DEMAND, IX.POSITION_ACTUAL, IX.FOLLOWING_ERROR_ACTUAL),
    M.PROFILE_VELOCITY: (IX.VELOCITY_STAGED_SET, IX.TARGET_VELOCITY,
                         IX.PROFILE_ACCELERATION, IX.PROFILE_DECELERATION,
                         IX.MAX_MOTOR_SPEED, IX.VELOCITY_WINDOW,
                         IX.VELOCITY_WINDOW_TIME, IX.VELOCITY_THRESHOLD,
                         IX.VELOCITY_THRESHOLD_TIME, IX.VELOCITY_DEMAND,
                         IX.VELOCITY_ACTUAL),
    M.HOMING: (IX.HOMING_METHOD, IX.HOMING_SPEEDS, IX.HOMING_ACCELERATION, IX.HOME_OFFSET,
               IX.SUPPORTED_HOMING_METHODS, IX.DIGITAL_INPUTS, IX.POSITION_DEMAND,
               IX.POSITION_ACTUAL),
    M.INTERPOLATED_POSITION: (IX.INTERPOLATION_DATA, IX.INTERPOLATION_PERIOD,
                              IX.FOLLOWING_ERROR_WINDOW, IX.POSITION_DEMAND,
                              IX.POSITION_ACTUAL, IX.FOLLOWING_ERROR_ACTUAL),
    M.CYCLIC_SYNC_POSITION: (IX.TARGET_POSITION, IX.VELOCITY_OFFSET, IX.TORQUE_OFFSET,
                             IX.FOLLOWING_ERROR_WINDOW, IX.POSITION_DEMAND,
                             IX.POSITION_ACTUAL, IX.FOLLOWING_ERROR_ACTUAL),
    M.CYCLIC_SYNC_VELOCITY: (IX.VELOCITY_STAGED_SET, IX.TARGET_VELOCITY, IX.VELOCITY_OFFSET,
                             IX.TORQUE_OFFSET, IX.MAX_MOTOR_SPEED, IX.VELOCITY_DEMAND,
                             IX.VELOCITY_ACTUAL),
    M.CYCLIC_SYNC_TORQUE: (IX.TARGET_TORQUE, IX.TORQUE_OFFSET, IX.TORQUE_DEMAND,
                           IX.TORQUE_ACTUAL, IX.VELOCITY_ACTUAL),
}
del M

#: Short names of the modes in the table.
MODE_LABELS: Mapping[ModeOfOperation, str] = {
    ModeOfOperation.PROFILE_POSITION: "PP", ModeOfOperation.PROFILE_VELOCITY: "PV",
    ModeOfOperation.HOMING: "HM",
    ModeOfOperation.INTERPOLATED_POSITION: "IP",
    ModeOfOperation.CYCLIC_SYNC_POSITION: "CSP", ModeOfOperation.CYCLIC_SYNC_VELOCITY: "CSV",
    ModeOfOperation.CYCLIC_SYNC_TORQUE: "CST"}


def mode_object_table(od: ObjectDictionary = OD) -> list[tuple[str, ...]]:
    """The mode x object table: a header row (``object``, then the mode labels with
    their 0x6060 value) and one row per object of :data:`MODE_OBJECTS` in index order
    (``0xIIII name``, then ``x`` where the mode uses it, else an empty cell)."""
    modes = list(MODE_OBJECTS)
    rows: list[tuple[str, ...]] = [("object",) + tuple(
        f"{MODE_LABELS[m]} ({int(m)})" for m in modes)]
    for index in sorted({i for objs in MODE_OBJECTS.values() for i in objs}):
        o = od.object(index)
        name = o.name if o is not None else "?"
        rows.append((f"0x{index:04X} {name}",) + tuple(
            "x" if index in MODE_OBJECTS[m] else "" for m in modes))
    return rows


def mode_object_markdown(od: ObjectDictionary = OD) -> str:
    """:func:`mode_object_table` as a Markdown table (the README's)."""
    rows = mode_object_table(od)
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines.extend("| " + " | ".join(r) + " |" for r in rows[1:])
    return "\n".join(lines)


# ------------------------------------------------------------------ EDS
def _eds_value(e: Entry) -> str:
    d = e.default
    if e.data_type in VARIABLE_SIZE:
        if e.data_type is DataType.VISIBLE_STRING:
            return str(d)
        return ""
    if e.data_type in (DataType.REAL32, DataType.REAL64):
        return repr(float(d))
    if e.node_offset:
        return f"$NODEID+0x{int(d):X}"
    return f"0x{int(d):X}" if int(d) >= 0 else str(int(d))


def _eds_limit(e: Entry, v: float) -> str:
    if e.data_type in (DataType.REAL32, DataType.REAL64):
        return repr(float(v))
    return f"0x{int(v):X}" if int(v) >= 0 else str(int(v))


def _eds_entry_lines(e: Entry, section: str) -> list[str]:
    lines = [f"[{section}]", f"ParameterName={e.name}", "ObjectType=0x7",
             f"DataType=0x{int(e.data_type):04X}", f"AccessType={e.access.value}"]
    value = _eds_value(e)
    if e.data_type is not DataType.DOMAIN:
        lines.append(f"DefaultValue={value}")
    if e.low is not None:
        lines.append(f"LowLimit={_eds_limit(e, e.low)}")
    if e.high is not None:
        lines.append(f"HighLimit={_eds_limit(e, e.high)}")
    lines.append(f"PDOMapping={1 if e.pdo else 0}")
    if e.doc:
        lines.append(f"Description={_eds_text(e.doc)}")
    return lines


def _eds_text(text: str) -> str:
    """One EDS line: ';' starts an inline comment in INI readers, so it is replaced."""
    return " ".join(text.replace(";", ",").split())


def generate_eds(od: ObjectDictionary = OD, file_name: str = "servotwin.eds") -> str:
    """The EDS text (CiA 306) of ``od``; pure and deterministic.

    Parameters
    ----------
    od : ObjectDictionary
    file_name : str
        Written into ``[FileInfo]``.
    """
    mandatory = [o for o in od.objects
                 if o.index in (IX.DEVICE_TYPE, IX.ERROR_REGISTER, IX.IDENTITY)]
    optional = [o for o in od.objects
                if (o.index < 0x2000 or o.index >= 0x6000) and o not in mandatory]
    manufacturer = [o for o in od.objects if 0x2000 <= o.index < 0x6000]
    out = [
        "; servotwin drive EDS, generated by protocol.od.generate_eds -- do not edit",
        "[FileInfo]", f"FileName={file_name}", "FileVersion=1", "FileRevision=0",
        "EDSVersion=4.0", "Description=servotwin emulated CiA 402 servo drive",
        "CreatedBy=servotwin", "",
        "[DeviceInfo]", "VendorName=servotwin", f"VendorNumber=0x{VENDOR_ID:08X}",
        "ProductName=servotwin drive", f"ProductNumber=0x{PRODUCT_CODE:08X}",
        f"RevisionNumber=0x{REVISION:08X}", "OrderCode=servotwin-drive",
        "BaudRate_10=1", "BaudRate_20=1", "BaudRate_50=1", "BaudRate_125=1",
        "BaudRate_250=1", "BaudRate_500=1", "BaudRate_800=1", "BaudRate_1000=1",
        "SimpleBootUpMaster=0", "SimpleBootUpSlave=1", "Granularity=8",
        "DynamicChannelsSupported=0", "GroupMessaging=0", "NrOfRxPDO=4", "NrOfTxPDO=4",
        "LSS_Supported=0", "",
        "[DummyUsage]", "Dummy0001=0", "Dummy0002=0", "Dummy0003=0", "Dummy0004=0",
        "Dummy0005=0", "Dummy0006=0", "Dummy0007=0", "",
    ]
    notes = [f"0x{o.index:04X} {o.name}: {_eds_text(o.doc)}" for o in manufacturer]
    table = mode_object_table(od)
    notes.append("Modes of operation x objects (x: the mode uses the object):")
    notes.extend(" | ".join(row) for row in table)
    out.append("[Comments]")
    out.append(f"Lines={len(notes)}")
    out.extend(f"Line{i}={line}" for i, line in enumerate(notes, 1))
    out.append("")
    for title, group in (("MandatoryObjects", mandatory), ("OptionalObjects", optional),
                         ("ManufacturerObjects", manufacturer)):
        out.append(f"[{title}]")
        out.append(f"SupportedObjects={len(group)}")
        for i, o in enumerate(group, 1):
            out.append(f"{i}=0x{o.index:04X}")
        out.append("")
    for o in sorted(od.objects, key=lambda o: o.index):
        if o.object_type is ObjectType.VAR:
            e = o.entries[0]
            out.extend(_eds_entry_lines(e, f"{o.index:04X}"))
            out.append("")
            continue
        out.extend([f"[{o.index:04X}]", f"ParameterName={o.name}",
                    f"ObjectType=0x{int(o.object_type):X}",
                    f"SubNumber={len(o.entries)}"])
        if o.doc:
            out.append(f"Description={_eds_text(o.doc)}")
        out.append("")
        for e in o.entries:
            out.extend(_eds_entry_lines(e, f"{o.index:04X}sub{e.subindex:X}"))
            out.append("")
    return "\n".join(out)
