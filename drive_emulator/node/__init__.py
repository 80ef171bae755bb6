"""The CANopen (CiA 301 / CiA 402) device around the servo loop.

Pure parts (frames in, frames out, time as an argument):

* :mod:`.sdo` -- :class:`~.sdo.SdoServer` (expedited, segmented, block up/download,
  CiA 301 abort codes) and :class:`~.sdo.SdoAbortError`;
* :mod:`.cia402` -- the power drive state machine as a transition table;
* :mod:`.device` -- :class:`~.device.DriveNode`: the object-dictionary store with
  per-object read/write handlers, frame dispatch and the node's life cycle;
* :mod:`.features` -- the feature modules that register those handlers: NMT,
  heartbeat, SYNC, EMCY, PDOs, CiA 402 device control and its modes, controller set,
  recorder, excitation, plant, store/restore, statistics;
* :mod:`.drive_port` -- the seam to :class:`drive_emulator.sim.drive.ServoDrive`.

Edges: :mod:`.store` (the store file, atomic write-then-rename) and :mod:`.runner`
(python-can, echo filter, the real-time pacer). The object dictionary itself is data in
:mod:`protocol.od`.
"""
