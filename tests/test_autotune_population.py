"""A seeded subset of bench/autotune.py's population (12 plants, one of them hopeless),
each emulated and commissioned with the defaults over the virtual bus: every accepted
set meets the margin constraints on the TRUE plant (python-control, independently of
the design code path), none is unstable or rests on a non-minimum-phase model, and the
hopeless plant is refused with a reason. The acceptance rate is printed, not asserted
(the bench reports it against the issue's goal)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from test_autotune import assert_meets, true_margins

pytestmark = [pytest.mark.bus, pytest.mark.slow]

_spec = importlib.util.spec_from_file_location(
    "bench_autotune", Path(__file__).resolve().parents[1] / "bench" / "autotune.py")
assert _spec is not None and _spec.loader is not None
bench = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = bench                 # dataclasses look their module up
_spec.loader.exec_module(bench)


@pytest.mark.timeout(1800)
def test_population_subset_accepted_sets_meet_the_constraints_on_the_true_plant():
    cases = bench.population(25, 7)
    subset = cases[:11] + [c for c in cases if c.hopeless][:1]
    assert len(subset) >= 10 and any(c.hopeless for c in subset)
    rows = []
    for case in subset:
        r = bench.run_case(case)
        rows.append(r)
        if case.hopeless:
            assert r["status"] != "accepted" and r["reason"], r
        if r["status"] == "accepted":
            m = true_margins(case.true, "lpp", _params(case, r))
            assert_meets(m, tol=0.0)
            assert not r["nmp_model"]
        else:
            assert r["reason"]
    s = bench.summary(rows)
    print(s)
    assert s["accepted_unstable_on_true_plant"] == 0
    assert s["accepted_meeting_constraints_on_true_plant"] == s["accepted"]


def _params(case, row):
    return row["params"]
