"""The Zenoh face of the drives on a bus.

The public API (what code outside :mod:`tuner.service` uses, e.g. the pytest plugin
:mod:`drive_emulator.testing`): the service and its configuration, the Zenoh session
settings and the telemetry decoder. The modules below are the service's own.
"""
from tuner.service.link import SyncSettings
from tuner.service.service import ServiceConfig, TunerService, decode_telemetry
from tuner.service.zconfig import ZenohSettings

__all__ = ["ServiceConfig", "SyncSettings", "TunerService", "ZenohSettings",
           "decode_telemetry"]
