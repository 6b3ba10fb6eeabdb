#!/usr/bin/env python
"""Model no more than the scene needs: the contact spot as hybrid (grid bodies, automata only
in the contact layer) against the same contact spot with bodies of automata.

    python tools/friction_compare.py --out docs/friction_compare     # the README chart
    python tools/friction_compare.py [--scene full|short] [--time 4e-8] [--seeds 1 2 3 4]
        [--phases 1.5] [--by-phase]
        [--rules brittle|weak_weld|nobond|adhesive] [--layer 3e-8] [--pair-damping 0]
        [--no-absorber] [--top-absorber 0.5 4e10] [--elastic-bulk] [--all-grid] [--reuse]
        [--interface-damping 1.6e13 5e-9]
        [--variants mca_core hybrid_N1 hybrid_N3 all_mca mca_lower mca_upper ...]

Variants of one contact spot (materials, contact, loads and sensors of jobs/friction.toml;
``--scene full`` is close to its geometry, 225 x 165 nm, ``short`` to the README job's,
75 x 90 nm):

* ``mca_core`` : the bodies are automata like the contact layer; the support and the drive
  act on a 3-cell strip of grid (h = d) at each end, 7.5 nm of the 165 nm;
* ``hybrid_N1``: the bodies are Wilkins grid with h = d;
* ``hybrid_N3``: the bodies are grid with h = 3d (coarser away from the contact);
  ``hybrid_N3_band`` the same with the damping band next to its interfaces (BAND);
  ``hybrid_N2`` (diagnostic) with h = 2d; ``--interface-damping RATE BAND`` adds the
  hybrids' damping band next to the grid interfaces (``[mca] interface_damping``);
* ``all_mca``  : automata everywhere, the support and the drive on the outer rows of automata;
* diagnostics: ``mca_lower`` / ``mca_upper`` (one body in automata, the other on the grid),
  ``mca_core_top`` / ``mca_core_bottom`` (the grid strip at one end only).

The default rule set is ``brittle`` (the surface layer is elastic up to its 0.9 GPa fracture,
no welding): its quasi-fluid layer forms within the first nanoseconds, so a 40 ns window
compares steady sliding; with the jobs' ``weak_weld`` rules the layer takes ~23 ns to form and
the window is mostly running-in. The friction force is the force across the contact surface
(tests/test_friction.py), so the measure is the same in all. Per run: mean friction
coefficient (ratio of the mean forces after the first quarter, with its batch-means standard
error over whole roughness periods), main spectral peaks of the probe's v_x and v_y (Welch),
automata / zones, steps/s and wall time of the time loop (from the run's summary.json, so
``--reuse`` keeps them). A chaotic stick-slip record gives a mean that depends on the
realisation beyond its batch error, so each variant runs once per ``--seeds`` value: random
initial velocities of 1 mm/s (``[mca] velocity_noise``), far below any velocity of the run,
which the chaos of the sliding turns into independent realisations of the same statistics.
(Roughness phases are no substitute: a surface of amplitude 1 nm < d/2 cuts the lattice as a
square wave, so phases 1.5 and 3.0 give the same surface shifted by two columns, which the
h = 2d hybrid reproduces bit for bit.) The comparison uses the mean over the realisations and
the scatter between them. Writes OUT.csv (one row per run) and OUT.png.
"""
import argparse
import csv
import os
import re
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

D = 2.5e-9
VARIANTS = ("mca_core", "hybrid_N1", "hybrid_N3", "hybrid_N3_band", "all_mca")
BAND = (1.6e13, 5e-9)  # hybrid_N3_band: interface damping rate (1/s) and band thickness (m)
DIAGNOSTIC_VARIANTS = ("hybrid_N2", "mca_lower", "mca_upper", "mca_core_top", "mca_core_bottom")
F_BAND = (3e9, 1e11)   # Hz: body modes; above ~0.3 THz the automata's lattice modes
COMB = 4e9             # Hz: smoothing width of the envelope (two washboard lines)
NOISE = 1e-3           # m/s: initial velocity noise that tells realisations (--seeds) apart
# (width, lower body, contact layer, upper body), m: multiples of 3d so that h = 3d fits,
# widths whole roughness wavelengths (25 nm) so that the surface is periodic
SCENES = {"full": (2.25e-7, 1.05e-7, 1.5e-8, 4.5e-8),
          "short": (7.5e-8, 5.25e-8, 1.5e-8, 2.25e-8)}

MATERIALS = """
[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3
yield_stress = 1.0e9
hardening = 2.0e9

[[materials]]
name = "steel_surface"
density = 7800.0
young = 210e9
poisson = 0.3
yield_stress = 0.6e9
hardening = 1.0e9
fracture = "stress_intensity"
critical_stress_intensity = 0.9e9
friction = 0.3
bondable = true
bond_stress = 1.0e9
weld_factor = 0.5
"""


# contact-zone rule sets (the surface material): the jobs' weak welding (jobs/friction.toml),
# none (jobs/friction_nobond.toml), strong welding (jobs/friction_adhesive.toml), and a
# brittle surface (elastic up to fracture, no welding)
_WEAK_WELD = "bondable = true\nbond_stress = 1.0e9\nweld_factor = 0.5\n"
RULES = {"weak_weld": MATERIALS,
         "nobond": MATERIALS.replace(_WEAK_WELD, "bondable = false\n"),
         "adhesive": MATERIALS.replace(_WEAK_WELD, "bondable = true\nbond_stress = 0.5e9\n"
                                       "weld_factor = 1.0\n"),
         "brittle": MATERIALS.replace(_WEAK_WELD, "bondable = false\n").replace(
             "yield_stress = 0.6e9\nhardening = 1.0e9\n", "")}


def _block(name, kind, y0, y1, width, cell, extra=""):
    packing = 'packing = "square"\n' if kind == "mca" else ""
    return (f'[[blocks]]\nname = "{name}"\nkind = "{kind}"\n{packing}material = "steel"\n'
            f"x = [0.0, {width!r}]\ny = [{y0!r}, {y1!r}]\ncell = {cell!r}\n{extra}\n")


def variant(kind, end, scene="short", phase=0.0, absorber=None, pair_damping=0.0,
            layer=None, elastic_bulk=False, top_absorber=None, rules="weak_weld",
            interface_damping=None, seed=None):
    """Job text of one variant: kind in VARIANTS; end, s; phase of the roughness, rad;
    absorber: (thickness as a fraction of the lower body, rate 1/s) of a damping layer along
    the fixed bottom, or None; pair_damping: the bulk steel's pair damping rate (1/s) for
    automata (mca.damping), the counterpart of the grid's artificial viscosity; layer:
    thickness of the automata layer around the contact (m, a multiple of 3d; default the
    scene's), the bodies keep their outer faces; elastic_bulk: the bodies' steel does not
    yield (only the surface material is plastic); top_absorber: (thickness as a fraction of
    the upper body, rate 1/s) of a damping layer along the driven top that relaxes towards
    the drive's velocity, or None; rules: the contact zone's rule set (key of RULES);
    interface_damping: (rate 1/s, band thickness m or 0 for 3d) of the damping band next
    to the grid interfaces ([mca] interface_damping / interface_band), or None; seed: the
    realisation, random initial velocities of NOISE m/s from this seed ([mca]
    velocity_noise / seed), or None for none."""
    width, h_lo, h_layer, h_up = SCENES[scene]
    y_c = h_lo + 0.5 * h_layer
    y_top = h_lo + h_layer + h_up
    if layer is not None:
        h_lo, h_layer = y_c - 0.5 * layer, layer
        h_up = y_top - h_lo - h_layer
    # the roughness (1 nm < d/2) cuts the lattice as a square wave in the row on the mean
    # contact line: the node-centred lattices of the other variants have a row at y_c,
    # the cell-centred lattice of all_mca has its rows d/2 off, so its contact line moves
    # onto a row (without that the cut would be flat: two perfectly matched lattices)
    y_cut = y_c + 0.5 * D if kind == "all_mca" else y_c
    contact = (f'contact = {{ y = {y_cut!r}, amplitude = 1.0e-9, wavelength = 2.5e-8, '
               f'phase = {phase!r}, material = "steel_surface", layer = 3.0e-9 }}\n')
    text = (f'[job]\nname = "friction_{kind}"\ndescription = "contact spot, {kind}, '
            f'{scene} scene"\n\n[time]\nend = {end!r}\ncourant = 0.5\n\n[domain]\n'
            f"periodic_x = true\n{RULES[rules]}\n")
    if elastic_bulk:
        text = text.replace("yield_stress = 1.0e9\nhardening = 2.0e9\n", "", 1)
    if pair_damping:
        text = text.replace('poisson = 0.3\n', f"poisson = 0.3\npair_damping = "
                            f"{pair_damping!r}\n", 1)
    if kind == "all_mca":
        text += _block("bodies_and_layer", "mca", 0.0, y_top, width, D, contact)
    elif kind == "mca_lower":        # diagnostic: lower body in automata, upper on the grid
        text += _block("lower_body_and_layer", "mca", 0.0, h_lo + h_layer, width, D, contact)
        text += _block("upper_body", "grid", h_lo + h_layer, y_top, width, D)
    elif kind == "mca_upper":        # diagnostic: lower body on the grid, upper in automata
        text += _block("lower_body", "grid", 0.0, h_lo, width, D)
        text += _block("layer_and_upper_body", "mca", h_lo, y_top, width, D, contact)
    elif kind.startswith("mca_core"):
        # diagnostic: automata everywhere but a 3-cell strip of grid under each load
        # (mca_core), under the driven top only (_top) or on the fixed bottom only (_bottom)
        lo = 0.0 if kind == "mca_core_top" else 3 * D
        hi = y_top if kind == "mca_core_bottom" else y_top - 3 * D
        if lo > 0.0:
            text += _block("bottom_strip", "grid", 0.0, lo, width, D)
        text += _block("bodies_and_layer", "mca", lo, hi, width, D, contact)
        if hi < y_top:
            text += _block("top_strip", "grid", hi, y_top, width, D)
    elif kind == "all_grid":
        # the layer on the grid as well, in the surface material (a grid cannot cut links)
        text += _block("lower_body", "grid", 0.0, h_lo, width, D)
        text += _block("contact_layer", "grid", h_lo, h_lo + h_layer, width, D).replace(
            'material = "steel"', 'material = "steel_surface"')
        text += _block("upper_body", "grid", h_lo + h_layer, y_top, width, D)
    else:
        h = int(kind[len("hybrid_N")]) * D
        if kind.endswith("_band") and interface_damping is None:
            interface_damping = BAND
        text += _block("lower_body", "grid", 0.0, h_lo, width, h)
        text += _block("contact_layer", "mca", h_lo, h_lo + h_layer, width, D, contact)
        text += _block("upper_body", "grid", h_lo + h_layer, y_top, width, h)
    text += ("[grid]\nviscosity_linear = 0.1\nviscosity_quadratic = 1.0\nhourglass = 0.05\n\n"
             '[[boundaries]]\nside = "bottom"\ntype = "fixed"\n\n'
             '[[boundaries]]\nside = "top"\ntype = "velocity"\n'
             'vx = { type = "ramp", value = 10.0, rise = 2.0e-10 }\n\n'
             '[[boundaries]]\nside = "top"\ntype = "traction"\n'
             'ty = { type = "ramp", value = -5.0e8, rise = 2.0e-10 }\n\n')
    if absorber is not None:
        frac, rate = absorber
        text += (f'[[absorbers]]\nside = "bottom"\nthickness = {frac * SCENES[scene][1]!r}\n'
                 f"rate = {rate!r}\n\n")
    if top_absorber is not None:
        frac, rate = top_absorber
        text += (f'[[absorbers]]\nside = "top"\nthickness = {frac * SCENES[scene][3]!r}\n'
                 f'rate = {rate!r}\nvx = {{ type = "ramp", value = 10.0, rise = 2.0e-10 }}\n\n')
    mca = ""
    if interface_damping is not None and kind.startswith("hybrid"):
        rate, band = interface_damping
        mca += f"interface_damping = {rate!r}\ninterface_band = {band!r}\n"
    if seed is not None:
        mca += f"velocity_noise = {NOISE!r}\nseed = {int(seed)}\n"
    if mca:
        text += f"[mca]\n{mca}\n"
    h_body = SCENES[scene][1]                      # sensors stay where they are
    for name, y in (("probe", 0.5 * h_body), ("probe_near_contact", h_body - 2 * D),
                    ("upper", y_top - 0.5 * h_up)):
        text += f'[[sensors]]\nname = "{name}"\nx = {0.5 * width!r}\ny = {y!r}\n\n'
    return text + "[output]\nsensor_interval = 2\n"


def tag(kind, phase, seed=None):
    """Run name of a variant at a roughness phase (rad) or a noise seed."""
    return f"{kind}_p{phase:g}" if seed is None else f"{kind}_s{seed}"


def _run_job(text, workdir, name):
    """Write the job text to WORKDIR/NAME.toml and run it into WORKDIR/NAME on one process:
    (output directory, CompletedProcess, wall time in s)."""
    job = os.path.join(workdir, f"{name}.toml")
    with open(job, "w") as f:
        f.write(text)
    out = os.path.join(workdir, name)
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "hpc_mca", "run", job, "--out", out,
                          "--overwrite"], capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=ROOT))
    return out, res, time.perf_counter() - t0


def run(kind, end, workdir, scene, phase, absorber, pair_damping, layer=None,
        elastic_bulk=False, top_absorber=None, rules="weak_weld", interface_damping=None,
        seed=None):
    """Run one variant into WORKDIR/<tag> (see :func:`tag`); raises RuntimeError if it
    fails."""
    name = tag(kind, phase, seed)
    _, res, _ = _run_job(variant(kind, end, scene, phase, absorber, pair_damping, layer,
                                 elastic_bulk, top_absorber, rules, interface_damping, seed),
                         workdir, name)
    if res.returncode != 0:
        raise RuntimeError(f"{name}: {res.stderr.strip()}")


def envelope_peak(psd, width=COMB, band=None):
    """Frequency (Hz) of the maximum of the PSD smoothed over ``width`` Hz, refined by a
    parabola through the three points around it, inside ``band`` (Hz).

    Sliding one square lattice over another at V makes a comb of lines at multiples of
    V/(2d) (2 GHz here: the washboard of the automata); which line is strongest depends on
    small changes of the modal envelope, so the strongest line alone is a poor measure of
    the bodies' resonance. Smoothing over one comb spacing leaves the envelope."""
    band = band or F_BAND
    f = np.asarray(psd["frequency"].values, dtype=float)
    p = np.asarray(psd.values, dtype=float)
    df = f[1] - f[0]
    w = max(1, int(round(width / df)))
    sm = np.convolve(p, np.ones(w) / w, mode="same")
    idx = np.flatnonzero((f >= band[0]) & (f <= band[1]))
    k = idx[np.argmax(sm[idx])]
    if 0 < k < len(f) - 1:
        a, b, c = np.log(sm[k - 1:k + 2])
        den = a - 2 * b + c
        if den < 0:
            return float(f[k] + 0.5 * df * (a - c) / den)
    return float(f[k])


def all_grid_run(end, workdir, scene, absorber):
    """The same spot all on the grid: (time it stopped at or NaN, last message line)."""
    out, res, _ = _run_job(variant("all_grid", end, scene, 0.0, absorber), workdir, "all_grid")
    msg = (res.stderr.strip().splitlines() or ["finished"])[-1]
    from hpc_mca.analysis import open_run
    t_stop = float("nan")
    if res.returncode != 0:
        ds = open_run(out).sensors
        t_stop = float(ds.time.values[-1]) if ds is not None and ds.time.size else 0.0
    return t_stop, msg


def measure(out, discard=0.25):
    """Friction statistics and probe peaks of one run directory (dict)."""
    import json

    from hpc_mca.analysis import open_run
    from hpc_mca.analysis.friction import friction_statistics
    from hpc_mca.analysis.spectra import find_peaks_labelled, welch_psd

    ds = open_run(out).sensors
    st = friction_statistics(ds, discard=discard)
    t = ds.time.values
    late = ds.isel(time=np.flatnonzero(t >= t[0] + discard * (t[-1] - t[0])))
    peaks, env = {}, {}
    for comp in ("vx", "vy"):
        psd = welch_psd(late[comp].sel(sensor="probe"))
        found = find_peaks_labelled(psd, n=1, fmin=F_BAND[0], fmax=F_BAND[1])
        peaks[comp] = found[0][0] if found else float("nan")
        env[comp] = envelope_peak(psd)
    with open(os.path.join(out, "summary.json")) as f:
        s = json.load(f)
    return {"mu": st["mu_ratio_of_means"], "mu_stderr": st["mu_stderr"],
            "friction_force": st["friction_force_mean"],
            "normal_force": st["normal_force_mean"],
            "qfl_nm": st["qfl_thickness_mean"] / 1e-9,
            "peak_vx_GHz": peaks["vx"] / 1e9, "peak_vy_GHz": peaks["vy"] / 1e9,
            "envelope_vx_GHz": env["vx"] / 1e9, "envelope_vy_GHz": env["vy"] / 1e9,
            "automata": s["automata"], "zones": s["zones"], "steps": s["steps"],
            "wall_s": s["wall_s"]}


def merged_rows(workdir, variants):
    """Measurements of every finished run in WORKDIR of the given variants, in their order
    and then by seed or phase."""
    rows = []
    for kind in variants:
        found = []
        for name in os.listdir(workdir):
            m = re.fullmatch(re.escape(kind) + r"_(s|p)([0-9.eE+-]+)", name)
            if m and os.path.exists(os.path.join(workdir, name, "summary.json")):
                found.append((m.group(1), float(m.group(2)), name))
        for how, value, name in sorted(found):
            r = measure(os.path.join(workdir, name))
            r.update(variant=kind, phase=value if how == "p" else np.nan,
                     seed=int(value) if how == "s" else -1, run=name)
            rows.append(r)
    return rows


def summarise(rows):
    """Per variant: mean over the realisations of mu and peaks, their scatter (std) and
    cost."""
    out = {}
    for kind in dict.fromkeys(r["variant"] for r in rows):
        sel = [r for r in rows if r["variant"] == kind]
        mus = np.array([r["mu"] for r in sel])
        out[kind] = {
            "mu": float(mus.mean()),
            "mu_scatter": float(mus.std(ddof=1)) if len(sel) > 1 else float("nan"),
            "mu_sem": (float(mus.std(ddof=1) / np.sqrt(len(sel))) if len(sel) > 1
                       else float(sel[0]["mu_stderr"])),
            "peak_vx_GHz": float(np.mean([r["peak_vx_GHz"] for r in sel])),
            "peak_vy_GHz": float(np.mean([r["peak_vy_GHz"] for r in sel])),
            "envelope_vx_GHz": float(np.mean([r["envelope_vx_GHz"] for r in sel])),
            "envelope_vy_GHz": float(np.mean([r["envelope_vy_GHz"] for r in sel])),
            "steps_per_s": float(np.mean([r["steps"] / r["wall_s"] for r in sel])),
            "wall_s": float(np.mean([r["wall_s"] for r in sel])),
            "automata": sel[0]["automata"], "zones": sel[0]["zones"]}
    return out


def chart(summary, path, title):
    """The chart of the runs, from the CSV written beside it (hpc_mca.analysis.variants:
    per-realisation dots, means ± standard errors, readable variant names)."""
    from hpc_mca.analysis.variants import plot_variants

    plot_variants(os.path.splitext(path)[0] + ".csv", title).savefig(path, dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", choices=sorted(SCENES), default="full")
    ap.add_argument("--time", type=float, default=4e-8, help="simulated time per run, s")
    ap.add_argument("--phases", type=float, nargs="+", default=[1.5],
                    help="roughness phase(s), rad: the first one for the seeded realisations, "
                    "all of them with --by-phase")
    ap.add_argument("--variants", nargs="+", choices=VARIANTS + DIAGNOSTIC_VARIANTS,
                    default=list(VARIANTS))
    ap.add_argument("--out", default="friction_compare")
    ap.add_argument("--reuse", action="store_true",
                    help="measure existing run directories instead of running")
    ap.add_argument("--merge", action="store_true",
                    help="run nothing: measure and chart every run directory in OUT_runs "
                    "(of the --variants), e.g. after invocations with different seeds")
    ap.add_argument("--absorber", type=float, nargs=2, metavar=("FRACTION", "RATE"),
                    default=(0.45, 4e10), help="damping layer along the fixed bottom: "
                    "thickness as a fraction of the lower body, rate (1/s); default 0.45 4e10")
    ap.add_argument("--no-absorber", action="store_true")
    ap.add_argument("--rules", choices=sorted(RULES), default="brittle",
                    help="contact-zone rule set (surface material); default brittle")
    ap.add_argument("--top-absorber", type=float, nargs=2, metavar=("FRACTION", "RATE"),
                    default=None, help="damping layer along the driven top, relaxing towards "
                    "the drive's velocity: thickness as a fraction of the upper body, rate")
    ap.add_argument("--layer", type=float, default=None, metavar="M",
                    help="thickness of the hybrids' automata layer, m (multiple of 7.5e-9)")
    ap.add_argument("--elastic-bulk", action="store_true",
                    help="the bodies' steel does not yield (only the contact's surface layer)")
    ap.add_argument("--all-grid", action="store_true",
                    help="also run the spot all on the grid (reports where and why it stops)")
    ap.add_argument("--pair-damping", type=float, default=2e11, metavar="BETA",
                    help="pair damping of the bulk steel's automata, 1/s (default 2e11)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4],
                    help="realisations: random initial velocities (NOISE m/s) from these "
                    "seeds, at the first of --phases (default 1 2 3 4)")
    ap.add_argument("--by-phase", action="store_true",
                    help="one realisation per roughness phase instead (note: a surface of "
                    "amplitude < d/2 on the lattice is a square wave, so phases that shift "
                    "it by whole columns give the same surface)")
    ap.add_argument("--interface-damping", type=float, nargs=2, default=None,
                    metavar=("RATE", "BAND"), help="damping band next to the grid "
                    "interfaces of the hybrids: rate (1/s) and thickness (m, 0 = 3d)")
    args = ap.parse_args()
    absorber = None if args.no_absorber else tuple(args.absorber)
    workdir = os.path.abspath(args.out + "_runs")
    os.makedirs(workdir, exist_ok=True)
    if args.merge:
        rows, realisations = merged_rows(workdir, args.variants), []
        if not rows:
            sys.exit(f"error: --merge: no finished run of {' '.join(args.variants)} in "
                     f"{workdir}")
    else:
        # realisations: one run per noise seed at the first phase, or per roughness phase
        rows = []
        realisations = [(ph, None) for ph in args.phases] if args.by_phase else \
            [(args.phases[0], sd) for sd in args.seeds]
    for phase, seed in realisations:
        for kind in args.variants:
            name = tag(kind, phase, seed)
            if not (args.reuse and os.path.exists(os.path.join(workdir, name, "summary.json"))):
                run(kind, args.time, workdir, args.scene, phase, absorber, args.pair_damping,
                    args.layer, args.elastic_bulk, args.top_absorber, args.rules,
                    args.interface_damping, seed)
            out = os.path.join(workdir, name)
            m = measure(out)
            m.update(variant=kind, phase=phase, seed=-1 if seed is None else seed, run=name)
            rows.append(m)
            print(f"{name:14s} mu = {m['mu']:.4f} ± {m['mu_stderr']:.4f}  peaks vx "
                  f"{m['peak_vx_GHz']:.2f} GHz, vy {m['peak_vy_GHz']:.2f} GHz (envelope "
                  f"{m['envelope_vx_GHz']:.2f} / {m['envelope_vy_GHz']:.2f})  QFL "
                  f"{m['qfl_nm']:.2f} nm  {m['automata']} automata + {m['zones']} zones, "
                  f"{m['steps']} steps, {m['wall_s']:.1f} s", flush=True)
    with open(args.out + ".csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary = summarise(rows)
    ref = summary[args.variants[0]]
    for kind, s in summary.items():
        print(f"{kind:10s} mu = {s['mu']:.4f} (s.e. {s['mu_sem']:.4f}, scatter "
              f"{s['mu_scatter']:.4f})  envelope peaks {s['envelope_vx_GHz']:.2f} / "
              f"{s['envelope_vy_GHz']:.2f} "
              f"GHz  {s['steps_per_s']:.0f} steps/s", end="")
        if kind != args.variants[0]:
            print(f"  vs {args.variants[0]}: mu {s['mu'] / ref['mu'] - 1:+.1%}, peaks "
                  f"{s['envelope_vx_GHz'] / ref['envelope_vx_GHz'] - 1:+.1%} / "
                  f"{s['envelope_vy_GHz'] / ref['envelope_vy_GHz'] - 1:+.1%}, "
                  f"x{ref['wall_s'] / s['wall_s']:.2f} cheaper", end="")
        print()
    if args.merge:
        counts = [sum(r["variant"] == k for r in rows) for k in summary]
        what = ", ".join(str(c) for c in counts) + " realisations"
    else:
        what = f"{len(args.phases)} roughness phase(s)" if args.by_phase else \
            f"{len(args.seeds)} seed(s)"
    title = f"contact spot, {args.scene} scene, {args.time * 1e9:g} ns x {what} per variant"
    if args.all_grid:
        t_stop, msg = all_grid_run(args.time, workdir, args.scene, absorber)
        note = (f"all-grid: stopped at t = {t_stop * 1e9:.2f} ns ({10.0 * t_stop * 1e9:.0f} "
                f"nm of sliding): {msg.replace('error: simulation stopped: ', '')[:120]}"
                if np.isfinite(t_stop) else f"all-grid: {msg}")
        print(note)
        title += "\n" + note
    try:
        chart(summary, args.out + ".png", title)
    except ImportError:
        return
    print(f"wrote {args.out}.csv, {args.out}.png")


if __name__ == "__main__":
    main()
