"""The feature modules of the drive node: each serves a group of objects of
:mod:`protocol.od` (read and write handlers registered with the node) and reacts to the
node's events (:class:`~.base.Feature` hooks).

======================  ==============================================================
:mod:`.communication`   NMT and heartbeat producer / consumer, SYNC, EMCY (0x1001,
                        0x1003, 0x1005, 0x1016, 0x1017, 0x1019)
:mod:`.pdo`             RPDOs and TPDOs (0x1400-0x1BFF)
:mod:`.device_control`  CiA 402 state machine, controlword, statusword, monitors,
                        abort connection 0x6007, software limits 0x607D
:mod:`.modes`           the interface of a mode of operation; one module per mode:
                        :mod:`.profile_position`, :mod:`.cyclic_position`
:mod:`.controller`      staged / active controller set and commit (0x2100-0x2106)
:mod:`.recorder`        trace recorder (0x2200, 0x2201)
:mod:`.excitation`      excitation generator (0x2300)
:mod:`.plant`           plant and loop (0x2000-0x2010)
:mod:`.persistence`     store / restore (0x1010, 0x1011)
:mod:`.statistics`      counters (0x2400)
======================  ==============================================================
"""
