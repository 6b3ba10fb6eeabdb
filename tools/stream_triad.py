#!/usr/bin/env python
"""Bandwidth and compute ceilings of one core, for the roofline of the automata kernels.

Exact command (from the repository root, on a machine as quiet as you can get):

    .venv/bin/python tools/stream_triad.py [--n 40000000] [--repeat 10] [--json out.json]

Bandwidth (numba, one thread, arrays far larger than the last-level cache):

* ``triad``  a[i] = b[i] + s * c[i]   (STREAM's triad)
* ``copy``   a[i] = b[i]
* ``read``   sum of b[i] (a read-only stream; the sum runs in 4 interleaved partial sums
             so that the add latency does not limit it)

Two byte counts are printed for the kernels that store: STREAM's convention (triad 24 B per
element: two loads and one store) and the traffic the memory really carries on a
write-allocate cache (triad 32 B: the store's cache line is read first). The roofline of the
automata kernels counts bytes the same way as the second column (a stored array costs its
read-for-ownership as well), so the ceiling to compare with is the write-allocate triad
figure. Best of ``--repeat`` runs (STREAM's rule: the fastest run is the one least disturbed).

Compute ceilings (one core, float64):

* the clock is measured with a chain of dependent adds: each add must wait for the previous
  one, so the chain runs at 1 add per add latency; with the latency of the core's floating-
  point adder (``--add-latency``, cycles; 3 on AMD Zen 2/3/4 and Intel since Skylake) that
  gives cycles per second;
* the peak without FMA contraction (the kernels are compiled without it: bitwise results)
  is (multiply ports + add ports) x lanes flops per cycle: ``--mul-ports``/``--add-ports``
  (2 and 2 on Zen 3: two FMUL/FMA pipes, two FADD pipes), lanes = 1 for scalar code and
  ``--simd-bytes`` / 8 for vector code (32: AVX2);
* both are also measured: independent scalar multiply-add chains (``scalar``) and a
  vectorised elementwise multiply-add over an L1-resident array (``simd``); and the divide
  and square-root throughput (scalar and vectorised), which bound the pair kernels.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
from numba import njit


# ---------------------------------------------------------------------------------- memory
@njit(cache=True)
def triad(a, b, c, s):
    for i in range(a.shape[0]):
        a[i] = b[i] + s * c[i]


@njit(cache=True)
def copy(a, b):
    for i in range(a.shape[0]):
        a[i] = b[i]


@njit(cache=True)
def read(b):
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    s3 = 0.0
    n4 = b.shape[0] // 4 * 4
    for i in range(0, n4, 4):
        s0 += b[i]
        s1 += b[i + 1]
        s2 += b[i + 2]
        s3 += b[i + 3]
    for i in range(n4, b.shape[0]):
        s0 += b[i]
    return s0 + s1 + s2 + s3


def best_time(fn, repeat):
    fn()                                    # compile / load the cache, touch the pages
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts), float(np.median(ts))


def bandwidth(n, repeat):
    """GB/s (1e9 B/s) of triad, copy and read over float64 arrays of ``n`` elements."""
    a = np.zeros(n)
    b = np.full(n, 1.0)
    c = np.full(n, 2.0)
    out = {}
    for name, fn, stream_b, real_b in (
            ("triad", lambda: triad(a, b, c, 3.0), 24, 32),
            ("copy", lambda: copy(a, b), 16, 24),
            ("read", lambda: read(b), 8, 8)):
        tmin, tmed = best_time(fn, repeat)
        out[name] = {"stream_GBs": stream_b * n / tmin / 1e9,
                     "write_allocate_GBs": real_b * n / tmin / 1e9,
                     "median_write_allocate_GBs": real_b * n / tmed / 1e9,
                     "bytes_per_element": [stream_b, real_b]}
    return out


# ---------------------------------------------------------------------------------- compute
@njit(cache=True)
def add_chain(n, x):
    """n dependent adds (alternating signs keep x bounded): n * latency cycles."""
    for _ in range(n // 2):
        x = x + 1.0
        x = x - 1.0
    return x


@njit(cache=True)
def scalar_muladd(n, a, b):
    """8 independent chains of x = x*a + b (one multiply, one add each): 16 n flops."""
    x0 = 1.0
    x1 = 1.1
    x2 = 1.2
    x3 = 1.3
    x4 = 1.4
    x5 = 1.5
    x6 = 1.6
    x7 = 1.7
    for _ in range(n):
        x0 = x0 * a + b
        x1 = x1 * a + b
        x2 = x2 * a + b
        x3 = x3 * a + b
        x4 = x4 * a + b
        x5 = x5 * a + b
        x6 = x6 * a + b
        x7 = x7 * a + b
    return x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7


@njit(cache=True)
def simd_muladd(n, y, a, b):
    """n sweeps of y[i] = y[i]*a + b over an L1-resident y (elementwise: LLVM vectorises
    it without reassociation): 2 n y.size flops."""
    for _ in range(n):
        for i in range(y.shape[0]):
            y[i] = y[i] * a + b
    return y[0]


@njit(cache=True)
def scalar_div(n, a):
    """8 independent divide chains: 8 n divides (bounded by the divider's throughput)."""
    x0 = 1.0
    x1 = 1.1
    x2 = 1.2
    x3 = 1.3
    x4 = 1.4
    x5 = 1.5
    x6 = 1.6
    x7 = 1.7
    for _ in range(n):
        x0 = a / x0
        x1 = a / x1
        x2 = a / x2
        x3 = a / x3
        x4 = a / x4
        x5 = a / x5
        x6 = a / x6
        x7 = a / x7
    return x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7


@njit(cache=True)
def simd_div(n, y, a):
    for _ in range(n):
        for i in range(y.shape[0]):
            y[i] = a / y[i]
    return y[0]


@njit(cache=True)
def simd_sqrt(n, y, z):
    for _ in range(n):
        for i in range(y.shape[0]):
            z[i] = np.sqrt(y[i])
    return z[0]


@njit(cache=True)
def scalar_sqrt(n, y):
    """Square roots of independent values, one at a time (the loop is not vectorised: the
    running sum depends on every root)."""
    s = 0.0
    for _ in range(n):
        for i in range(y.shape[0]):
            s += np.sqrt(y[i] + s * 0.0)
    return s


def compute(add_latency, mul_ports, add_ports, simd_bytes, repeat):
    n = 20_000_000
    t, _ = best_time(lambda: add_chain(n, 0.5), repeat)
    hz = n * add_latency / t
    lanes = simd_bytes // 8
    out = {"clock_GHz": hz / 1e9, "add_latency_cycles": add_latency,
           "peak_scalar_GFs": (mul_ports + add_ports) * hz / 1e9,
           "peak_simd_GFs": (mul_ports + add_ports) * lanes * hz / 1e9,
           "ports": {"mul": mul_ports, "add": add_ports, "simd_lanes": lanes}}
    m = 5_000_000
    t, _ = best_time(lambda: scalar_muladd(m, 0.999, 1e-3), repeat)
    out["measured_scalar_GFs"] = 16 * m / t / 1e9
    y = np.full(512, 1.0)
    k = 40_000
    t, _ = best_time(lambda: simd_muladd(k, y, 0.999, 1e-3), repeat)
    out["measured_simd_GFs"] = 2 * k * y.size / t / 1e9
    t, _ = best_time(lambda: scalar_div(m, 1.0000001), repeat)
    out["scalar_div_per_ns"] = 8 * m / t / 1e9
    y = np.linspace(1.0, 2.0, 512)
    k = 20_000
    t, _ = best_time(lambda: simd_div(k, y, 1.0000001), repeat)
    out["simd_div_per_ns"] = k * y.size / t / 1e9
    z = np.empty_like(y)
    t, _ = best_time(lambda: simd_sqrt(k, y, z), repeat)
    out["simd_sqrt_per_ns"] = k * y.size / t / 1e9
    t, _ = best_time(lambda: scalar_sqrt(k // 4, y), repeat)
    out["scalar_sqrt_per_ns"] = (k // 4) * y.size / t / 1e9
    for key in ("scalar_div_per_ns", "simd_div_per_ns", "simd_sqrt_per_ns",
                "scalar_sqrt_per_ns"):
        out[key.replace("_per_ns", "_cycles_each")] = hz / 1e9 / out[key]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=40_000_000,
                    help="elements per array (default 4e7: 320 MB each, >> L3)")
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--add-latency", type=float, default=3.0,
                    help="cycles of a dependent float64 add (3 on Zen 2/3/4, Skylake+)")
    ap.add_argument("--mul-ports", type=int, default=2)
    ap.add_argument("--add-ports", type=int, default=2)
    ap.add_argument("--simd-bytes", type=int, default=32, help="vector width (32: AVX2)")
    ap.add_argument("--json", help="write the results to this file")
    args = ap.parse_args(argv)
    if args.n < 1000 or args.repeat < 1:
        print("stream_triad: --n must be >= 1000 and --repeat >= 1", file=sys.stderr)
        return 2
    load0 = os.getloadavg()
    bw = bandwidth(args.n, args.repeat)
    cp = compute(args.add_latency, args.mul_ports, args.add_ports, args.simd_bytes,
                 args.repeat)
    load1 = os.getloadavg()
    print(f"load average before {load0[0]:.2f}, after {load1[0]:.2f} (2 cores: > 1 means "
          f"another job shared the machine)")
    print(f"arrays of {args.n:.3g} float64 ({args.n * 8 / 1e6:.0f} MB each), best of "
          f"{args.repeat}")
    print(f"{'kernel':8s} {'STREAM GB/s':>12s} {'write-alloc GB/s':>17s} {'median':>8s}")
    for k, v in bw.items():
        print(f"{k:8s} {v['stream_GBs']:12.2f} {v['write_allocate_GBs']:17.2f} "
              f"{v['median_write_allocate_GBs']:8.2f}")
    print(f"clock {cp['clock_GHz']:.3f} GHz (dependent adds x {args.add_latency:g} cycles)")
    print(f"peak float64 without FMA: scalar {cp['peak_scalar_GFs']:.1f} GF/s "
          f"({args.mul_ports} mul + {args.add_ports} add ports), SIMD "
          f"{cp['peak_simd_GFs']:.1f} GF/s (x {cp['ports']['simd_lanes']} lanes)")
    print(f"measured: scalar mul+add {cp['measured_scalar_GFs']:.1f} GF/s, vectorised "
          f"{cp['measured_simd_GFs']:.1f} GF/s")
    print(f"divide: scalar {cp['scalar_div_cycles_each']:.2f} cycles each, vectorised "
          f"{cp['simd_div_cycles_each']:.2f}; sqrt: scalar {cp['scalar_sqrt_cycles_each']:.2f}"
          f", vectorised {cp['simd_sqrt_cycles_each']:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"bandwidth": bw, "compute": cp, "n": args.n, "repeat": args.repeat,
                       "loadavg": [load0, load1]}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
