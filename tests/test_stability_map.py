"""Pins the stability boundary of each method (tools/stability_map.py): the defaults sit on
the stable side with margin, and past the limit the run stops with a message."""
import os
import sys

import pytest

from helpers import ROOT

sys.path.insert(0, os.path.join(ROOT, "tools"))
from stability_map import probe  # noqa: E402


@pytest.mark.parametrize("method,n_sub", [("grid", 1), ("mca", 1), ("hybrid", 1),
                                          ("hybrid", 2)])
def test_stability_boundary(method, n_sub):
    # C multiplies each method's stable step (h/c_p; min(d/c_p, dt_rot) for automata), so
    # the theory puts the limit at C = 1 for all (PHYSICS.md 1.9, 2.10, 3.4: the joint does
    # not lower the MCA limit). White noise for 2000 steps: an unstable mode grows by far
    # more than the 10 % energy-growth bar even 5 % past the limit.
    assert probe(method, 0.5, n_sub)[0], "the default Courant factor must be stable"
    assert probe(method, 0.95, n_sub)[0], "margin: 0.95 (the job limit is 0.8 with automata)"
    ok, why = probe(method, 1.1, n_sub)
    assert not ok and why, f"{method}: C = 1.1 must be caught"
    assert any(w in why for w in ("energy growth", "overlap", "inverted", "non-finite"))
