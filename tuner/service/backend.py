"""The ``tune`` queryable's backend: the master's commissioning workflow on the service's bus.

:func:`options_from_request` maps a :class:`~protocol.schemas.TuneRequest` onto
:class:`tuner.commissioning.options.CommissionOptions`; :func:`result_record` turns a
:class:`~tuner.commissioning.records.CommissionResult` into the reply body with
``verified`` and the ``events`` (commit, rollback, store) the service publishes;
:func:`master_backend` runs :func:`tuner.master.commission.commission` on the service's
``canopen.Network``: the job leases its cycles from the service's bus clock (the one
SYNC producer of the bus), so jobs on other drives of the bus run at the same time. The
workflow's detailed progress (each wait for cycles in pieces, with simulated and wall
time) becomes the job's ``running`` records, so a remote progress bar moves as
``tuner commission``'s does.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Mapping

from protocol.schemas import TuneRequest

if TYPE_CHECKING:  # pragma: no cover
    from tuner.commissioning.options import CommissionOptions
    from tuner.commissioning.records import CommissionResult
    from tuner.service.jobs import TuneBackend
    from tuner.service.link import BusLoop


def options_from_request(request: TuneRequest) -> "CommissionOptions":
    """The commissioning options of a remote request: the master's own mapping
    (:func:`tuner.commissioning.options.options_from_request`)."""
    from tuner.commissioning.options import options_from_request as _master_options

    return _master_options(request)


def result_record(result: "CommissionResult") -> dict[str, Any]:
    """Reply body of a finished job: the result's dict plus ``verified`` and ``events``,
    and ``lines`` (:func:`tuner.commissioning.records.plot_lines`: the FRF, the fit's
    poles and zeros, the moves), which the service takes out of the job record and
    answers on the drive's ``ident`` queryable."""
    from tuner.commissioning.records import plot_lines

    d = result.to_dict()
    events: list[dict[str, Any]] = []
    committed = d.get("committed")
    if committed is not None:
        events.append({"kind": "commit", "message": f"set {committed['set_id']} committed",
                       "detail": committed})
    active = d.get("active")
    previous = d.get("previous")
    if result.status in ("rejected", "failed") and committed is not None \
            and active is not None:
        if active["crc32"] != committed["crc32"]:
            # the new set was active and the previous one is back
            events.append({"kind": "rollback", "message": result.reason,
                           "detail": {"active": active, "rolled_back": committed}})
        elif previous is None or not previous.get("values"):
            # no set to go back to: the policy for a drive without a previous set
            events.append({"kind": "unverified",
                           "message": "no previous set: the new set stays active "
                                      "unverified, not stored, drive disabled",
                           "detail": {"active": active}})
    d["set_verified"] = bool(result.accepted) if active is not None else None
    if result.stored:
        events.append({"kind": "store", "message": "stored (0x1010 save)",
                       "detail": {"active": d.get("active")}})
    d["verified"] = bool(result.accepted)
    d["events"] = events
    d["lines"] = plot_lines(result)       # kept by the service for its ``ident`` query
    return d


def detail_message(what: str, d: Mapping[str, Any]) -> str:
    """The ``message`` of a job record made of the master's detailed progress: what the
    step waits for, the cycles run of those asked, the step's simulated and wall time."""
    cycles = f" {d['done']}/{d['total']} cycles," if "done" in d and "total" in d else ""
    return (f"{what}:{cycles} {float(d.get('sim_s', 0.0)):.3f} s simulated, "
            f"{float(d.get('wall_s', 0.0)):.1f} s wall in the step")


def master_backend(loop: "BusLoop") -> "TuneBackend":
    """A backend that runs the master's ``commission`` on ``loop``'s network (its cycles
    from the loop's bus clock)."""
    from tuner.master.commission import commission
    from tuner.service.jobs import JobProgress

    def run(node: int, request: TuneRequest,
            progress: Callable[[str, str, Mapping[str, Any]], None]) -> Mapping[str, Any]:
        opts = options_from_request(request)
        done = JobProgress()

        def on_step(step: str, msg: str) -> None:
            progress(step, msg, {"fraction": done.update(step, None, msg.startswith("done"))})

        def on_detail(step: str, what: str, d: Mapping[str, Any]) -> None:
            progress(step, detail_message(what, d),
                     {"fraction": done.update(step, d.get("fraction")),
                      "sim_s": d.get("job_sim_s", 0.0)})

        res = commission(loop.network, node, opts, progress=on_step,
                         on_progress=on_detail, clock=loop.clock)
        return result_record(res)

    return run
