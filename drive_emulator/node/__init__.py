"""The CANopen (CiA 301 / CiA 402) device around the servo loop.

Pure parts (frames in, frames out, time as an argument):

* :mod:`.sdo` -- :class:`~.sdo.SdoServer` (expedited, segmented, block up/download,
  CiA 301 abort codes) and :class:`~.sdo.SdoAbortError`;
* :mod:`.cia402` -- the power drive state machine as a transition table;
* :mod:`.device` -- :class:`~.device.DriveNode`: NMT, heartbeat, SYNC, PDOs, EMCY,
  store/restore, CiA 402 modes, manufacturer objects around one drive;
* :mod:`.drive_port` -- the seam to :class:`drive_emulator.sim.drive.ServoDrive`.

Edges: :mod:`.store` (the store file, atomic write-then-rename) and :mod:`.runner`
(python-can, echo filter, the real-time pacer). The object dictionary itself is data in
:mod:`protocol.od`.
"""
