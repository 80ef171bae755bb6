"""DriveClient's retries of transfers that lost frames can spoil (a real drive on the
virtual bus, the SDO layer made to fail on purpose)."""
from __future__ import annotations

import pytest


@pytest.mark.bus
def test_a_write_whose_length_a_lost_segment_cut_is_retried():
    """On a lossy bus a segmented download can reach the drive short (0x06070013): the
    client retries the write; a length abort on every attempt is the drive's abort, not
    a timeout."""
    import canopen
    from protocol.errors import SdoAbortError
    from protocol.od import SdoAbort
    from test_master_inprocess import Bench, lens_node
    from tuner.master.client import DriveClient

    b = Bench([lens_node()])
    try:
        c = DriveClient(b.net, 5, retries=3)
        real = c.sdo.download
        left = {"n": 1}

        def short_once(index, sub, data, *a, **k):
            if left["n"]:
                left["n"] -= 1
                raise canopen.SdoAbortedError(SdoAbort.LENGTH_TOO_LOW)
            return real(index, sub, data, *a, **k)

        c.sdo.download = short_once
        c.write(0x6072, 0, 900)
        assert c.transfer_retries == 1 and int(c.read(0x6072)) == 900

        def always_short(index, sub, data, *a, **k):
            raise canopen.SdoAbortedError(SdoAbort.LENGTH_TOO_LOW)

        c.sdo.download = always_short
        with pytest.raises(SdoAbortError) as ei:
            c.write(0x6072, 0, 800)
        assert ei.value.code == SdoAbort.LENGTH_TOO_LOW
        c.close()
    finally:
        b.close()
