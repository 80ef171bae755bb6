"""The commissioning workflow: discover, model, design, predict, write, verify, accept.

:func:`commission` takes one drive on an open ``canopen.Network`` from "booted" to
"tuned, verified and saved" (or leaves its previous set active and says why):

1. discover -- identity 0x1000/0x1018, loop 0x2010, declared model 0x2002, active set;
   the boot-up/heartbeat monitor is armed; the master's heartbeat starts and the drive
   watches it (0x1016, :mod:`tuner.master.supervision`: a tuner that dies mid-run leaves
   the drive to its abort connection option 0x6007, not enabled with an unverified
   set); the job takes its lease of the bus clock (:mod:`tuner.master.clock`: the
   drive's cycle counter mapped to TPDO4);
2. model -- ``declared``, ``identify`` (the drive's multisine at the torque command,
   recorder, block upload, H1/instrument FRF, rational fit) or a given PlantModel;
3. design -- LPP + PZC (tau automatic from the radius), 2DOF PID + PZC, or PFC (descriptor
   method) + SAC with the steady-state offset compensated (:mod:`tuner.commissioning.sac`);
4. predict -- the designed (and the previous) loop on the model, same move (PFC/SAC: the
   steady-state ratio y_p/r, fitting rate and offset ratio of the design);
5. write -- staged set 0x2106, read back, commit 0x2102, id + CRC read back; an abort
   stops with the drive's reason (the active set is unchanged: commit is the switch);
6. verify -- enable (CiA 402), the same move, record, compare with the prediction
   (PFC/SAC: the Sec. 5.4 square wave in CSP, vibratory input u_p and steady-state
   error of theta_1, against the baseline run with the previous set);
7. accept -> store 0x1010; reject -> commit the previous set back and say why;
8. the drive stops watching the master (0x1016 put back), the heartbeat stops;
   the :class:`CommissionResult` (``to_dict()`` for JSON; arrays for the report).

Any failure after the new set became active commits the previous set back before the
error is reported; a reboot of the drive stops at once (the drive restarts with its
stored set, which is read back for the report).

This module is the bus side only: :class:`_Session` runs the shared steps (discover,
model, write, accept, rollback) and one :class:`_Workflow` per method runs the steps
that differ (design, predict, baseline, verify): :class:`_MoveWorkflow` for ``lpp-pzc``
and ``pid-pzc`` (a profile-position move), :class:`_SquareWorkflow` for ``pfc-sac``
(the square wave in CSP), :class:`_VelocityWorkflow` for ``velocity-pi`` (the velocity
loop's set 0x2110, ``loop="velocity"``: a velocity step in PV; the session then writes,
rolls back and reads the velocity loop's set objects). Everything that does no I/O --
options, design, prediction, figures, verdicts, the result record -- is in
:mod:`tuner.commissioning`. A step is a method returning its JSON-able detail;
:meth:`_Session.step` times it, reports it to the progress callback and records it.
"""
from __future__ import annotations

from dataclasses import replace
import math
import time
from typing import Any, Callable, Mapping

import canopen
import numpy as np

from protocol.errors import ConfigError, DesignError, ProtocolError, SdoAbortError, \
    ServotwinError, ServotwinTimeoutError
from protocol.od import (CONTROLLER_OBJECTS, DEVICE_TYPE, ExcitationKind, InjectionPoint,
                         Loop, ModeOfOperation, RecorderState, RecorderTrigger, State402,
                         plant_output_signal)
from protocol.paramset import crc_text
from protocol.plant import PlantModel
from tuner.commissioning.design import STRUCTURE_OF, Design, backed_off, bootstrap_design, \
    controller, method_for_drive
from tuner.design.constrained import MarginConstraints
from tuner.commissioning.measure import NoiseFloor, controller_response, frf_margins, \
    margin_violations, margins_side_by_side, noise_floor, rest_check
from tuner.commissioning.move import MoveRecord, MoveSpec, design_move_set, move_record, \
    move_to_settle, noise_tolerance_pct, predicted_move, scaled_move, verdict, \
    with_profile, within_torque
from tuner.commissioning.checks import Check
from tuner.commissioning.options import CommissionOptions, default_move, default_settle, \
    default_thresholds, ident_attempts, ident_record, rest_window
from tuner.commissioning.quality import model_quality
from tuner.commissioning.records import ActiveSet, CommissionResult, LoopConfig, StepRecord
from tuner.commissioning.sac import SquareRun, check_sac_override, design_pfc_sac, \
    predict_pfc_sac, sac_verdict, square_run, square_wave, vibration_band, \
    zero_antiresonance
from tuner.commissioning.velocity import METHOD as VELOCITY_METHOD
from tuner.commissioning.velocity import WINDOW as VELOCITY_WINDOW
from tuner.commissioning.velocity import VelocityStepRecord, design_velocity_loop, \
    settling_time, velocity_noise_pct, velocity_step_record, velocity_verdict
from tuner.design.excitation_plan import plan_excitation
from tuner.design.velocity_pi import velocity_step
from tuner.design.ident import antiresonances, estimate_frf, estimate_frf_welch, \
    fit_plant_model, model_frf, resonances
from tuner.master.client import DriveClient, DriveRebootedError
from tuner.master.clock import BusClock, ClockLease
from tuner.master.supervision import MasterHeartbeat, MasterWatch

Progress = Callable[[str, str], None]
#: (step, message, detail): detail has ``what``, ``done`` / ``total`` communication
#: cycles (``fraction``), ``sim_s`` and ``wall_s`` of the step so far
DetailedProgress = Callable[[str, str, Mapping[str, Any]], None]
Detail = Mapping[str, Any]
U32_MAX = 0xFFFFFFFF
#: measured loop margins are read on the lines whose coherence reaches this ...
MARGIN_LINE_COHERENCE = 0.5
#: ... unless fewer than this many do (then on every line)
MARGIN_MIN_LINES = 20


# ------------------------------------------------------------------ the session
class _Session:
    """One commissioning run on the bus: the drive client, the SYNC producer, the
    shared steps and the result record they fill (the math is in
    :mod:`tuner.commissioning`)."""

    def __init__(self, network: canopen.Network, node_id: int, opts: CommissionOptions,
                 progress: Progress | None, clock: BusClock,
                 on_progress: DetailedProgress | None = None) -> None:
        self.net = network
        self.bus_clock = clock
        self.opts = opts
        self.progress = progress or (lambda step, msg: None)
        self.on_progress = on_progress
        self.current = ""                     # the step running (for on_progress)
        self._t0, self._s0 = 0.0, 0.0
        self.client = DriveClient(network, node_id, sdo_timeout=opts.sdo_timeout,
                                  retries=opts.retries)
        self.sync: ClockLease | None = None
        self.heartbeat: MasterHeartbeat | None = None
        self.master_watch: MasterWatch | None = None
        self.steps: list[StepRecord] = []
        self.result = CommissionResult(
            node_id=node_id, method=opts.method,
            model_source=opts.model if isinstance(opts.model, str) else "file")
        self.settle_s = 0.0                   # rest disabled before an enable [s]
        self.hold_s = 0.0                     # rest window enabled after a run [s]
        self.floor: NoiseFloor | None = None  # measured at standstill
        self.rest_scale = 1.0                 # move distance: the floor of rest limits
        self.new_id = 0
        self.ident_times: dict[str, Any] = {}
        self._torque_limit: float | None = None
        self._torque_read = False
        # the set commissioned: the position loop's (0x2100-0x2106) or the velocity
        # loop's (0x2110-0x2116, --loop velocity)
        self.objects = CONTROLLER_OBJECTS[Loop.VELOCITY if opts.loop == "velocity"
                                          else Loop.POSITION]

    # -------------------------------------------------------------- helpers
    @property
    def loop(self) -> LoopConfig:
        assert self.result.loop is not None, "discover runs first"
        return self.result.loop

    @property
    def model(self) -> PlantModel:
        assert self.result.model is not None, "the model step runs first"
        return self.result.model

    @property
    def design(self) -> Design:
        assert self.result.design is not None, "the design step runs first"
        return self.result.design

    @property
    def previous(self) -> ActiveSet:
        assert self.result.previous is not None, "discover runs first"
        return self.result.previous

    @property
    def clock(self) -> ClockLease:
        assert self.sync is not None, "discover runs first"
        return self.sync

    def step(self, name: str, fn: Callable[[], Detail | None]) -> None:
        """Run one step: progress ``start`` / ``done``, its wall and simulated time and
        its detail recorded."""
        self.progress(name, "start")
        t0 = time.perf_counter()
        s0 = self.sync.simulated_time if self.sync is not None else 0.0
        self.current, self._t0, self._s0 = name, t0, s0
        detail = fn() or {}
        sim = (self.sync.simulated_time if self.sync is not None else 0.0) - s0
        rec = StepRecord(name, time.perf_counter() - t0, sim, dict(detail))
        self.steps.append(rec)
        self.progress(name, f"done in {rec.wall_s:.2f} s wall, {rec.sim_s:.3f} s simulated")

    def cycles(self, seconds: float) -> int:
        return max(1, int(math.ceil(seconds / self.loop.cycle - 1e-9)))

    def advance(self, n: int, what: str) -> None:
        """``n`` communication cycles, in up to 50 pieces with a progress event each
        (simulated and wall time of the step so far)."""
        if self.on_progress is None or n < 20:
            self.clock.advance(n, what)
            return
        done = 0
        piece = max(1, n // 50)
        while done < n:
            k = min(piece, n - done)
            self.clock.advance(k, what)
            done += k
            self.on_progress(self.current, what, {
                "what": what, "done": done, "total": n, "fraction": done / n,
                "sim_s": self.clock.simulated_time - self._s0,
                "wall_s": time.perf_counter() - self._t0,
                "job_sim_s": self.clock.simulated_time})

    def note(self, what: str) -> None:
        """A progress event without a fraction (an upload, a fit)."""
        if self.on_progress is not None:
            self.on_progress(self.current, what, {
                "what": what, "fraction": None,
                "sim_s": (self.clock.simulated_time if self.sync else 0.0) - self._s0,
                "wall_s": time.perf_counter() - self._t0,
                "job_sim_s": self.clock.simulated_time if self.sync else 0.0})

    def run_until_recorded(self, n_samples: int, what: str) -> None:
        self.advance(int(math.ceil(n_samples / self.loop.cycle_ratio)) + 1, what)
        for _ in range(50):
            if self.client.recorder_state() is RecorderState.DONE:
                return
            self.clock.advance(self.cycles(0.01), what)
        raise ProtocolError(f"drive {self.client.node_id}: recorder not done after the "
                            f"expected {n_samples} samples ({what})")

    def settle(self, what: str) -> None:
        self.client.disable()
        self.clock.advance(self.cycles(self.settle_s), what)

    # -------------------------------------------------------------- measured rest
    def record_now(self, signals: tuple[str, ...], n: int, what: str) -> Any:
        """Record ``n`` samples of ``signals`` from now (the drive as it is)."""
        c = self.client
        c.recorder_configure(signals, n, 1, int(RecorderTrigger.NOW))
        c.recorder_arm()
        self.run_until_recorded(n, what)
        return c.recorder_upload(self.opts.upload_rereads)

    def torque_limit(self) -> float | None:
        """The command limit the runs must respect [plant input unit]: the smaller of
        the drive's max torque 0x6072 x rated torque 0x6076 (0x6072 = 0x7FFF: none) and
        the ``torque_limit`` option; None when neither limits."""
        if not self._torque_read:
            c = self.client
            mt, rated = int(c.read(0x6072)), int(c.read(0x6076))
            drive = None if mt >= 0x7FFF else mt * rated / 1e6
            lims = [x for x in (drive, self.opts.torque_limit) if x is not None]
            self._torque_limit = min(lims) if lims else None
            self._torque_read = True
        return self._torque_limit

    def measure_floor(self) -> Detail:
        """The noise floor at standstill: the axis held by the active set (enabled),
        after the rest disabled and one rest window; RMS noise and encoder step."""
        c = self.client
        if c.state402() is not State402.OPERATION_ENABLED:
            self.settle("noise floor")
            c.enable(ModeOfOperation.PROFILE_POSITION)
        self.clock.advance(self.cycles(self.hold_s), "noise floor")
        rec = self.record_now(("position",), int(self.opts.noise_samples), "noise floor")
        self.floor = noise_floor(rec.column("position"))
        return self.floor.to_dict()

    def wait_at_rest(self, what: str) -> dict[str, Any]:
        """Hold, enabled, until the axis is measured at rest over one window
        (:func:`tuner.commissioning.measure.rest_check`), or ``hold_s`` when the
        options ask for a fixed hold.

        Raises
        ------
        ProtocolError
            Not at rest after ``rest_timeout_s`` (the line says by how much).
        """
        o = self.opts
        if o.hold_s is not None:
            self.clock.advance(self.cycles(o.hold_s), what)
            return {"hold_s": o.hold_s}
        floor = self.floor or NoiseFloor(0.0, 0.0, 0)
        n = max(16, int(round(self.hold_s / self.loop.Ts)))
        t0 = self.clock.simulated_time
        windows = 0
        while True:
            rec = self.record_now(("reference", "position"), n, what)
            windows += 1
            chk = rest_check(rec.column("position"), rec.column("reference"), rec.Ts,
                             floor, self.rest_scale)
            waited = self.clock.simulated_time - t0
            if chk.at_rest:
                return {"rest_after_s": waited, "windows": windows}
            if waited >= o.rest_timeout_s:
                raise ProtocolError(f"drive {self.client.node_id}: the axis is not at rest "
                                    f"{waited:.3g} s after the {what} ({chk.text()})")

    # -------------------------------------------------------------- shared steps
    def discover(self) -> Detail:
        c, res = self.client, self.result
        ident = c.identity()
        if ident.device_type != DEVICE_TYPE:
            raise ConfigError(f"node {c.node_id} has device type 0x{ident.device_type:08X}, "
                              f"not a CiA 402 servo drive (0x{DEVICE_TYPE:08X})")
        loop = c.loop_config()
        try:
            declared = c.declared_model()
        except ProtocolError:                   # an abort too: no declared model
            declared = None
        if self.opts.loop == "velocity":
            loop, method = self._velocity_loop(loop)
        else:
            method = method_for_drive(c.node_id, loop.structure, declared, self.opts.method)
        prev = c.active_set(self.objects)
        res.identity, res.loop, res.declared, res.previous = ident, loop, declared, prev
        flow = WORKFLOWS[method](self, method)
        if not flow.identifies and self.opts.model == "identify":
            raise ConfigError(f"model 'identify' is not supported by method {method!r} "
                              "(the PD-closed paddle is not identified): use 'declared' or "
                              "a plant model file")
        self.flow = flow
        res.method = method
        rest = default_settle(method)[0]
        self.hold_s = self.opts.rest_s if self.opts.rest_s is not None else \
            rest_window(method, declared)
        self.settle_s = self.opts.settle_s if self.opts.settle_s is not None else rest
        hb_ms = int(c.read(0x1017))
        if hb_ms:                                    # 3 missed heartbeats = lost
            c.heartbeat_timeout = 3.0 * hb_ms / 1000.0 + 0.5
        c.watch()
        # the drive watches this master: were the tuner to die mid-run, the drive's
        # 0x6007 reaction (default fault) ends an unverified set in operation
        self.heartbeat = MasterHeartbeat.of(self.net)
        self.heartbeat.acquire()
        self.master_watch = MasterWatch(c)
        self.master_watch.arm()
        # this job's cycles from the bus clock (the drive's counter mapped to TPDO4)
        self.sync = self.bus_clock.lease(c, loop.cycle, timeout=self.opts.sync_timeout,
                                         realtime=loop.realtime)
        return {"device_type": f"0x{ident.device_type:08X}", "plant": c.plant_name(),
                "nmt_state": c.nmt_state, "heartbeat_ms": hb_ms,
                "structure": loop.structure, "Ts": loop.Ts, "cycle_ratio": loop.cycle_ratio,
                "previous_set_id": prev.set_id, "previous_crc32": crc_text(prev.crc32)}

    def _velocity_loop(self, loop: LoopConfig) -> tuple[LoopConfig, str]:
        """The velocity loop's structure (0x2010:10) and set names (0x2111) in place of
        the position loop's: what write, rollback and the report then use.

        Raises
        ------
        ConfigError
            The drive closes no velocity loop (a plant whose position does not
            integrate: 0x2010:10 empty, docs/velocity-loop.md).
        """
        c = self.client
        structure = str(c.read(0x2010, 10))
        if structure != VELOCITY_METHOD:
            raise ConfigError(f"drive {c.node_id} closes no velocity loop (0x2010:10 = "
                              f"{structure!r}: its plant's position does not integrate, "
                              "docs/velocity-loop.md): commission its position loop")
        if c.active_set().empty:
            raise ConfigError(f"drive {c.node_id} has no position loop set, and enables "
                              "only with one: commission its position loop first")

        return replace(loop, structure=structure,
                       param_names=c.param_names(self.objects)), VELOCITY_METHOD

    def model_step(self) -> Detail:
        res, src = self.result, self.opts.model
        if isinstance(src, PlantModel):
            model = src.with_timing(Ts=self.loop.Ts, delay_samples=self.loop.delay_samples)
        elif src == "declared":
            if res.declared is None:
                raise ProtocolError(f"drive {self.client.node_id} declares no plant model "
                                    "(0x2002): use --model identify or a model file")
            model = res.declared
        else:
            model = self.identify()
        res.model = model
        if self.opts.rest_s is None:         # the model's modes set the rest window
            self.hold_s = max(self.hold_s, rest_window(self.flow.method, model))
        out: dict[str, Any] = {"source": res.model_source, "order": model.order,
                               "rest_window_s": self.hold_s}
        if res.fit is not None:
            out["resonances_hz"] = [m.f_hz for m in res.fit.resonances]
            out["antiresonances_hz"] = [m.f_hz for m in res.fit.antiresonances]
            out["fit_error"] = res.fit.fit_error
            out.update(self.ident_times)
        return out

    def _bootstrap_set(self) -> None:
        """No active set: commit a conservative one from the declared model so that the
        loop can be closed for identification."""
        declared = self.result.declared
        if declared is None:
            raise ProtocolError(f"drive {self.client.node_id} has no controller set and "
                                "declares no model: commit a stabilising set first")
        d = bootstrap_design(self.flow.method, declared, self.opts.constraints,
                             self.opts.uncertainty)
        p = self.client.apply_set(1, d.values(self.loop.param_names))
        self.result.previous, self.result.bootstrap = p, d
        self.progress("model", f"no active set: committed an identification set chosen "
                               f"by the margins on the declared model's uncertainty "
                               f"corners (id {p.set_id})")

    def identify(self) -> PlantModel:
        c, o, res = self.client, self.opts, self.result
        declared = res.declared
        if self.previous.empty:
            self._bootstrap_set()
        integrating = self.flow.method == "pid-pzc"
        modes: list[float] = []
        if declared is not None:
            modes = [m.f_hz for m in resonances(declared) + antiresonances(declared)]
        amp = o.ident_amplitude if o.ident_amplitude is not None else 0.5
        self.settle("identification")
        c.enable(ModeOfOperation.PROFILE_POSITION)
        if self.floor is None:                      # standstill first: the rest limits
            self.ident_times["noise_floor"] = self.measure_floor()
        tried: list[dict[str, Any]] = []
        n0 = ident_record(self.loop.Ts, int(o.ident_samples), modes, integrating, amp)
        cap, limit = o.ident_max_amplitude, self.torque_limit()
        if limit is not None:       # excitation + the loop's own command inside the limit
            cap = min(cap if cap is not None else 4.0 * amp, 0.5 * limit)
        for k, (amp_k, n_k) in enumerate(ident_attempts(amp, n0, o.ident_retries, cap)):
            plan, frf, fit = self._identify_once(amp_k, n_k, modes, integrating,
                                                 None if k == 0 else res.plan)
            if k == 0:
                res.plan = plan
            q = model_quality(fit, frf, o.quality)
            tried.append({"amplitude": amp_k, "samples": n_k,
                          "averages": frf.n_averages, **q.to_dict()})
            if q.passed:
                break
            self.progress("model", f"identification {k + 1} refused: "
                                   + "; ".join(q.reasons))
        res.plan, res.frf, res.fit = plan, frf, fit
        res.quality = tuple(tried)
        self.ident_times["attempts"] = tried
        if not q.passed:
            what = ", ".join(f"{t['amplitude']:g} {declared.input_unit if declared else ''}"
                             f" x {t['samples']} samples ({t['averages']} averages)"
                             for t in tried)
            raise DesignError(f"the identified model fails the quality gate: "
                              f"{'; '.join(q.reasons)}; tried {what}; the previous set "
                              "stays active")
        return fit.model

    def _identify_once(self, amp: float, n_samples: int, modes: list[float],
                       integrating: bool, base: Any = None) -> tuple[Any, Any, Any]:
        """One identification experiment: multisine at the torque command, recorder,
        upload, FRF, fit (the drive enabled at rest before and after). A retry
        (``base``: the first plan) keeps the first band and Welch segment, so that its
        longer record is more averages at the same resolution."""
        c, o, loop = self.client, self.opts, self.loop
        declared = self.result.declared
        plan = plan_excitation(loop.Ts, n_samples,
                               "integrating" if integrating else "stable", amp,
                               kind="multisine", n_periods=1, phase="random",
                               seed=o.ident_seed + (0 if base is None else n_samples),
                               modes_hz=modes,
                               band=None if base is None else (base.f0, base.f1))
        n = plan.n_samples
        c.excitation_configure(int(ExcitationKind.MULTISINE), plan.f0, plan.f1,
                               plan.amplitude, int(InjectionPoint.TORQUE), plan.duration_s,
                               plan.seed)
        sig = ("plant_input", "position", "excitation")
        c.recorder_configure(sig, n, 1, int(RecorderTrigger.EXCITATION))
        c.recorder_arm()
        self.clock.advance(2, "identification")
        c.excitation_start()
        t0 = time.perf_counter()
        s0 = self.clock.simulated_time
        self.run_until_recorded(n, "identification")
        c.excitation_stop()
        s1 = self.clock.simulated_time
        t1 = time.perf_counter()
        self.note(f"upload of {n} samples")
        rec = c.recorder_upload(self.opts.upload_rereads)
        t2 = time.perf_counter()
        self.note("estimate and fit")
        self.ident_times["rest"] = self.wait_at_rest("identification")       # enabled
        if rec.data.shape[0] != n:
            raise ProtocolError(f"recorder returned {rec.data.shape[0]} samples, "
                                f"expected {n}")
        if base is None:
            frf = estimate_frf(plan, rec.column("plant_input"), rec.column("position"),
                               r=rec.column("excitation"))
        else:
            frf = estimate_frf_welch(rec.column("plant_input"), rec.column("position"),
                                     plan.Ts, nperseg=base.welch_nperseg, overlap=0.5,
                                     window="hann", r=rec.column("excitation"),
                                     band=(base.f0, base.f1))
        order = o.ident_order or (declared.order if declared is not None else
                                  (4 if integrating else 2))
        name = f"identified-{declared.name}" if declared is not None else "identified"
        fit = fit_plant_model(frf, order, integrators=1 if integrating else 0,
                              relative_degree=2, delay_samples=loop.delay_samples,
                              name=name,
                              input_unit=declared.input_unit if declared else "",
                              output_unit=declared.output_units[0] if declared else "")
        self.ident_times.update({"excite_record_wall_s": t1 - t0,
                                 "excite_record_sim_s": s1 - s0,
                                 "upload_wall_s": t2 - t1,
                                 "upload_bytes": int(rec.data.size * 8),
                                 "estimate_fit_wall_s": time.perf_counter() - t2})
        return plan, frf, fit

    def write_step(self) -> Detail:
        vals = self.design.values(self.loop.param_names)
        prev = self.previous
        self.new_id = prev.set_id + 1 if prev.set_id < U32_MAX else 1
        p = self.client.apply_set(self.new_id, vals, self.objects)
        self.result.committed = p
        return {"set_id": p.set_id, "crc32": crc_text(p.crc32)}

    def accept_step(self) -> Detail:
        self.client.disable()
        if self.opts.store:
            with self.clock.unmapped():         # the handshake TPDO4 is not stored
                self.client.store()
        self.result.stored = self.opts.store
        return {"stored": self.opts.store}

    def rollback(self) -> str:
        prev = self.result.previous
        if prev is None or prev.empty:
            self.client.disable()
            return "no previous set to restore: the new set stays active, not stored, " \
                   "drive disabled"
        rid = prev.set_id if prev.set_id >= 1 else self.new_id + 1
        for attempt in range(3):            # the link may be coming back
            try:
                p = self.client.apply_set(rid, prev.values, self.objects)
                break
            except ServotwinTimeoutError:
                if attempt == 2:
                    raise
        if p.crc32 != prev.crc32:
            raise ProtocolError(f"rollback CRC 0x{p.crc32:08X} != previous 0x{prev.crc32:08X}")
        return f"previous set restored (id {p.set_id}, CRC 0x{p.crc32:08X})"

    # -------------------------------------------------------------- run
    def run(self) -> CommissionResult:
        res = self.result
        committed = False
        try:
            self.step("discover", self.discover)
            flow = self.flow
            self.step("model", self.model_step)
            self.step("design", flow.design)
            self.step("predict", flow.predict)
            if not self.previous.empty:
                self.step("noise", flow.noise)
            if self.opts.baseline and not self.previous.empty:
                self.step("baseline", flow.baseline)
            try:
                self.step("write", self.write_step)
            except SdoAbortError as err:
                res.status = "rejected"
                res.reason = f"the drive refused the new set: {err}; the previous " \
                             "set stays active"
                return self._finish()
            committed = True
            self.step("verify", flow.verify)
            failed = [ch for ch in res.checks if not ch.passed]
            if failed:
                msg = self.rollback()
                committed = False
                res.status = "rejected"
                res.reason = "verification failed: " + "; ".join(
                    ch.text for ch in failed) + f"; {msg}"
                self.steps.append(StepRecord("rollback", 0.0, 0.0, {"result": msg}))
                return self._finish()
            self.step("accept", self.accept_step)
            committed = False
            res.status = "accepted"
            res.reason = "verified on the drive" + (" and stored (0x1010)"
                                                    if self.opts.store else "")
        except DriveRebootedError as err:
            res.status = "failed"
            res.reason = str(err)
            committed = False
        except (ServotwinError, DesignError) as err:
            res.status = "failed"
            res.reason = f"{type(err).__name__}: {err}"
            if committed:
                try:
                    res.reason += "; " + self.rollback()
                except ServotwinError as err2:
                    res.reason += f"; ROLLBACK FAILED: {err2}"
        return self._finish()

    def _finish(self) -> CommissionResult:
        try:                                    # leave the drive disabled, at rest
            if self.sync is not None and self.client.state402() in (
                    State402.OPERATION_ENABLED, State402.QUICK_STOP_ACTIVE):
                self.client.disable()
        except ServotwinError:
            pass
        if self.sync is not None:
            try:
                self.sync.close()
            except Exception:  # noqa: BLE001
                pass
        if self.master_watch is not None:             # a clean end: stop watching first
            self.master_watch.release()
        if self.heartbeat is not None:
            self.heartbeat.release()
        res = self.result
        try:
            res.active = self.client.active_set(self.objects)
        except ServotwinError:
            res.active = None
        self.client.close()
        lease = self.sync
        res.stats = {"sdo_transfer_retries": self.client.transfer_retries,
                     "upload_rereads": self.client.upload_rereads,
                     "cycles_run": lease.cycles_run if lease else 0,
                     "lost_syncs": lease.lost_syncs if lease else 0,
                     "lost_reports": lease.lost_reports if lease else 0,
                     "counter_checks": lease.checks if lease else 0,
                     "simulated_s": lease.simulated_time if lease else 0.0,
                     "wall_s": sum(s.wall_s for s in self.steps)}
        res.steps = tuple(self.steps)
        res.checks = tuple(res.checks)
        return res


# ------------------------------------------------------------------ the workflows
class _Workflow:
    """The steps of one method between the shared ones: design, predict, baseline,
    verify (each returns its step detail and fills the result record)."""

    identifies = True                 # the method can design on an identified model

    def __init__(self, session: _Session, method: str) -> None:
        self.s = session
        self.method = method
        self.thresholds = session.opts.verify or default_thresholds(method)

    def design(self) -> Detail:
        raise NotImplementedError

    def predict(self) -> Detail:
        raise NotImplementedError

    def baseline(self) -> Detail:
        raise NotImplementedError

    def noise(self) -> Detail:
        """The noise floor at standstill before the runs (none for the square wave)."""
        return {}

    def verify(self) -> Detail:
        raise NotImplementedError


class _MoveWorkflow(_Workflow):
    """``lpp-pzc`` and ``pid-pzc``: a profile-position move, before and after, against
    its prediction on the model."""

    def __init__(self, session: _Session, method: str) -> None:
        super().__init__(session, method)
        self.move = session.opts.move or default_move(method, session.loop.Ts)
        session.rest_scale = self.move.distance
        self.rest: dict[str, Any] = {}        # how long each wait for rest took

    def design(self) -> Detail:
        s, o = self.s, self.s.opts
        if o.params is not None:
            d = Design.given(self.method, o.params)
            d.values(s.loop.param_names)
            if o.move is None:               # a record that sees the response settle
                self.move = move_to_settle(s.model, d.structure, d.params, self.move)
        else:
            d, self.move = design_move_set(
                self.method, s.model, self.move, self.thresholds.max_overshoot_pct,
                self.constraints(), o.uncertainty, radius=o.radius, tau=o.tau,
                pole=o.pole, fit_move=o.move is None)
        s.result.design = d
        return {"params": dict(d.params), "move_duration": self.move.duration,
                **{k: d.info[k] for k in ("tau", "pole", "rule", "margins", "violations",
                                          "warnings") if k in d.info}}

    def constraints(self) -> MarginConstraints:
        """The design's constraints: the options', backed off on an identified model
        (the fit has an error the true plant must not pay for)."""
        c = self.s.opts.constraints
        return backed_off(c) if self.s.result.fit is not None else c

    def predict(self) -> Detail:
        s, res = self.s, self.s.result
        d = s.design
        out: dict[str, Any] = {}
        limit = s.torque_limit()
        if limit is not None:
            sets = [d.params]
            if not s.previous.empty:
                sets.append(dict(zip(s.loop.param_names, s.previous.values)))
            self.move, peak, k = within_torque(s.model, d.structure, sets, self.move, limit)
            out["torque"] = {"limit": limit, "peak_predicted": peak,
                             "acceleration_factor": k}
        try:
            m = predicted_move(s.model, d.structure, d.params, self.move)
            res.predicted_after = m
            out["after"] = {"overshoot_pct": m.overshoot_pct,
                            "residual_vibration": m.residual_vibration,
                            "settling_time": m.settling_time}
        except DesignError as err:
            out["after"] = {"error": str(err)}
        if not s.previous.empty:
            pp = dict(zip(s.loop.param_names, s.previous.values))
            try:
                mb = predicted_move(s.model, d.structure, pp, self.move)
                res.predicted_before = mb
                out["before"] = {"overshoot_pct": mb.overshoot_pct,
                                 "residual_vibration": mb.residual_vibration}
            except DesignError as err:
                out["before"] = {"error": str(err)}
        return out

    def noise(self) -> Detail:
        """The noise floor at standstill (unless identification measured it), then the
        verify move scaled up to the floor's :meth:`NoiseFloor.min_distance` within the
        travel limits, with the predictions for the scaled move."""
        s = self.s
        out = dict(s.measure_floor()) if s.floor is None else {
            **s.floor.to_dict(), "measured": "before identification"}
        assert s.floor is not None
        need = s.floor.min_distance(self.thresholds.max_overshoot_pct)
        if need > self.move.distance:
            self.move = self._fits_u32(scaled_move(self.move, need))
            self.check_travel()
            self.predict()
            out["move_scaled_to"] = need
        s.rest_scale = self.move.distance
        out["move_distance"] = self.move.distance
        return out

    def _fits_u32(self, move: MoveSpec) -> MoveSpec:
        """``move`` with its velocity and acceleration at most what 0x6081 / 0x6083
        (UNSIGNED32 increments) carry; the record is lengthened by the longer move."""
        cap = U32_MAX / self.s.loop.increments_per_unit
        if move.velocity <= cap and move.acceleration <= cap:
            return move
        return with_profile(move, min(move.velocity, cap), min(move.acceleration, cap))

    def check_travel(self) -> None:
        """The scaled move stays inside the software position limits 0x607D."""
        s = self.s
        c, inc = s.client, s.loop.increments_per_unit
        lo, hi = int(c.read(0x607D, 1)), int(c.read(0x607D, 2))
        start = int(c.read(0x6062))
        end = start + int(round(self.move.distance * inc))
        if lo < hi and not lo <= end <= hi:
            raise ConfigError(f"verify move of {self.move.distance:g} units (100 x the noise "
                              f"floor) from {start} to {end} increments leaves the software "
                              f"position limits [{lo}, {hi}] (0x607D)")

    def run_move(self, label: str, params: Mapping[str, float]) -> MoveRecord:
        s = self.s
        c, loop, mv = s.client, s.loop, self.move
        declared = s.result.declared
        inc = loop.increments_per_unit
        n = int(round(mv.duration / loop.Ts))
        extra: tuple[str, ...] = ()
        if declared is not None and len(declared.output_names) > 1:
            extra = (plant_output_signal(declared.output_names[-1]),)
        sig = ("reference", "position") + extra
        v_inc, a_inc = int(round(mv.velocity * inc)), int(round(mv.acceleration * inc))
        d_inc = int(round(mv.distance * inc))
        for nm, v in (("velocity", v_inc), ("acceleration", a_inc)):
            if not 1 <= v <= U32_MAX:
                raise ConfigError(f"move {nm} {v} increments/s^k does not fit UNSIGNED32 "
                                  f"(increments per unit {inc:g})")
        if c.state402() is not State402.OPERATION_ENABLED:
            s.settle(f"{label} move")
            c.enable(ModeOfOperation.PROFILE_POSITION)
        self.rest[f"{label}_start"] = s.wait_at_rest(f"enable before the {label} move")
        c.recorder_configure(sig, n, 1, int(RecorderTrigger.MOVE))
        c.recorder_arm()
        s.clock.advance(2, f"{label} move")
        demand = int(c.read(0x6062))
        c.start_move(demand + d_inc, v_inc, a_inc)
        s.run_until_recorded(n, f"{label} move")
        st = c.state402()
        if st is not State402.OPERATION_ENABLED:
            c.disable()
            raise ProtocolError(f"drive {c.node_id} left OPERATION ENABLED during the "
                                f"{label} move (state {st.name})")
        rec = c.recorder_upload(s.opts.upload_rereads)
        # back to the start under the same set and hold there, enabled, until measured
        # at rest: the next move (after a commit at standstill) starts at rest at the
        # same place. Disabling instead would let the arm coast away on its residual
        # oscillation, and the drive enables with zero controller memory (a transient
        # unless the position is 0).
        c.start_move(demand, v_inc, a_inc)
        s.clock.advance(s.cycles(mv.move_time), f"{label} return")
        self.rest[f"{label}_return"] = s.wait_at_rest(f"{label} return")
        tol = s.floor.tolerance() if s.floor is not None else 0.0
        band = max(0.02, tol / abs(mv.distance))
        return move_record(label, rec.Ts, rec.column("reference"), rec.column("position"),
                           rec.column(extra[0]) if extra else None, s.model,
                           STRUCTURE_OF[self.method], params, mv, band)

    def baseline(self) -> Detail:
        s = self.s
        m = self.run_move("before", dict(zip(s.loop.param_names, s.previous.values)))
        s.result.before = m
        return {"overshoot_pct": m.metrics.overshoot_pct,
                "residual_vibration": m.metrics.residual_vibration,
                "prediction_error": m.prediction_error}

    def verify(self) -> Detail:
        s = self.s
        res = s.result
        if s.floor is None:                      # no baseline ran: standstill first
            self.noise()
        m = self.run_move("after", s.design.params)
        res.after = m
        noise_pct = noise_tolerance_pct(s.floor.tolerance(), m.r[-1] - m.r[0]) \
            if s.floor is not None and m.r[-1] != m.r[0] else 0.0
        checks = list(verdict(m.metrics, m.prediction_error, self.thresholds,
                              res.before.metrics if res.before is not None else None,
                              noise_pct))
        out: dict[str, Any] = {"overshoot_pct": m.metrics.overshoot_pct,
                               "residual_vibration": m.metrics.residual_vibration,
                               "settling_time": m.metrics.settling_time,
                               "prediction_error": m.prediction_error,
                               "noise_tolerance_pct": noise_pct, "rest": dict(self.rest)}
        if s.opts.loop_margins and all(ch.passed for ch in checks):
            lm, margin_checks = self.loop_margins()
            res.loop_margins = lm
            checks += margin_checks
            out["loop_margins"] = lm
        res.checks = tuple(checks)
        out["passed"] = all(ch.passed for ch in checks)
        return out

    def loop_margins(self) -> tuple[dict[str, Any], list[Check]]:
        """The new loop's margins measured on the drive: the drive's multisine injected
        at the controller output with the loop closed (one period, Welch estimate);
        L = C_y * (y / command) with the excitation as instrument, S = command /
        excitation; GM / PM / Ms / delay margin read from the lines, next to the
        model's. Checks: each constraint within the stated tolerance."""
        s = self.s
        c, o, loop, d = s.client, s.opts, s.loop, s.design
        amp = o.margin_amplitude if o.margin_amplitude is not None else (
            o.ident_amplitude if o.ident_amplitude is not None else 0.5)
        fn = 0.5 / loop.Ts
        n = int(o.margin_samples)
        plan = plan_excitation(loop.Ts, n, "integrating", amp, kind="multisine",
                               n_periods=1, phase="random", seed=o.ident_seed,
                               band=(8.0 / (n * loop.Ts), 0.8 * fn))
        c.excitation_configure(int(ExcitationKind.MULTISINE), plan.f0, plan.f1,
                               plan.amplitude, int(InjectionPoint.TORQUE), plan.duration_s,
                               plan.seed)
        c.recorder_configure(("command", "position", "excitation"), plan.n_samples, 1,
                             int(RecorderTrigger.EXCITATION))
        c.recorder_arm()
        s.clock.advance(2, "loop margins")
        c.excitation_start()
        s.run_until_recorded(plan.n_samples, "loop margins")
        c.excitation_stop()
        s.note(f"upload of {plan.n_samples} samples")
        rec = c.recorder_upload(s.opts.upload_rereads)
        rest = s.wait_at_rest("loop-margin excitation")
        cmd, y, e = rec.column("command"), rec.column("position"), rec.column("excitation")
        Pd = estimate_frf(plan, cmd, y, r=e)                  # y / command (delay in)
        Sd = estimate_frf(plan, e, cmd, r=e)                  # command / excitation
        ctrl = controller(d.structure, d.params, loop.Ts)
        # the lines the data resolve: above them the record is feedback noise, whose
        # random crossings would read as margins (docs/autotune.md)
        coh = np.minimum(Pd.coherence, Sd.coherence)
        keep = coh >= MARGIN_LINE_COHERENCE
        if np.count_nonzero(keep) < MARGIN_MIN_LINES:
            keep = np.ones_like(keep, dtype=bool)
        f = Pd.f[keep]
        Cy = controller_response(ctrl, f, loop.Ts)
        L = Cy * Pd.H[keep]
        measured = frf_margins(f, L, loop.Ts)
        Lm = Cy * model_frf(s.model, f, io_delay_samples=loop.delay_samples)
        on_lines = frf_margins(f, Lm, loop.Ts)
        pred = dict(d.info.get("margins") or {})
        lm = margins_side_by_side(pred, measured, on_lines)
        lm.update({"ms_direct": float(np.max(np.abs(Sd.H[keep]))),
                   "lines_used": int(np.count_nonzero(keep)), "lines": int(keep.size),
                   "min_coherence": float(np.min(coh[keep])),
                   "amplitude": amp, "rest": rest,
                   "tolerance": o.margin_tolerance.to_dict(),
                   "constraints": o.constraints.as_dict()})
        checks = [Check(name, v, lim, bool(v <= lim if upper else v >= lim), text)
                  for name, v, lim, upper, text in margin_violations(
                      measured, o.constraints, o.margin_tolerance)]
        return lm, checks


class _SquareWorkflow(_Workflow):
    """``pfc-sac``: the Sec. 5.4 square wave in CSP, before and after; the vibratory
    input u_p in a band around the anti-resonance and the steady-state error of
    theta_1."""

    identifies = False                # the PD-closed paddle is not identified

    def __init__(self, session: _Session, method: str) -> None:
        super().__init__(session, method)
        self.w_model = math.nan       # the declared (else the model's) anti-resonance
        self.w_band = math.nan        # centre of the vibratory band [rad/s]
        self.band_source = ""

    def design(self) -> Detail:
        s, o = self.s, self.s.opts
        declared = s.result.declared
        # the vibratory band: the declared model's anti-resonance (else the model's)
        self.w_model = zero_antiresonance(declared if declared is not None else s.model)
        self.w_band = self.w_model
        self.band_source = "declared" if declared is not None else "model"
        if o.params is not None:
            d = Design.given("pfc-sac", check_sac_override(o.params))
        else:
            d = design_pfc_sac(s.model, o.pfc_desired, o.pfc_initial,
                               o.sac_compensate_offset)
        d.values(s.loop.param_names)                # ConfigError: names do not match
        s.result.design = d
        keys = ("pfc_num", "pfc_den", "pfc_status", "pfc_iterations", "fit_percent",
                "offset_ratio", "ref_scale", "aspr_holds")
        return {**{k: d.info[k] for k in keys if k in d.info},
                "w_antiresonance": self.w_model}

    def predict(self) -> Detail:
        d = self.s.design
        pred = predict_pfc_sac(self.s.model, d.params)
        for k in ("fit_percent", "offset_ratio"):
            if k in d.info:
                pred[k] = float(d.info[k])
        self.s.result.predicted_square = pred
        return dict(pred)

    def run_square(self, label: str) -> SquareRun:
        """The Sec. 5.4 square wave with the active set: CSP, lockstep SYNC; u_p and
        theta_1 recorded (decimated) from the first command; then back to 0, rest there
        one half period, disable."""
        s, o = self.s, self.s.opts
        c, loop = s.client, s.loop
        inc = loop.increments_per_unit
        cmds = square_wave(o.sac_amplitude, o.sac_half_periods)
        Ts_rec = loop.Ts * o.sac_decimation
        per = int(round(o.sac_half_period_s / Ts_rec))
        n = per * len(cmds)
        if not 256 <= n <= 200000:
            raise ConfigError(f"square wave of {n} recorder samples (half period "
                              f"{o.sac_half_period_s:g} s, decimation {o.sac_decimation}) "
                              "is outside the recorder's [256, 200000]")
        half_cycles = s.cycles(o.sac_half_period_s)
        for v in cmds:
            if abs(v * inc) >= 2 ** 31:
                raise ConfigError(f"square-wave level {v:g} does not fit INTEGER32 "
                                  f"increments ({inc:g} per unit)")
        if c.state402() is not State402.OPERATION_ENABLED:
            s.settle(f"{label} square wave")
        c.recorder_configure(("u_p", "theta_1"), n, o.sac_decimation,
                             int(RecorderTrigger.NOW))
        c.write(0x607A, 0, int(round(cmds[0] * inc)))
        c.recorder_arm()
        c.enable(ModeOfOperation.CYCLIC_SYNC_POSITION)
        for k, v in enumerate(cmds):
            if k:
                c.write(0x607A, 0, int(round(v * inc)))
            s.advance(half_cycles, f"{label} square wave")
        for _ in range(50):
            if c.recorder_state() is RecorderState.DONE:
                break
            s.clock.advance(s.cycles(0.05), f"{label} square wave")
        else:
            raise ProtocolError(f"drive {c.node_id}: recorder not done after the "
                                f"{label} square wave")
        st = c.state402()
        c.write(0x607A, 0, 0)                        # back to the start, rest there
        s.advance(half_cycles, f"{label} return")
        c.disable()
        if st is not State402.OPERATION_ENABLED:
            raise ProtocolError(f"drive {c.node_id} left OPERATION ENABLED during the "
                                f"{label} square wave (state {st.name})")
        rec = c.recorder_upload(self.s.opts.upload_rereads)
        u_p, th = rec.column("u_p")[:n], rec.column("theta_1")[:n]
        if label == "before" and o.sac_band == "measured":
            self.w_band = vibration_band(u_p, rec.Ts, self.w_model)
            self.band_source = "measured (baseline u_p peak)"
        return square_run(label, rec.Ts, u_p, th, cmds, per, o.sac_half_period_s,
                          self.w_band)

    def baseline(self) -> Detail:
        sq = self.run_square("before")
        self.s.result.square_before = sq
        return {"vibratory_rms": sq.metrics.vibratory_rms, "w_band": self.w_band,
                "band_source": self.band_source,
                "max_steady_state_error": sq.metrics.max_steady_state_error}

    def verify(self) -> Detail:
        res = self.s.result
        sq = self.run_square("after")
        res.square_after = sq
        before = res.square_before
        checks = sac_verdict(sq.metrics, self.thresholds,
                             self.s.opts.sac_max_steady_state_error,
                             before.metrics if before is not None else None)
        res.checks = checks
        out = {"vibratory_rms": sq.metrics.vibratory_rms, "w_band": self.w_band,
               "w_antiresonance": self.w_model, "band_source": self.band_source,
               "max_steady_state_error": sq.metrics.max_steady_state_error,
               "passed": all(ch.passed for ch in checks)}
        if before is not None:
            out["vibration_ratio"] = before.metrics.vibratory_rms / max(
                sq.metrics.vibratory_rms, 1e-300)
        return out


class _VelocityWorkflow(_Workflow):
    """``velocity-pi`` (``--loop velocity``): the velocity loop's set 0x2110, a velocity
    step in PV before and after, against its prediction on the model
    (:mod:`tuner.commissioning.velocity`)."""

    identifies = False                # the model comes from the position loop's work

    def __init__(self, session: _Session, method: str) -> None:
        super().__init__(session, method)
        self.velocity = session.opts.velocity_step    # the step [unit/s]
        self.noise_pct = 0.0
        self.n = 0                                    # record length [samples]

    def design(self) -> Detail:
        s, o = self.s, self.s.opts
        if o.params is not None:
            d = Design.given(self.method, o.params)
        else:
            d = design_velocity_loop(s.model, o.tau, constraints=o.constraints)
        d.values(s.loop.param_names)                # ConfigError: names do not match
        s.result.design = d
        return {"params": dict(d.params), **{k: d.info[k] for k in (
            "tau", "rule", "loop_margins", "max_pole_radius", "predicted_overshoot_pct",
            "predicted_settling_s") if k in d.info}}

    def _predicted(self, params: Mapping[str, float]) -> tuple[float, float]:
        """(overshoot [%], settling into the window [s]) of a set's step on the model,
        over up to 4 s."""
        s = self.s
        n = min(20000, max(200, int(4.0 / s.loop.Ts)))
        _, v = velocity_step(s.model, float(params["Kp"]), float(params["Ki"]), n)
        if not np.all(np.isfinite(v)) or np.max(np.abs(v)) > 1e6:
            return math.inf, math.inf
        return (float(max(0.0, v.max() - 1.0) * 100.0),
                settling_time(v, 1.0, VELOCITY_WINDOW, s.loop.Ts))

    def predict(self) -> Detail:
        """The predicted steps of the new and the previous set; the record: three
        times the slower one's predicted settling (at least 200 samples, at most 4 s)."""
        s = self.s
        d = s.design
        over, settle = self._predicted(d.params)
        out: dict[str, Any] = {"after": {"overshoot_pct": over, "settling_s": settle}}
        slowest = settle
        if not s.previous.empty:
            pp = dict(zip(s.loop.param_names, s.previous.values))
            try:
                ob, sb = self._predicted(pp)
                out["before"] = {"overshoot_pct": ob, "settling_s": sb}
                slowest = max(slowest, sb)
            except (KeyError, ValueError) as err:
                out["before"] = {"error": str(err)}
        limit = min(20000, int(4.0 / s.loop.Ts))
        self.n = limit if not math.isfinite(slowest) else \
            min(limit, max(200, int(math.ceil(3.0 * slowest / s.loop.Ts))))
        out["samples"] = self.n
        return out

    def noise(self) -> Detail:
        """The noise floor at standstill when the position loop holds the axis (its set
        active), and the step: the given one, else 1 unit/s raised to 1000 x the
        velocity the floor shows; the overshoot tolerance that noise gives."""
        s = self.s
        out: dict[str, Any] = {}
        if not s.client.active_set().empty and s.floor is None:
            out = dict(s.measure_floor())
            s.client.disable()
        if self.velocity is None:
            self.velocity = 1.0
            if s.floor is not None:
                self.velocity = max(1.0, 10.0 * s.floor.min_amplitude() / s.loop.Ts)
        if s.floor is not None:
            self.noise_pct = velocity_noise_pct(s.floor.sigma, s.floor.step, s.loop.Ts,
                                                self.velocity)
        out.update({"velocity_step": self.velocity, "noise_tolerance_pct": self.noise_pct})
        return out

    def run_step(self, label: str, params: Mapping[str, float]) -> VelocityStepRecord:
        """PV from standstill: the recorder on (velocity demand and velocity), 0x60FF
        steps to the step velocity (0x6083 / 0x6084 at their maximum: the demand steps
        within a sample), the record, 0x60FF back to 0 on the same ramp, disabled."""
        s = self.s
        c, loop = s.client, s.loop
        assert self.velocity is not None
        inc = loop.increments_per_unit
        v_inc = int(round(self.velocity * inc))
        if not 1 <= abs(v_inc) < 2 ** 31:
            raise ConfigError(f"velocity step {self.velocity:g} units/s is {v_inc} "
                              "increments/s: not a non-zero INTEGER32")
        saved = {k: int(c.read(k)) for k in (0x6083, 0x6084)}
        s.settle(f"{label} velocity step")
        try:
            c.write(0x60FF, 0, 0)
            for k in saved:
                c.write(k, 0, U32_MAX)
            c.enable(ModeOfOperation.PROFILE_VELOCITY)
            s.clock.advance(s.cycles(0.02), f"{label} velocity step")
            n = self.n + loop.cycle_ratio
            c.recorder_configure(("velocity_reference", "velocity"), n, 1,
                                 int(RecorderTrigger.NOW))
            c.recorder_arm()
            s.clock.advance(1, f"{label} velocity step")
            c.write(0x60FF, 0, v_inc)
            s.run_until_recorded(n, f"{label} velocity step")
            st = c.state402()
            c.write(0x60FF, 0, 0)
            s.clock.advance(s.cycles(n * loop.Ts), f"{label} stop")
            if st is not State402.OPERATION_ENABLED:
                raise ProtocolError(f"drive {c.node_id} left OPERATION ENABLED during the "
                                    f"{label} velocity step (state {st.name})")
            rec = c.recorder_upload(s.opts.upload_rereads)
        finally:
            c.disable()
            for k, v in saved.items():
                c.write(k, 0, v)
        return velocity_step_record(label, s.model, dict(params),
                                    rec.column("velocity"),
                                    rec.column("velocity_reference"), rec.Ts)

    def baseline(self) -> Detail:
        s = self.s
        if self.velocity is None:
            self.noise()
        r = self.run_step("before", dict(zip(s.loop.param_names, s.previous.values)))
        s.result.velocity_before = r
        return r.to_dict()

    def verify(self) -> Detail:
        s = self.s
        if self.velocity is None:
            self.noise()
        r = self.run_step("after", s.design.params)
        s.result.velocity_after = r
        checks = velocity_verdict(r, self.thresholds, None, self.noise_pct)
        s.result.checks = tuple(checks)
        return {**r.to_dict(), "noise_tolerance_pct": self.noise_pct,
                "passed": all(ch.passed for ch in checks)}


WORKFLOWS: dict[str, type[_Workflow]] = {"lpp-pzc": _MoveWorkflow, "pid-pzc": _MoveWorkflow,
                                         "pfc-sac": _SquareWorkflow,
                                         VELOCITY_METHOD: _VelocityWorkflow}


def commission(network: canopen.Network, node_id: int,
               options: CommissionOptions | None = None,
               progress: Progress | None = None,
               on_progress: DetailedProgress | None = None,
               clock: BusClock | None = None) -> CommissionResult:
    """Commission drive ``node_id`` on ``network`` (see the module docstring).

    The cycles come from the bus clock ``clock``, by default the network's own
    (:func:`tuner.master.bus.open_network`, the service's bus loop): one SYNC producer
    per bus, so jobs on other drives of the bus may run at the same time.

    Never raises for what happens on the drive: the result's ``status`` is
    ``accepted``, ``rejected`` (the previous set is active, ``reason`` says why) or
    ``failed`` (an error; the previous set was committed back when the new one had
    become active). Bad options raise :class:`ConfigError` before anything is sent.

    ``progress(step, message)`` hears each step start and end; ``on_progress(step,
    message, detail)`` also hears the long waits piece by piece (``detail``: ``what``,
    ``done`` / ``total`` cycles, ``fraction`` of the wait, ``sim_s`` and ``wall_s`` of
    the step so far, ``job_sim_s`` since the run started), for a progress bar or a
    service's job record.
    """
    clk = clock if clock is not None else getattr(network, "clock", None)
    if not isinstance(clk, BusClock):
        raise ConfigError("commission needs the bus clock: open the network with "
                          "tuner.master.bus.open_network (or pass clock=)")
    return _Session(network, node_id, options or CommissionOptions(), progress, clk,
                    on_progress).run()
