"""Plane P and S standing waves in periodic lattices (docs/theory.md#why-both-wave-speeds-are-right).

lambda = 48 automata spacings along x (hex_y: 48 columns, lambda = 48 sqrt(3)/2 d = 41.6 d),
dt = 0.3 d/c_p. Expected phase-speed errors are O((d/lambda)^2): docs/theory.md#why-both-wave-speeds-are-right gives
-0.09 ... -0.21 % for P and |err| <= 0.05 % for S at this resolution (this code: square P
-0.12/-0.16/-0.21 %, hex_x P -0.09/-0.12/-0.15 %, hex_y P -0.12/-0.15/-0.21 % for
nu = 0.2/0.3/0.4, S within 0.04 %).
"""
import pytest

from hpc_mca.mca.verify import standing_wave_error

KINDS = ("square", "hex_x", "hex_y")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("nu", (0.2, 0.3, 0.4))
def test_p_and_s_speed(kind, nu):
    ep, _ = standing_wave_error(kind, nu, "P")
    es, _ = standing_wave_error(kind, nu, "S")
    # the project requirement: both continuum speeds within 1 %
    assert abs(ep) < 0.01 and abs(es) < 0.01
    # and the discrete dispersion of the prototype (section 1.10): P slow by 0.05..0.3 %,
    # S within +-0.06 % at ~48 automata per wavelength (the fit resolves ~1e-6)
    assert -3e-3 < ep < -5e-4
    assert abs(es) < 6e-4


def test_matches_prototype_table_nu03():
    """docs/theory.md#why-both-wave-speeds-are-right, nu = 0.3, lambda/d = 48: sq-x P -0.16 %, S 0.00 %, hex-x P -0.12 %,
    S -0.03 %. The table is quoted to 0.01 %; allow 0.015 % absolute."""
    for kind, pol, ref in (("square", "P", -0.16e-2), ("square", "S", 0.0),
                           ("hex_x", "P", -0.12e-2), ("hex_x", "S", -0.03e-2)):
        e, _ = standing_wave_error(kind, 0.3, pol)
        assert abs(e - ref) < 1.5e-4, (kind, pol, e)


@pytest.mark.parametrize("kind", ("square", "hex_x"))
def test_pair_spring_variant_gets_cp_wrong(kind):
    """Pair-spring DEM variant: no mean-stress term (D = 0), springs 2G (so c_s stays right).
    Then sigma = 2G eps for affine fields, c_p = sqrt(2G/rho) instead of sqrt((lambda+2G)/rho):
    -42 % at nu = 0.4 - far beyond the 1 % bar - while c_s is still within 1 %."""
    ep, _ = standing_wave_error(kind, 0.4, "P", D=0.0)
    es, _ = standing_wave_error(kind, 0.4, "S", D=0.0)
    assert abs(ep) > 0.01
    assert abs(ep - (0.5773502691896258 - 1.0)) < 0.01     # sqrt(2G/(lambda+2G)) - 1
    assert abs(es) < 0.01
