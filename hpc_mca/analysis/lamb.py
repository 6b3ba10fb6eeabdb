"""Analytic surface response of the 2D Lamb problem (line load on an elastic half-plane).

Problem
-------
Plane strain, homogeneous isotropic elastic half-plane ``z >= 0`` (``z`` points DOWN into the
medium), traction-free surface ``z = 0``.  A vertical line force per unit length
``force * f(t)`` (N/m) acts at ``x = 0`` and pushes INTO the medium (+z), i.e. the surface
tractions are ``sigma_zz(x, 0, t) = -force * f(t) * delta(x)`` and ``sigma_xz(x, 0, t) = 0``.
The medium is at rest for ``t < source_start`` (``f`` must vanish there).  This module returns
the surface displacement or particle velocity ``(u_x, u_z)`` at a receiver ``(x, 0)``;
``u_z > 0`` is downwards (into the medium).

Method (Cagniard-de Hoop, docs/theory.md#lamb-problem)
-------------------------------------------------
With slownesses ``a = 1/cp``, ``b = 1/cs``, ``xi_R = 1/c_R``, ``X = |x|``, ``mu = rho cs^2``::

    u_z(x, t) = F b^2/(pi mu) PV int_a^inf G_z(xi) f(t - xi X) dxi
    u_x(x, t) = sgn(x) [ F/(pi mu) int_a^b G_x(xi) f(t - xi X) dxi
                         + F N_R/(2 mu R'_w) f(t - xi_R X) ]

    a < xi < b:  A = sqrt(xi^2 - a^2), beta = sqrt(b^2 - xi^2),
                 Q = (b^2 - 2 xi^2)^4 + 16 xi^4 A^2 beta^2,
                 G_z = -A (b^2 - 2 xi^2)^2 / Q,   G_x = 2 xi A beta b^2 (b^2 - 2 xi^2) / Q
    xi > b:      B = sqrt(xi^2 - b^2), R = (2 xi^2 - b^2)^2 - 4 xi^2 A B,
                 G_z = -A / R  (simple pole at xi_R),  G_x = 0
    N_R = b^2 - 2 xi_R^2 + 2 A(xi_R) B(xi_R),   R'_w = -(dR/dxi)(xi_R) / (2 xi_R).

These formulas were re-derived here from the frequency-wavenumber solution of the surface
problem (potentials, Laplace transform in t, Fourier transform in x, contour rotated onto the
imaginary slowness axis) and agree with docs/theory.md; they are checked independently by the tests
(``tests/test_lamb_analytic.py``): Flamant static limits of both components, Rayleigh-pole
amplitude ratio equal to the Rayleigh eigenmode H/V ratio, and a full-waveform comparison with
a numerically evaluated frequency-wavenumber integral.

Numerics.  Every integral is evaluated as a weighted sum ``sum_j W_j f(t - xi_j X)`` over fixed
slowness nodes, so the singularities of the kernels are handled once, exactly, and the source is
only ever sampled (never differentiated or interpolated):

* ``[a, b]``: ``xi = a + (b - a)(1 - cos theta)/2`` removes the square-root end-point
  singularities (``A``, ``beta``); composite Gauss-Legendre in ``theta``.
* ``[b, 2 xi_R - b]``: pole subtraction, ``G_z = C/(xi - xi_R) + r(xi)`` with
  ``C = -A(xi_R)/R'(xi_R)``; the regular remainder ``r`` is integrated with
  ``xi = b + s^2`` (removes the ``sqrt(xi - b)`` of ``B``), and the principal value of the pole
  term over the interval symmetric about ``xi_R`` is evaluated exactly as
  ``int_0^d [f(t - (xi_R + s) X) - f(t - (xi_R - s) X)] / s ds`` (a regular integrand).
* ``[2 xi_R - b, (t_max - source_start)/X]``: composite Gauss-Legendre, panels growing
  geometrically away from the pole then uniform; ``R`` is evaluated in a rationalised form free
  of the catastrophic cancellation of ``(2 xi^2 - b^2)^2 - 4 xi^2 A B`` at large ``xi``.

The panel width in time (``xi X``) is at most ``6 * source_dt`` with 8 Gauss points per panel,
so the result is accurate for any source that is smooth on the scale ``source_dt`` (default:
the mean sampling interval of ``t``): relative L2 error ~3e-7 with 5 samples per Ricker period
and ~1e-10 with 10 or more, at |x| = 10 dominant S wavelengths.  Cost: one evaluation of the
source per (time sample, node) in the band where the source is nonzero; about 0.01-0.02 s per
receiver for 2000 samples (Ricker, one CPU core).

All quantities are SI: m, s, kg/m^3, Pa, N/m.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import brentq

__all__ = [
    "rayleigh_speed",
    "rayleigh_hv_ratio",
    "rayleigh_pulse_coefficients",
    "ricker",
    "ricker_derivative",
    "lamb_surface_response",
    "lamb_surface_response_spread",
]

_GL_ORDER = 8
_GL_X, _GL_W = np.polynomial.legendre.leggauss(_GL_ORDER)
_PANEL_DT_FACTOR = 6.0  # panel width in time, in units of source_dt
_BLOCK = 64  # time samples per block of source evaluations


# --------------------------------------------------------------------------------------------
# Rayleigh wave
# --------------------------------------------------------------------------------------------
def _check_speeds(cp: float, cs: float) -> tuple[float, float]:
    cp = float(cp)
    cs = float(cs)
    if not (cs > 0.0 and cp > cs and math.isfinite(cp)):
        raise ValueError(f"need 0 < cs < cp, got cp={cp!r}, cs={cs!r}")
    return cp, cs


def _rayleigh_zeta(eta2: float) -> float:
    """Root zeta = (c_R/c_s)^2 in (0, 1) of zeta^3 - 8 zeta^2 + (24 - 16 eta2) zeta - 16 (1 - eta2).

    ``eta2 = (cs/cp)^2``.  This cubic is the rationalised Rayleigh equation
    ``(2 - zeta)^2 = 4 sqrt(1 - eta2 zeta) sqrt(1 - zeta)``; on (0, 1) it has exactly one root,
    the Rayleigh root (value -16 (1 - eta2) < 0 at 0, +1 at 1).
    """

    def cubic(z: float) -> float:
        return ((z - 8.0) * z + (24.0 - 16.0 * eta2)) * z - 16.0 * (1.0 - eta2)

    return brentq(cubic, 0.0, 1.0, xtol=1e-16, rtol=4.0 * np.finfo(float).eps, maxiter=200)


def rayleigh_speed(cp: float, cs: float) -> float:
    """Rayleigh-wave speed c_R (m/s) of a half-plane with P speed ``cp`` and S speed ``cs`` (m/s).

    Root 0 < c_R < cs of the Rayleigh equation
    ``(2 - xi^2)^2 = 4 sqrt(1 - eta^2 xi^2) sqrt(1 - xi^2)``, ``xi = c_R/cs``, ``eta = cs/cp``
    (docs/theory.md#rayleigh-waves), solved to machine precision.
    """
    cp, cs = _check_speeds(cp, cs)
    return cs * math.sqrt(_rayleigh_zeta((cs / cp) ** 2))


def rayleigh_hv_ratio(cp: float, cs: float) -> float:
    """Surface amplitude ratio |u_x/u_z| (dimensionless) of the Rayleigh eigenmode.

    ``H/V = (2 - xi^2 - 2 p q) / (p xi^2)`` with ``xi = c_R/cs``, ``p = sqrt(1 - (c_R/cp)^2)``,
    ``q = sqrt(1 - xi^2)``, from the free-surface eigenvector of the potentials
    (docs/theory.md#rayleigh-waves).  About 0.68 for nu = 0.25.
    """
    cp, cs = _check_speeds(cp, cs)
    cr = rayleigh_speed(cp, cs)
    xi2 = (cr / cs) ** 2
    p = math.sqrt(1.0 - (cr / cp) ** 2)
    q = math.sqrt(1.0 - xi2)
    return (2.0 - xi2 - 2.0 * p * q) / (p * xi2)


# --------------------------------------------------------------------------------------------
# Kernels (slowness domain).  a = 1/cp, b = 1/cs, all in s/m.
# --------------------------------------------------------------------------------------------
def _kernels_body(xi: np.ndarray, a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    """G_z, G_x on a < xi < b (units (s/m)^-3)."""
    xi2 = xi * xi
    A2 = np.maximum(xi2 - a * a, 0.0)
    beta2 = np.maximum(b * b - xi2, 0.0)
    A = np.sqrt(A2)
    beta = np.sqrt(beta2)
    c = b * b - 2.0 * xi2
    Q = c**4 + 16.0 * xi2 * xi2 * A2 * beta2
    return -A * c * c / Q, 2.0 * xi * A * beta * b * b * c / Q


def _rayleigh_function(xi: np.ndarray, a: float, b: float) -> np.ndarray:
    """R(xi) = (2 xi^2 - b^2)^2 - 4 xi^2 A B for xi >= b, in a cancellation-free form.

    R = P(u) / D(u), u = xi^2, with P(u) = 16 (a^2 - b^2) u^3 + 8 b^2 (3 b^2 - 2 a^2) u^2
    - 8 b^6 u + b^8  (= (2u - b^2)^4 - 16 u^2 (u - a^2)(u - b^2)) and
    D(u) = (2u - b^2)^2 + 4 u A B > 0.
    """
    u = xi * xi
    a2, b2 = a * a, b * b
    AB = np.sqrt(np.maximum(u - a2, 0.0) * np.maximum(u - b2, 0.0))
    P = ((16.0 * (a2 - b2) * u + 8.0 * b2 * (3.0 * b2 - 2.0 * a2)) * u - 8.0 * b2**3) * u + b2**4
    D = (2.0 * u - b2) ** 2 + 4.0 * u * AB
    return P / D


def _rayleigh_constants(a: float, b: float, xiR: float) -> tuple[float, float]:
    """Pole constants: C = -A(xi_R)/R'(xi_R) (u_z) and N_R/(2 R'_w) (u_x)."""
    A = math.sqrt(xiR * xiR - a * a)
    B = math.sqrt(xiR * xiR - b * b)
    # dR/dxi of R = (2 xi^2 - b^2)^2 - 4 xi^2 A B, with A' = xi/A, B' = xi/B
    dR = 8.0 * xiR * (2.0 * xiR**2 - b * b) - 8.0 * xiR * A * B - 4.0 * xiR**3 * (B / A + A / B)
    Rw = -dR / (2.0 * xiR)
    NR = b * b - 2.0 * xiR**2 + 2.0 * A * B
    return -A / dR, NR / (2.0 * Rw)


def rayleigh_pulse_coefficients(cp: float, cs: float, rho: float, force: float = 1.0
                                ) -> tuple[float, float]:
    """Amplitudes (m per unit source) of the Rayleigh pulse in the surface response.

    Returns ``(cx, cz)`` such that the Rayleigh part of the surface displacement is
    ``u_x = sgn(x) * cx * f(t - |x|/c_R)`` and ``u_z = cz * Hf(t - |x|/c_R)`` where
    ``Hf(t) = (1/pi) PV int f(t - s)/s ds`` is the Hilbert transform of the source.
    ``cx = F N_R/(2 mu R'_w)``, ``cz = F b^2 C / mu``.  ``|cx/cz|`` equals
    :func:`rayleigh_hv_ratio`.
    """
    cp, cs = _check_speeds(cp, cs)
    mu = float(rho) * cs * cs
    a, b = 1.0 / cp, 1.0 / cs
    C, px = _rayleigh_constants(a, b, 1.0 / rayleigh_speed(cp, cs))
    return force * px / mu, force * b * b * C / mu


# --------------------------------------------------------------------------------------------
# Sources
# --------------------------------------------------------------------------------------------
def ricker(t, f0: float, delay: float):
    """Unit-amplitude Ricker wavelet (dimensionless), shape of ``t``.

    ``(1 - 2 (pi f0 tau)^2) exp(-(pi f0 tau)^2)``, ``tau = t - delay`` (s), ``f0`` peak
    frequency (Hz).  Value 1 at ``t = delay``; below 1e-8 of the peak for ``|tau| > 1.5/f0``.
    """
    arg = (math.pi * f0 * (np.asarray(t, dtype=float) - delay)) ** 2
    return (1.0 - 2.0 * arg) * np.exp(-arg)


def ricker_derivative(t, f0: float, delay: float):
    """Time derivative (1/s) of :func:`ricker`, shape of ``t``.

    ``-2 (pi f0)^2 tau (3 - 2 (pi f0 tau)^2) exp(-(pi f0 tau)^2)``.
    """
    tau = np.asarray(t, dtype=float) - delay
    k2 = (math.pi * f0) ** 2
    arg = k2 * tau * tau
    return -2.0 * k2 * tau * (3.0 - 2.0 * arg) * np.exp(-arg)


# --------------------------------------------------------------------------------------------
# Quadrature nodes
# --------------------------------------------------------------------------------------------
def _panels(edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss-Legendre nodes/weights on consecutive intervals given by ``edges``."""
    lo, hi = edges[:-1, None], edges[1:, None]
    half = 0.5 * (hi - lo)
    nodes = (0.5 * (hi + lo) + half * _GL_X[None, :]).ravel()
    weights = (half * _GL_W[None, :]).ravel()
    return nodes, weights


def _uniform_edges(lo: float, hi: float, n: int) -> np.ndarray:
    return np.linspace(lo, hi, max(int(n), 1) + 1)


def _lamb_nodes(X: float, a: float, b: float, xiR: float, xi_max: float, width: float):
    """Slowness nodes and weights: u_z ~ sum wz f(t - xi X), u_x ~ sum wx f(t - xi X).

    ``width`` is the maximal panel width in time (s).  Returns (xi, wz, wx), where the sums
    approximate ``PV int_a^xi_max G_z f dxi`` and ``int_a^b G_x f dxi + pi N_R/(2 R'_w) f(t - xi_R X)``.
    """
    C, px = _rayleigh_constants(a, b, xiR)
    xs, wzs, wxs = [], [], []

    # 1) [a, b], xi = a + (b - a)(1 - cos th)/2 ; time width of a th-panel <= X (b-a)/2 dth
    n1 = max(8, math.ceil(math.pi * X * (b - a) / (2.0 * width)))
    th, wth = _panels(_uniform_edges(0.0, math.pi, n1))
    xi = a + 0.5 * (b - a) * (1.0 - np.cos(th))
    jac = 0.5 * (b - a) * np.sin(th) * wth
    gz, gx = _kernels_body(xi, a, b)
    xs.append(xi)
    wzs.append(gz * jac)
    wxs.append(gx * jac)

    # 2) [b, xc], xc = 2 xi_R - b: regular remainder r = G_z - C/(xi - xi_R), xi = b + s^2
    d = xiR - b
    smax = math.sqrt(2.0 * d)
    n2 = max(6, math.ceil(X * 2.0 * smax * smax / width))
    s, ws = _panels(_uniform_edges(0.0, smax, n2))
    xi = b + s * s
    A = np.sqrt(xi * xi - a * a)
    r = -A / _rayleigh_function(xi, a, b) - C / (xi - xiR)
    xs.append(xi)
    wzs.append(r * 2.0 * s * ws)
    wxs.append(np.zeros_like(xi))

    # 3) C * PV int_b^xc f/(xi - xi_R) = C int_0^d [f(t-(xi_R+s)X) - f(t-(xi_R-s)X)]/s ds
    n3 = max(4, math.ceil(X * d / width))
    sg, wsg = _panels(_uniform_edges(0.0, d, n3))
    xs += [xiR + sg, xiR - sg]
    wzs += [C * wsg / sg, -C * wsg / sg]
    wxs += [np.zeros_like(sg), np.zeros_like(sg)]

    # 4) tail [xc, xi_max]: geometric growth away from the pole, then uniform (time width)
    xc = xiR + d
    if xi_max > xc:
        h_uni = width / X
        edges = [xc]
        e = xc
        while e < xi_max:
            h = min(h_uni, 0.5 * (e - xiR))
            if h >= h_uni:
                break
            e = min(e + h, xi_max)
            edges.append(e)
        if e < xi_max:
            edges.extend(_uniform_edges(e, xi_max, math.ceil((xi_max - e) / h_uni))[1:])
        xi, w = _panels(np.asarray(edges))
        A = np.sqrt(xi * xi - a * a)
        xs.append(xi)
        wzs.append(-A / _rayleigh_function(xi, a, b) * w)
        wxs.append(np.zeros_like(xi))

    # 5) Rayleigh pole of u_x: + pi N_R/(2 R'_w) f(t - xi_R X)
    xs.append(np.array([xiR]))
    wzs.append(np.zeros(1))
    wxs.append(np.array([math.pi * px]))
    return np.concatenate(xs), np.concatenate(wzs), np.concatenate(wxs)


# --------------------------------------------------------------------------------------------
# Public response functions
# --------------------------------------------------------------------------------------------
def lamb_surface_response(
    x: float,
    t,
    cp: float,
    cs: float,
    rho: float,
    source: Callable,
    source_derivative: Callable | None = None,
    quantity: str = "velocity",
    force: float = 1.0,
    *,
    source_start: float = 0.0,
    source_end: float | None = None,
    source_dt: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Surface response of the 2D Lamb problem at one receiver (Cagniard-de Hoop, see module doc).

    Parameters
    ----------
    x : float
        Receiver offset from the load along the surface (m); any sign, nonzero.
    t : array_like, shape (nt,)
        Times (s) at which the response is wanted.
    cp, cs : float
        P and S wave speeds (m/s), plane strain, ``0 < cs < cp``.
    rho : float
        Density (kg/m^3); shear modulus ``mu = rho cs^2`` (Pa).
    source : callable
        Dimensionless source time function ``f(t)``, vectorised over numpy arrays; the load is
        ``force * f(t)`` (N/m).  Must vanish for ``t < source_start`` and be smooth (no jumps or
        kinks) on the time scale ``source_dt``.
    source_derivative : callable, optional
        ``df/dt`` (1/s), vectorised; required for ``quantity="velocity"``.
    quantity : {"velocity", "displacement"}
        Output surface particle velocity (m/s) or displacement (m).
    force : float
        Load amplitude per unit length (N/m), positive = pushing into the medium (+z).
    source_start : float, keyword-only
        Time (s) before which the source is zero (default 0).  The slowness integral is
        truncated at ``(max(t) - source_start)/|x|``.
    source_end : float, keyword-only, optional
        Time (s) after which the source (or, for velocity, its derivative) is zero, e.g.
        ``delay + 2/f0`` for a Ricker (below 1e-15 of its peak beyond).  Only speeds the
        computation up (the source is then evaluated on a band of nodes); ``None`` (default)
        means the source never ends (step, ramp).
    source_dt : float, keyword-only
        Time scale (s) on which the source is smooth (a sampling interval that resolves it);
        quadrature panels are ``6 * source_dt`` wide in time.  Default: the mean spacing of
        ``t``.

    Returns
    -------
    (u_x, u_z) : tuple of ndarray, each shape (nt,)
        Horizontal and vertical surface velocity (m/s) or displacement (m); ``u_z > 0`` is into
        the medium (down), ``u_x`` is odd in ``x`` (``sgn(x)`` factor of docs/theory.md#lamb-problem: for a
        static push it points towards the load).
    """
    cp, cs = _check_speeds(cp, cs)
    if not rho > 0:
        raise ValueError(f"rho must be positive, got {rho!r}")
    x = float(x)
    if x == 0.0 or not math.isfinite(x):
        raise ValueError("receiver offset x must be finite and nonzero (the load point is singular)")
    if quantity == "velocity":
        if source_derivative is None:
            raise ValueError('quantity="velocity" needs source_derivative (df/dt)')
        fun = source_derivative
    elif quantity == "displacement":
        fun = source
    else:
        raise ValueError(f'quantity must be "velocity" or "displacement", got {quantity!r}')

    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError("t must be a non-empty 1-D array")
    if source_dt is None:
        if t.size < 2 or t[-1] == t[0]:
            raise ValueError("source_dt is required when t does not define a sampling interval")
        source_dt = abs(t[-1] - t[0]) / (t.size - 1)
    source_dt = float(source_dt)
    if not source_dt > 0:
        raise ValueError("source_dt must be positive")

    X = abs(x)
    a, b = 1.0 / cp, 1.0 / cs
    xiR = 1.0 / rayleigh_speed(cp, cs)
    xi_max = (float(t.max()) - source_start) / X
    xi, wz, wx = _lamb_nodes(X, a, b, xiR, xi_max, _PANEL_DT_FACTOR * source_dt)
    tau = xi * X
    order = np.argsort(tau)
    tau, wz, wx = tau[order], wz[order], wx[order]
    t_end = math.inf if source_end is None else float(source_end)

    # f(t_i - tau_j) vanishes unless source_start <= t_i - tau_j <= source_end: evaluate the
    # source only on the band of nodes that can contribute to each block of time samples.
    uz = np.zeros_like(t)
    ux = np.zeros_like(t)
    idx = np.argsort(t, kind="stable")
    ts = t[idx]
    for i0 in range(0, ts.size, _BLOCK):
        tb = ts[i0:i0 + _BLOCK]
        j_lo = int(np.searchsorted(tau, tb[0] - t_end, "left"))
        j_hi = int(np.searchsorted(tau, tb[-1] - source_start, "right"))
        if j_hi > j_lo:
            tj = tau[j_lo:j_hi]
            fm = np.asarray(fun(tb[:, None] - tj[None, :]), dtype=float)
            uz[idx[i0:i0 + _BLOCK]] = fm @ wz[j_lo:j_hi]
            ux[idx[i0:i0 + _BLOCK]] = fm @ wx[j_lo:j_hi]

    mu = float(rho) * cs * cs
    uz *= force * b * b / (math.pi * mu)
    ux *= math.copysign(1.0, x) * force / (math.pi * mu)
    return ux, uz


def lamb_surface_response_spread(
    x: float,
    t,
    cp: float,
    cs: float,
    rho: float,
    source: Callable,
    source_derivative: Callable | None = None,
    quantity: str = "velocity",
    force: float = 1.0,
    offsets: Sequence[float] | None = None,
    weights: Sequence[float] | None = None,
    **kwargs,
) -> tuple[np.ndarray, np.ndarray]:
    """Surface response for a load spread over several surface points (superposition).

    ``u(x, t) = sum_k weights[k] * lamb_surface_response(x - offsets[k], t, ...)``: point ``k``
    carries the load ``weights[k] * force * f(t)`` (N/m) at ``x = offsets[k]`` (m), so the total
    load is ``force * sum(weights)``.  For a grid load spread over three nodes of spacing ``h``
    use ``offsets=(-h, 0, h)``, ``weights=(0.25, 0.5, 0.25)``.  Other arguments (and the
    keyword-only ``source_start``, ``source_dt``) as :func:`lamb_surface_response`; no offset
    may coincide with ``x``.  Returns ``(u_x, u_z)``, each shape ``(len(t),)``.
    """
    if offsets is None or weights is None:
        raise ValueError("offsets and weights are required")
    offsets = np.atleast_1d(np.asarray(offsets, dtype=float))
    weights = np.atleast_1d(np.asarray(weights, dtype=float))
    if offsets.shape != weights.shape or offsets.ndim != 1:
        raise ValueError("offsets and weights must be 1-D sequences of equal length")
    t = np.asarray(t, dtype=float)
    ux = np.zeros_like(t)
    uz = np.zeros_like(t)
    for off, w in zip(offsets, weights):
        if w == 0.0:
            continue
        dux, duz = lamb_surface_response(x - off, t, cp, cs, rho, source, source_derivative,
                                         quantity, force, **kwargs)
        ux += w * dux
        uz += w * duz
    return ux, uz
