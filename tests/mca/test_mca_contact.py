"""Unlinked contacts (docs/theory.md#coulomb-contacts), bonding (1.14) and the overlap guard."""
import numpy as np
import pytest

from hpc_mca.mca import CONTACT, LINKED, NEAR, MCAError, MCASystem, Material, make_packing

NX, NY = 10, 4


def _bar(two_blocks, mat, kind="square"):
    """Two NX x NY blocks side by side (periodic in y), facing columns exactly one d apart
    (h = 0: touching, no force), or one monolithic 2NX block as the linked reference."""
    if two_blocks:
        pk = [make_packing(kind, NX, NY, 1.0, (0.0, 0.0), periodic=(False, True)),
              make_packing(kind, NX, NY, 1.0, (float(NX), 0.0), periodic=(False, True))]
    else:
        pk = [make_packing(kind, 2 * NX, NY, 1.0, (0.0, 0.0), periodic=(False, True))]
    s = MCASystem(mat, pk)
    x = s.a["x"]
    left, right = np.isclose(x, x.min()), np.isclose(x, x.max())
    s.a["coupled"][left | right] = 1
    return s, left, right


def _drive(s, right, delta, T, t):
    """Right end displacement u = -delta/2 (1 - cos 2 pi t/T) on [0, T] (press and release)
    then +delta/2 (1 - cos 2 pi (t-T)/T) on [T, 2T] (pull): velocity is continuous."""
    w = 2 * np.pi / T
    v = -0.5 * delta * w * np.sin(w * t) if t < T else 0.5 * delta * w * np.sin(w * (t - T))
    s.a["vx"][right] = v


def _interface(s):
    p = s.p
    n_left = NX * NY
    return (p["gid_i"] < n_left) & (p["gid_j"] >= n_left)


def test_blocks_transmit_compression_not_tension():
    mat = Material.from_G_nu(1.0, 0.3, 1.0, mu=0.5)
    two, lt, rt = _bar(True, mat)
    mono, lm, rm = _bar(False, mat)
    L = 2 * NX
    T = 40 * L / mat.cp          # quasi-static press/pull cycle (40 transit times per phase)
    delta = 2e-3 * L
    dt = two.stable_dt(0.5)
    f_two, f_mono, sig_max = [], [], -np.inf
    while two.time < 2 * T:
        for s, r in ((two, rt), (mono, rm)):
            _drive(s, r, delta, T, s.time)
            s.step(dt, advance_coupled=True)
        f_two.append(np.sum(two.a["fx"][rt]))
        f_mono.append(np.sum(mono.a["fx"][rm]))
        ip = _interface(two)
        act = ip & (two.p["state"] >= 0)
        if act.any():
            sig_max = max(sig_max, two.p["sig_ij"][act].max(), two.p["sig_ji"][act].max())
    f_two, f_mono = np.array(f_two), np.array(f_mono)
    t = dt * np.arange(1, f_two.size + 1)
    press = t < T
    peak = np.max(np.abs(f_mono[press]))
    pull = ~press
    # compression: contacts obey the same incremental law as links, so the two-block bar
    # carries the monolithic force; differences are O(strain) geometric terms of the
    # contact start (q reset at touch) ~ 2e-3: tolerance 1 % of the peak force
    assert np.max(np.abs(f_two[press] - f_mono[press])) < 0.01 * peak
    print(f"contact: max |F_two - F_mono| / peak in compression = "
          f"{np.max(np.abs(f_two[press] - f_mono[press])) / peak:.2e}, "
          f"max |F_two| / peak in tension = {np.max(np.abs(f_two[pull])) / peak:.2e}")
    # tension: the monolithic bar pulls back with about the same peak, the split bar only
    # carries the inertial force m u'' of the free right block (<= 0.6 % of the peak here)
    # plus the ringing left by the release: tolerance 3 % of the peak (measured 1.4 %)
    assert np.max(np.abs(f_mono[pull])) > 0.8 * peak
    assert np.max(np.abs(f_two[pull])) < 0.03 * peak
    # no interface contact ever carried tension, and all have separated at the end
    assert sig_max <= 0.0
    ip = _interface(two)
    assert np.all(two.p["state"][ip] == NEAR)
    assert np.all(two.p["sig_ij"][ip] == 0) and np.all(two.p["tau_ij"][ip] == 0)


def test_bonding_of_pressed_contacts():
    """Bondable material: pressed contacts link once -sigma >= sigma_bond (1.14); then the
    interface transmits tension like the monolithic bar."""
    m0 = Material.from_G_nu(1.0, 0.3, 1.0)
    peak_stress = m0.M * 2e-3            # ~ stress of the press phase below
    mat = Material.from_G_nu(1.0, 0.3, 1.0, bondable=True, sigma_bond=0.3 * peak_stress,
                             weld_factor=0.5)
    two, lt, rt = _bar(True, mat)
    L = 2 * NX
    T = 40 * L / mat.cp
    dt = two.stable_dt(0.5)
    while two.time < 1.75 * T:
        _drive(two, rt, 2e-3 * L, T, two.time)
        two.step(dt, advance_coupled=True)
    ip = _interface(two)
    assert two.n_bonded == NY
    assert np.all(two.p["state"][ip & (two.p["strength"] == 0.5)] == LINKED)
    assert np.sum(ip & (two.p["state"] == LINKED)) == NY
    assert np.all(two.p["sig_ij"][ip & (two.p["state"] == LINKED)] > 0)      # in tension now
    assert np.sum(two.a["fx"][rt]) < -0.3 * peak_stress * NY


def test_friction_coefficient():
    """A 2-row block pressed on a 2-row substrate (periodic in x, flat square-lattice faces),
    then its top row driven sideways. During sliding every interface contact sits on the
    Coulomb limit and the measured force ratio |F_x|/F_y transmitted through the interface
    must equal mu within 2 %. The slide is limited to 6e-3 d: the contact normals then tilt
    by phi < 6e-3 rad, whose geometric contribution phi (1 + mu^2)/mu to the ratio stays
    below 2 % (measured: 0.2-1.4 %); sliding further, discrete flat faces interlock."""
    mu = 0.3
    mat = Material.from_G_nu(1.0, 0.3, 1.0, mu=mu)
    nx = 16
    s = MCASystem(mat, [make_packing("square", nx, 2, 1.0, (0.0, 0.0), periodic=(True, False)),
                        make_packing("square", nx, 2, 1.0, (0.0, 2.0), periodic=(True, False))])
    n_low = 2 * nx
    y0 = s.a["y"].copy()
    bottom, top = np.isclose(y0, 0.5), np.isclose(y0, 3.5)
    s.a["coupled"][bottom | top] = 1
    dt = s.stable_dt(0.5)
    H = 4.0
    t_press, t_slide = 60 * H / mat.cp, 200 * H / mat.cp
    press, slide = 4e-3, 6e-3
    ratios = []
    while s.time < t_press + t_slide:
        t = s.time
        s.a["vy"][top] = -press / t_press * (1 - np.cos(2 * np.pi * t / t_press)) if t < t_press else 0.0
        s.a["vx"][top] = slide / t_slide if t >= t_press else 0.0
        s.step(dt, advance_coupled=True)
        p = s.p
        ip = (p["state"] == CONTACT) & (p["gid_i"] < n_low) & (p["gid_j"] >= n_low)
        sh = 0.5 * (p["sig_ij"] + p["sig_ji"])[ip]
        th = 0.5 * (p["tau_ij"] + p["tau_ji"])[ip]
        S, ex, ey = p["S"][ip], p["nx"][ip], p["ny"][ip]
        fx = -np.sum(S * (sh * ex - th * ey))     # force on the upper block (n: lower -> upper)
        fy = -np.sum(S * (sh * ey + th * ex))
        sliding = ip.sum() == nx and np.all(np.abs(th) >= mu * np.abs(sh) * (1 - 1e-12))
        if sliding:
            ratios.append(-fx / fy)
    ratios = np.array(ratios)
    assert ratios.size > 500                # a long sliding window was reached
    assert np.all(np.abs(ratios / mu - 1) < 0.02)
    print(f"friction: mean F_t/F_n = {ratios.mean():.5f} (mu = {mu}), "
          f"range {ratios.min():.5f} .. {ratios.max():.5f}")


def test_overlap_guard_raises():
    """Automata pushed closer than overlap_frac (q0_ij + q0_ji) stop the run with MCAError
    naming both gids, in the stage-by-stage step() and in the driver run()."""
    mat = Material.from_G_nu(1.0, 0.3, 1.0)
    for use_run in (False, True):
        a = make_packing("square", 1, 1, 1.0, (0.0, 0.0))
        b = make_packing("square", 1, 1, 1.0, (1.05, 0.0))      # 0.05 d gap
        s = MCASystem(mat, [a, b])
        dt = s.stable_dt(0.5)
        s.a["vx"][1] = -0.6 / dt       # closes the gap and overlaps 0.55 d in one step
        with pytest.raises(MCAError, match=r"automata 0 and 1 overlap: r = .* < 0\.5 at step 1"):
            for _ in range(3):
                if use_run:
                    s.run(1, dt)
                else:
                    s.step(dt)
