"""Commissioning without the bus: what the workflow of :mod:`tuner.master.commission`
computes between its I/O steps.

Pure (no canopen, python-can or Zenoh; no clock): every function here takes arrays,
models and records and returns records, so it is tested without a drive.

* :mod:`~tuner.commissioning.options` -- :class:`CommissionOptions` and the defaults per
  method (thresholds, verification move, settle times);
* :mod:`~tuner.commissioning.design` -- the controller set of ``lpp-pzc`` / ``pid-pzc``
  on a model, the identification bootstrap set;
* :mod:`~tuner.commissioning.sac` -- the ``pfc-sac`` design, its square wave, figures and
  verdict;
* :mod:`~tuner.commissioning.move` -- the verification move, its prediction, figures and
  verdict;
* :mod:`~tuner.commissioning.velocity` -- the velocity loop's ``velocity-pi`` design with
  its margins, the velocity step's prediction, figures and verdict;
* :mod:`~tuner.commissioning.checks` -- the pass/fail :class:`Check`;
* :mod:`~tuner.commissioning.records` -- the drive records (identity, loop, parameter
  set) and the :class:`CommissionResult` with its JSON form.
"""
