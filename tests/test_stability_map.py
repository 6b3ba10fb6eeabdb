"""Pins the stability boundary of each method (tools/stability_map.py): the defaults sit on
the stable side with margin, and past the limit the run stops with a message."""
import os
import sys

import pytest

from helpers import ROOT

sys.path.insert(0, os.path.join(ROOT, "tools"))
from stability_map import probe  # noqa: E402

STOPS = ("energy growth", "overlap", "inverted", "non-finite")


@pytest.mark.parametrize("method,n_sub,packing", [("grid", 1, "square"), ("mca", 1, "square"),
                                                  ("hybrid", 1, "square"),
                                                  ("hybrid", 2, "square"),
                                                  ("hybrid", 1, "hex_x")])
def test_stability_boundary(method, n_sub, packing):
    # C multiplies each method's stable step (h/c_p; min(d/c_p, dt_rot) for automata), so
    # the theory puts the limit at C = 1 for all (docs/theory.md#automata-stable-time-step, #grid-stable-time-step, #interface-reflection: the joint does
    # not lower the MCA limit; the hex joint, hex_x rows on the interface: stable at 0.95,
    # stopped at 1.0, as the hex automata alone, 0.95 / 1.05). White noise for 2000 steps:
    # an unstable mode grows by far more than the 10 % energy-growth bar even 5 % past the
    # limit.
    kw = dict(packing=packing)
    assert probe(method, 0.5, n_sub, **kw)[0], "the default Courant factor must be stable"
    assert probe(method, 0.95, n_sub, **kw)[0], \
        "margin: 0.95 (the job limit is 0.8 with automata)"
    ok, why = probe(method, 1.1, n_sub, **kw)
    assert not ok and why, f"{method} {packing}: C = 1.1 must be caught"
    assert any(w in why for w in STOPS)


@pytest.mark.slow
@pytest.mark.parametrize("n_sub,stable,unstable", [(2, 0.95, 1.1), (3, 0.75, 0.9)])
def test_substepped_joint_is_stable_where_the_previous_scheme_was_not(monkeypatch, n_sub,
                                                                      stable, unstable):
    # [mca] substeps = N with d = h/N (the grid at N x the automata's step): the interface
    # nodes sub-stepped with the automata are stable from white noise at the default C = 0.5
    # and up to 0.95 (N = 2) / 0.75 (N = 3: an impulse method's resonance, the grid's kick
    # once per N automata steps, stops it at 0.8); the previous scheme (coupled automata at
    # the nodes' old velocity, mean force returned; tests/test_substeps.py) grew already at
    # 0.5 for N = 2 and 3.
    from hpc_mca.engine.stepper import Stepper
    from test_substeps import previous_scheme

    kw = dict(substeps=n_sub)
    assert probe("hybrid", 0.5, n_sub, **kw)[0]
    assert probe("hybrid", stable, n_sub, **kw)[0]
    ok, why = probe("hybrid", unstable, n_sub, **kw)
    assert not ok and any(w in why for w in STOPS), why
    monkeypatch.setattr(Stepper, "_mca_substeps", previous_scheme())
    ok, why = probe("hybrid", 0.5, n_sub, **kw)
    assert not ok and any(w in why for w in STOPS), why


@pytest.mark.slow
@pytest.mark.parametrize("n_sub,unstable", [(3, 0.8), (4, 0.8), (6, 0.75), (8, 0.6)])
def test_job_limit_of_the_substepped_joint_is_its_measured_limit(n_sub, unstable):
    # the Courant factor a job may ask for with [mca] substeps = N at a grid/automata joint
    # (hpc_mca.config SUBSTEP_COURANT_LIMITS; a larger one is an input error) is stable from
    # white noise, and the next step of 0.05 above it is not (so the bound is no looser than
    # it must be, and the job-file limit of 0.8 for automata would let these grow): the
    # bound falls with N (measured stable / growing: 0.77 / 0.8, 0.75 / 0.8, 0.7 / 0.75,
    # 0.55 / 0.6 for N = 3, 4, 6, 8)
    from hpc_mca.config.sections import SUBSTEP_COURANT_LIMITS

    limit = SUBSTEP_COURANT_LIMITS[n_sub]
    assert abs(unstable - limit - 0.05) < 1e-12
    assert probe("hybrid", limit, n_sub, substeps=n_sub)[0], (n_sub, limit)
    ok, why = probe("hybrid", unstable, n_sub, substeps=n_sub)
    assert not ok and any(w in why for w in STOPS), (n_sub, unstable, why)
