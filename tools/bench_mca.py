#!/usr/bin/env python
"""Throughput of the serial MCA core, and the same bonded lattice in LAMMPS and ESyS-Particle.

Exact commands (from the repository root; the comparison codes are Debian packages, the
MPI alternatives are pinned first so that installing Open MPI does not take ``mpiexec`` away
from MPICH, which the project's mpi4py uses):

    # hpc_mca only: 1e5 and 1e6 automata, square and hex_x, 1 rank, median of 3
    /work/venv/bin/python tools/bench_mca.py

    # with the comparison codes
    update-alternatives --set mpirun /usr/bin/mpirun.mpich
    apt-get update && apt-get install -y --no-install-recommends lammps esys-particle
    /work/venv/bin/python tools/bench_mca.py --lammps --esys [--json out.json]

    # bitwise regression check of the kernels (dump with the old code, compare with the new)
    /work/venv/bin/python tools/bench_mca.py --bitwise-dump /tmp/mca_ref.npz
    /work/venv/bin/python tools/bench_mca.py --bitwise-compare /tmp/mca_ref.npz

What is timed
-------------
hpc_mca: ``MCASystem.run(steps, dt)`` on a doubly periodic lattice of automata (d = 1, G = 1,
nu = 0.3, rho = 1; elastic, or with ``--physics full`` von Mises plasticity, Drucker-Prager
fracture, friction and bonding), random velocities and spins of rms ``--vel`` x c_p,
dt = stable_dt(0.5), contacts on, default skin (0.1 d), neighbour rebuilds included (their
count is printed). A warm-up run loads the numba cache first. Reported: automaton-steps per
second per core, median of ``--repeat`` runs and the spread (min-max), and the memory per
automaton from the array sizes (automaton fields, pair fields incl. NEAR candidates, CSR
adjacency).

LAMMPS (``lmp``, serial, 1 core): the same lattice (same positions, bonds = the MCA linked
pairs), 2D, atom_style bond, bond_style harmonic, velocity-Verlet ``fix nve`` + enforce2d,
neighbor skin 0.1 d with ``neigh_modify delay 0 every 1 check yes``, ``newton on``,
velocities of the same rms displacement per step. Two runs: bonds only (``pair_style
none``), and bonds + a short-range repulsive contact pair style (``pair_style soft`` with
cutoff d, bonded pairs excluded by ``special_bonds lj 0 1 1``, which is what MCA does: linked
pairs carry no extra contact). Time = LAMMPS' own "Loop time" (time-stepping loop only).

ESyS-Particle (``esysparticle`` under Open MPI's ``mpirun.openmpi -np 2``: 1 worker + the
master process, which ESyS always needs and which polls on the second core): the same
lattice of RotSphere particles (r = d/2) in 2D, linked by rotational bonds (``RotBondPrms``:
normal, shear, torsion, bending springs) between the lattice neighbours, plus a
``RotFrictionPrms`` contact group for unbonded touching pairs (excluded for bonded ones),
verletDist 0.1 d. Periodic in x; periodic in y only when Ly is a whole number of ESyS grid
cells (square: yes; hex_x: no, y is open and the bonds across y are dropped). Time = wall
time of one ``sim.run()`` after two warm-up steps, measured inside tools/esys/
bonded_lattice.py (time-stepping only; particle, bond and velocity set-up not timed). One
launch per repeat (``--esys-repeat-large`` launches for >= 5e5 particles, default 1).

Notes: a square lattice with central harmonic bonds only is a mechanism (no shear
stiffness), so LAMMPS' square runs drift slowly and rebuild their neighbour lists now and
then; MCA pairs have shear stiffness. LAMMPS needs no neighbour list for "bonds" (pair_style
none); "bonds+contacts" builds the full list (cut-off d + skin) every rebuild.

If a comparison code is not installed or fails, the table says so (with the reason) instead
of failing. ``--ranks``: only 1 rank for now; the MPI figure (2 ranks) is to be added by the
author of the MPI layer (``hpc_mca/mca/distributed.py``).

Timings on the shared 2-core machine are noisy: compare ratios from one invocation.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HERE = os.path.dirname(os.path.abspath(__file__))


def _import_mca(root):
    if root not in sys.path:
        sys.path.insert(0, root)
    import hpc_mca.mca as M
    import hpc_mca.mca.kernels  # noqa: F401  (M.kernels: the stage kernels)
    return M


# ---------------------------------------------------------------------------------- lattice
def lattice_dims(kind: str, n: float):
    """nx, ny (ny even for hex_x, nx even for hex_y: periodic) giving about n automata in a
    near-square box."""
    if kind == "square":
        nx = int(round(math.sqrt(n)))
        return nx, nx
    # hex_x: row spacing sqrt(3)/2, choose ny even and nx ~ n / ny for a square-ish box
    ny = int(round(math.sqrt(n / (math.sqrt(3) / 2)) * math.sqrt(3) / 2))
    ny += ny % 2
    nx = int(round(n / ny))
    if kind == "hex_y":           # the same lattice turned by 90 degrees
        return ny, nx
    return nx, ny


def make_system(M, kind, n, physics="elastic", vel=1e-3, seed=1):
    if physics == "elastic":
        mat = M.Material.from_G_nu(1.0, 0.3, 1.0)
    else:
        mat = M.Material.from_G_nu(1.0, 0.3, 1.0, Y0=2e-2, H=0.1, fracture="drucker_prager",
                                   sigma_t=3e-2, sigma_c=1.2e-1, mu=0.3, bondable=True,
                                   sigma_bond=1e-2, weld_factor=0.5)
    nx, ny = lattice_dims(kind, n)
    pk = M.make_packing(kind, nx, ny, 1.0, periodic=(True, True))
    s = M.MCASystem(mat, pk)
    rng = np.random.default_rng(seed)
    for f in ("vx", "vy", "omega"):
        s.a[f][:] = vel * mat.cp * rng.standard_normal(s.n)
    return s, mat, pk


def memory_per_automaton(s) -> float:
    nb = sum(v.nbytes for v in s.a.values()) + sum(v.nbytes for v in s.p.values())
    nb += s.row_ptr.nbytes + s.col_pair.nbytes + s.col_side.nbytes
    nb += getattr(s, "_col_gid", np.zeros(0)).nbytes
    return nb / s.n


def bench_mca(M, kind, n, steps, repeat, physics, vel):
    t0 = time.perf_counter()
    s, mat, pk = make_system(M, kind, n, physics, vel)
    dt = s.stable_dt(0.5)
    setup = time.perf_counter() - t0
    s.run(2, dt)                                   # warm-up: load the numba cache
    times, rebuilds = [], []
    for _ in range(repeat):
        r0 = s.n_rebuilds
        t = time.perf_counter()
        s.run(steps, dt)
        times.append(time.perf_counter() - t)
        rebuilds.append(s.n_rebuilds - r0)
    rates = [s.n * steps / t for t in times]
    return {"code": "hpc_mca", "kind": kind, "n": s.n, "pairs": s.npairs, "steps": steps,
            "times": times, "rates": rates, "median": float(np.median(rates)),
            "min": float(min(rates)), "max": float(max(rates)), "rebuilds": rebuilds,
            "bytes_per_automaton": memory_per_automaton(s), "dt": dt, "setup_s": setup,
            "physics": physics, "pair_count": s.pair_count(),
            "disp_per_step": float(vel * mat.cp * dt)}


# ---------------------------------------------------------------------------------- LAMMPS
LMP_IN = """# generated by tools/bench_mca.py: bonded {kind} lattice, {n} atoms, {variant}
units lj
dimension 2
boundary p p p
atom_style bond
newton on
read_data {data}
mass 1 1.0
bond_style harmonic
bond_coeff 1 {kbond} 1.0
{pair}
neighbor {skin} bin
neigh_modify delay 0 every 1 check yes
velocity all create {temp} {seed} dist gaussian loop geom
fix 1 all nve
fix 2 all enforce2d
timestep {dt}
thermo_style custom step temp pe ke etotal
thermo {steps}
run 10
run {steps}
"""

LMP_PAIR = {
    "bonds": "pair_style none\ncomm_modify cutoff 2.0",
    # repulsive contact between unbonded atoms closer than d; bonded pairs excluded
    "bonds+contacts": "pair_style soft 1.0\npair_coeff * * 10.0 1.0\nspecial_bonds lj 0.0 1.0 1.0",
}


def find_lammps(explicit=None):
    for c in ([explicit] if explicit else []) + ["lmp", "lmp_serial", "lmp_mpi", "lammps"]:
        if c and shutil.which(c):
            return shutil.which(c)
    return None


def write_lammps_data(path, pk, kind):
    n = pk.n
    Lx, Ly = pk.period
    with open(path, "w") as f:
        f.write(f"bonded {kind} lattice from hpc_mca.mca.make_packing\n\n")
        f.write(f"{n} atoms\n{pk.pair_i.size} bonds\n1 atom types\n1 bond types\n\n")
        f.write(f"0.0 {Lx:.17g} xlo xhi\n0.0 {Ly:.17g} ylo yhi\n-0.5 0.5 zlo zhi\n\n")
        f.write("Atoms # bond\n\n")
        ids = np.arange(1, n + 1)
        np.savetxt(f, np.column_stack([ids, np.ones(n), np.ones(n), pk.x, pk.y, np.zeros(n)]),
                   fmt=["%d", "%d", "%d", "%.17g", "%.17g", "%.1f"])
        f.write("\nBonds\n\n")
        m = pk.pair_i.size
        np.savetxt(f, np.column_stack([np.arange(1, m + 1), np.ones(m), pk.pair_i + 1,
                                       pk.pair_j + 1]), fmt="%d")


def lammps_version(lmp):
    try:
        out = subprocess.run([lmp, "-h"], capture_output=True, text=True, timeout=60).stdout
        m = re.search(r"Large-scale Atomic/Molecular Massively Parallel Simulator - (.+)", out)
        return m.group(1).strip() if m else out.splitlines()[1].strip()
    except Exception as e:  # noqa: BLE001
        return f"unknown ({e})"


def bench_lammps(lmp, pk, kind, steps, repeat, variant, disp_per_step, workdir):
    data = os.path.join(workdir, f"lattice_{kind}_{pk.n}.data")
    if not os.path.exists(data):
        write_lammps_data(data, pk, kind)
    # harmonic bond K (E = K (r - r0)^2), m = 1: omega_max ~ sqrt(8K) (2D lattice), dt = 0.1/omega
    kbond = 50.0
    dt = 0.1 / math.sqrt(8 * kbond)
    # rms velocity per component so that the displacement per step matches the MCA run
    v = disp_per_step / dt
    temp = v * v                    # LJ units, m = 1, 2D: <v_x^2> = T
    inp = os.path.join(workdir, f"in.{kind}_{pk.n}_{variant.replace('+', '_')}")
    rates, times, nrebuild = [], [], []
    for r in range(repeat):
        with open(inp, "w") as f:
            f.write(LMP_IN.format(kind=kind, n=pk.n, variant=variant, data=data, kbond=kbond,
                                  pair=LMP_PAIR[variant], skin=0.1, temp=temp,
                                  seed=12345 + r, dt=dt, steps=steps))
        proc = subprocess.run([lmp, "-in", inp, "-log", inp + ".log"], capture_output=True,
                              text=True, timeout=3600, cwd=workdir)
        log = open(inp + ".log").read() if os.path.exists(inp + ".log") else proc.stdout
        loops = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with "
                           r"(\d+) atoms", log)
        if proc.returncode != 0 or len(loops) < 2:
            tail = (proc.stdout + proc.stderr)[-600:]
            raise RuntimeError(f"lmp failed (rc {proc.returncode}): {tail}")
        t, procs, nst, nat = loops[-1]
        t, nst, nat = float(t), int(nst), int(nat)
        times.append(t)
        rates.append(nat * nst / t)
        m = re.findall(r"Neighbor list builds = (\d+)", log)
        nrebuild.append(int(m[-1]) if m else -1)
    return {"code": "lammps", "variant": variant, "kind": kind, "n": pk.n, "steps": steps,
            "times": times, "rates": rates, "median": float(np.median(rates)),
            "min": float(min(rates)), "max": float(max(rates)), "rebuilds": nrebuild,
            "input": inp}


# ---------------------------------------------------------------------------------- ESyS
def find_esys():
    exe = shutil.which("esysparticle")
    mpirun = shutil.which("mpirun.openmpi") or shutil.which("mpirun")
    return exe, mpirun


def esys_version():
    try:
        out = subprocess.run(["dpkg-query", "-W", "-f=${Version}", "esys-particle"],
                             capture_output=True, text=True, timeout=30).stdout
        return out.strip() or "unknown"
    except Exception:  # noqa: BLE001
        return "unknown"


def write_esys_lattice(path, pk):
    """Plain-text lattice for tools/esys/bonded_lattice.py (esysparticle has no numpy)."""
    with open(path, "w") as f:
        f.write(f"{pk.n} {pk.pair_i.size} {pk.period[0]!r} {pk.period[1]!r}\n")
        np.savetxt(f, np.column_stack([pk.x, pk.y]), fmt="%.17g")
        np.savetxt(f, np.column_stack([pk.pair_i, pk.pair_j]), fmt="%d")


def bench_esys(pk, kind, steps, repeat, disp_per_step, workdir, variant="bonds+friction"):
    exe, mpirun = find_esys()
    script = os.path.join(HERE, "esys", "bonded_lattice.py")
    lat = os.path.join(workdir, f"esys_{kind}_{pk.n}.txt")
    write_esys_lattice(lat, pk)
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    env.pop("PYTHONPATH", None)
    rates, times, res = [], [], {}
    timeout = 600 + 1e-4 * pk.n + 5e-5 * pk.n * steps
    for r in range(repeat):
        out = os.path.join(workdir, f"esys_{kind}_{pk.n}_{variant}_{r}.json")
        if os.path.exists(out):
            os.remove(out)
        cmd = [mpirun, "-np", "2", "--oversubscribe", exe, script, lat, str(steps),
               repr(disp_per_step), out, "1", "run", variant]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                                  cwd=workdir, env=env)
            rc, log = proc.returncode, proc.stdout + proc.stderr
        except subprocess.TimeoutExpired as e:
            rc, log = "timeout", str(e)
        if not os.path.exists(out):
            raise RuntimeError(f"esysparticle failed (rc {rc}): {log[-800:]}")
        res = json.load(open(out))
        times.append(res["time"])
        rates.append(res["n"] * res["steps"] / res["time"])
    return {"code": "esys", "variant": variant, "kind": kind, "n": pk.n, "steps": steps,
            "times": times, "rates": rates, "median": float(np.median(rates)),
            "min": float(min(rates)), "max": float(max(rates)), "bonds": res.get("bonds"),
            "periodic": res.get("periodic"), "interactions": res.get("interactions"),
            "setup_s": res.get("setup_s"), "cmd": " ".join(cmd)}


# ---------------------------------------------------------------------------------- bitwise
# scratch fields that the kernels no longer write (a dump of an older version holds them)
NOT_COMPARED = {"rcur": "scratch no longer written (stage (a) stores r^n in r_prev)"}


def bitwise_scenes(M, steps=200):
    """States after ``steps`` steps of scenes with contacts, plasticity, fracture and bonding
    (run() and step(), permuted storage orders), as a dict of arrays."""
    SQ3 = math.sqrt(3.0)

    def thrown(kind, elastic=False):
        if elastic:      # contacts and Coulomb only: the serial driver's one-pass path
            mat = M.Material.from_G_nu(1.0, 0.3, 1.0, mu=0.3)
        else:
            mat = M.Material.from_G_nu(1.0, 0.3, 1.0, Y0=4e-3, H=0.05,
                                       fracture="drucker_prager", sigma_t=3e-3,
                                       sigma_c=1.2e-2, mu=0.3, bondable=True,
                                       sigma_bond=6e-3, weld_factor=0.5)
        nx, ny = 12, 6
        h = 0.5 * SQ3 if kind == "hex_x" else 1.0
        low = M.make_packing(kind, nx, ny, 1.0, (0.0, 0.0), periodic=(True, False))
        up = M.make_packing(kind, nx, ny, 1.0, (0.0, ny * h + 0.02), periodic=(True, False))
        s = M.MCASystem(mat, [low, up])
        rng = np.random.default_rng(3)
        a = s.a
        a["vx"][:] = 2e-3 * rng.standard_normal(s.n)
        a["vy"][:] = 2e-3 * rng.standard_normal(s.n)
        a["omega"][:] = 4e-3 * rng.standard_normal(s.n)
        a["vy"][low.n:] -= 0.03 * mat.cp
        bottom = np.isclose(a["y"], 0.5)
        a["coupled"][bottom] = 1
        a["vx"][bottom] = 0.0
        a["vy"][bottom] = 0.0
        return s

    def lattice(kind, fracture="pair_strain"):
        kw = dict(h_break=0.03) if fracture == "pair_strain" else dict(
            sigma_crit=1.2e-2) if fracture == "stress_intensity" else {}
        if fracture is None:     # elastic, contacts only (the benchmark's physics)
            mat = M.Material.from_G_nu(1.0, 0.3, 1.0, mu=0.3)
        else:
            mat = M.Material.from_G_nu(1.0, 0.3, 1.0, Y0=2e-2, H=0.1, fracture=fracture,
                                       mu=0.3, bondable=True, sigma_bond=1e-2,
                                       weld_factor=0.5, **kw)
        s = M.MCASystem(mat, M.make_packing(kind, 40, 40, 1.0, periodic=(True, True)))
        rng = np.random.default_rng(7)
        for f in ("vx", "vy", "omega"):
            s.a[f][:] = 0.04 * mat.cp * rng.standard_normal(s.n)
        return s

    def perm(s, seed):
        rng = np.random.default_rng(seed)
        pa, pp = rng.permutation(s.n), rng.permutation(s.npairs)
        a = {k: v.copy()[pa] for k, v in s.a.items()}
        p = {k: v.copy()[pp] for k, v in s.p.items()}
        return M.MCASystem.from_state(s.mt, a, p, M.Box.from_state_dict(s.box.state_dict()),
                                      s.skin, s.contacts)

    out = {}
    cases = (("thrown_hex_run", lambda: thrown("hex_x"), "run"),
             ("thrown_hex_step", lambda: thrown("hex_x"), "step"),
             ("thrown_hex_perm_run", lambda: perm(thrown("hex_x"), 5), "run"),
             ("thrown_square_run", lambda: thrown("square"), "run"),
             ("lattice_hex_run", lambda: lattice("hex_x"), "run"),
             ("lattice_square_run", lambda: lattice("square"), "run"),
             ("lattice_hex_perm_run", lambda: perm(lattice("hex_x"), 9), "run"),
             ("lattice_square_step", lambda: lattice("square"), "step"),
             ("lattice_hex_sint_run", lambda: lattice("hex_x", "stress_intensity"), "run"),
             ("thrown_hex_elastic_run", lambda: thrown("hex_x", True), "run"),
             ("thrown_square_elastic_step", lambda: thrown("square", True), "step"),
             ("lattice_square_elastic_run", lambda: lattice("square", None), "run"),
             ("lattice_hex_elastic_perm_run", lambda: perm(lattice("hex_x", None), 4), "run"))
    for name, mk, mode in cases:
        s = mk()
        dt = s.stable_dt(0.5)
        if mode == "run":
            ke, ee = s.run(steps, dt, trace=True)
            out[name + "/ke_trace"] = ke
            out[name + "/ee_trace"] = ee
        else:
            for _ in range(steps):
                s.step(dt)
        for k, v in s.a.items():
            out[f"{name}/a/{k}"] = v
        for k, v in s.p.items():
            out[f"{name}/p/{k}"] = v
        out[f"{name}/csr"] = np.concatenate([s.row_ptr, s.col_pair,
                                             s.col_side.astype(np.int64)])
        out[f"{name}/counters"] = np.array([s.nstep, s.n_broken, s.n_bonded, s.n_rebuilds,
                                            s.ke_tn, s.time, s.elastic_energy()])
        print(f"  {name:22s} n={s.n:5d} pairs={s.npairs:5d} broken={s.n_broken:5d} "
              f"bonded={s.n_bonded:4d} rebuilds={s.n_rebuilds:3d} {s.pair_count()} "
              f"plastic={int(np.sum(s.a['eps_p'] > 0))}")
    return out


# ---------------------------------------------------------------------------------- compare
def worker(args):
    """--worker: build one system (not timed), warm up, then time ``run(steps)`` each time a
    line "run" arrives on stdin; one JSON line per answer on stdout."""
    M = _import_mca(args.root)
    s, mat, _ = make_system(M, args.kinds[0], args.sizes[0], args.physics, args.vel)
    dt = s.stable_dt(0.5)
    s.run(2, dt)                                   # warm-up: load the numba cache
    print(json.dumps({"n": s.n, "pairs": s.npairs, "steps": args.steps,
                      "bytes_per_automaton": memory_per_automaton(s)}), flush=True)
    for line in sys.stdin:
        if line.strip() != "run":
            break
        r0 = s.n_rebuilds
        t, c = time.perf_counter(), time.process_time()
        s.run(args.steps, dt)
        t, c = time.perf_counter() - t, time.process_time() - c
        print(json.dumps({"time": t, "cpu": c, "rebuilds": s.n_rebuilds - r0}), flush=True)
    return 0


def compare(args):
    """Interleaved runs of the code under --compare (base) and under --root (new), one
    worker process each holding its system: base, new, base, new, ... ``--repeat`` times.
    Returns the list of per-case records."""
    roots = {"base": os.path.abspath(args.compare), "new": os.path.abspath(args.root)}
    print(f"base: {roots['base']}\nnew:  {roots['new']}\nphysics {args.physics}, rms "
          f"velocity {args.vel:g} c_p, {args.repeat} interleaved pairs of runs, 1 rank")
    print(f"{'packing':7s} {'automata':>9s} {'steps':>5s} {'base /s/core (min-max)':>26s} "
          f"{'new /s/core (min-max)':>26s} {'new/base (min-max)':>20s} {'load avg':>12s}")
    out = []
    for n in args.sizes:
        for kind in args.kinds:
            steps = args.steps or max(20, int(2e7 / n))
            procs, info = {}, {}
            for label, root in roots.items():
                cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--root", root,
                       "--kinds", kind, "--sizes", repr(n), "--steps", str(steps),
                       "--physics", args.physics, "--vel", repr(args.vel)]
                procs[label] = subprocess.Popen(cmd, stdin=subprocess.PIPE,
                                                stdout=subprocess.PIPE, text=True)
            for label, p in procs.items():
                info[label] = json.loads(p.stdout.readline())
            if info["base"]["n"] != info["new"]["n"] or \
                    info["base"]["pairs"] != info["new"]["pairs"]:
                raise RuntimeError(f"base and new built different systems: {info}")
            load0 = os.getloadavg()[0]
            times = {"base": [], "new": []}
            cpu = {"base": [], "new": []}
            for _ in range(args.repeat):
                for label in ("base", "new"):
                    procs[label].stdin.write("run\n")
                    procs[label].stdin.flush()
                    ans = json.loads(procs[label].stdout.readline())
                    times[label].append(ans["time"])
                    cpu[label].append(ans["cpu"])
            load1 = os.getloadavg()[0]
            for p in procs.values():
                p.stdin.write("quit\n")
                p.stdin.close()
                p.wait()
            nn = info["new"]["n"]
            rate = {k: np.array([nn * steps / t for t in v]) for k, v in times.items()}
            ratio = rate["new"] / rate["base"]       # run k of new over run k of base
            # the same per CPU second of the worker: on a shared machine the wall clock
            # also counts the time slices given to other jobs
            crate = {k: np.array([nn * steps / t for t in v]) for k, v in cpu.items()}
            cratio = crate["new"] / crate["base"]
            rec = {"kind": kind, "n": nn, "pairs": info["new"]["pairs"], "steps": steps,
                   "times": times, "cpu_times": cpu, "loadavg": [load0, load1],
                   "bytes_per_automaton": {k: v["bytes_per_automaton"] for k, v in info.items()}}
            for k in rate:
                rec[k] = {"median": float(np.median(rate[k])), "min": float(rate[k].min()),
                          "max": float(rate[k].max())}
            rec["ratio"] = {"median": float(np.median(ratio)), "min": float(ratio.min()),
                            "max": float(ratio.max())}
            for k in crate:
                rec[k + "_cpu"] = {"median": float(np.median(crate[k])),
                                   "min": float(crate[k].min()), "max": float(crate[k].max())}
            rec["ratio_cpu"] = {"median": float(np.median(cratio)),
                                "min": float(cratio.min()), "max": float(cratio.max())}
            out.append(rec)
            b, w, q = rec["base"], rec["new"], rec["ratio"]
            print(f"{kind:7s} {nn:9d} {steps:5d} {b['median']:10.3g} ({b['min']:.3g}-"
                  f"{b['max']:.3g}) {w['median']:10.3g} ({w['min']:.3g}-{w['max']:.3g}) "
                  f"{q['median']:8.3f} ({q['min']:.3f}-{q['max']:.3f}) "
                  f"{load0:5.2f}-{load1:5.2f}", flush=True)
            b, w, q = rec["base_cpu"], rec["new_cpu"], rec["ratio_cpu"]
            print(f"{'  (cpu)':7s} {'':9s} {'':5s} {b['median']:10.3g} ({b['min']:.3g}-"
                  f"{b['max']:.3g}) {w['median']:10.3g} ({w['min']:.3g}-{w['max']:.3g}) "
                  f"{q['median']:8.3f} ({q['min']:.3f}-{q['max']:.3f})", flush=True)
    print("rates: automaton-steps per second per core, median of the runs (min-max); "
          "new/base: median of the ratios of run k of new to run k of base (min-max); "
          "(cpu): the same per CPU second of the worker process (time.process_time); load "
          "average (1 min) before and after the case (2 cores: above 1 another job shared "
          "the machine)")
    return out


# ---------------------------------------------------------------------------------- roofline
# Bytes and floating-point operations per automaton-step of each stage of the elastic step
# (all pairs linked, one material, no contacts: the benchmark lattice), counted from the
# kernels in hpc_mca/mca/kernels.py. p = pairs per automaton, e = 2p CSR entries per
# automaton. Memory: every array element a stage touches is one 8-byte (state: 1 byte)
# transfer from memory per stage, a stored element costs 16 bytes (the cache line is read
# before it is written: write-allocate) unless the stage read it first; values reached
# through an index (the members' positions, the partners' pair data) are counted once per
# automaton or pair, i.e. the reuse through the cache is taken as perfect; the pair data a
# pipelined follower stage (b), (d) reads right after (a), (c) wrote it is counted as cache
# hits (0 bytes). Flops: additions, multiplications, divisions, square roots and roundings
# (floor) of float64, each counted as one; comparisons and selects are not counted.
# The counts are written out term by term so that they can be checked against the code.
def stage_model(p):
    """{stage: (bytes, flops, divides_and_sqrts)} per automaton-step; p pairs per automaton."""
    e = 2 * p
    csr = 8 + 9 * e                 # row_ptr + (col_pair int64, col_side int8) per entry
    # (a) per pair: read i, j (16), state (1), q0_ij, q0_ji (16), q_ij, q_ji (16), r_prev
    # (8, written back: +8); write nx, ny, dh, dl, de0_ij, de0_ji (6 x 16); per automaton:
    # x, y, vx, vy, omega gathered (40)
    a_bytes = p * (16 + 1 + 16 + 16 + 8 + 8 + 6 * 16) + 40
    # flops per pair: gather dx, dy, dvx, dvy (4); minimum image s0, s1 (2 x 3), + 0.5 (2),
    # floor (2), dx, dy shifts (2 x 4); r (3 + sqrt); ex, ey (2 div); r0, h (2); lim (2);
    # dhp (1); dvx, dvy image terms (2 x 4); dl (9); e0 (2*gj, *dh, den 2*gi*qj + 2*gj*qi:
    # 4, div: 7); e1 (3)
    a_flops = p * (4 + 6 + 2 + 2 + 8 + 4 + 2 + 2 + 2 + 1 + 8 + 9 + 7 + 3)
    a_div = p * (1 + 2 + 2)
    # (b) per automaton: CSR; the pair data (state, w, de0) in cache after (a); write dsm,
    # wsum (2 x 16). Flops: per entry w de0, two sums (3); 2 G s / (3 - D (1 + W)) (6)
    b_bytes = csr + 32
    b_flops = 3 * e + 6
    # (c) per pair: read i, j (16), state (1), q_ij, q_ji, dh, dl, sig_ij, sig_ji, tau_ij,
    # tau_ji, eps_ij, eps_ji, gam_ij, gam_ji, work, S (14 x 8); write back q, eps, gam, sig,
    # tau, work (11 x 8, read before); per automaton dsm gathered (8)
    c_bytes = p * (16 + 1 + 14 * 8 + 11 * 8) + 8
    # flops per pair: D dsm (2); den (5); de_ij (7), de_ji (3); dg_ij (5), dg_ji (3); four
    # stress updates (3 + 3 + 2 + 2); contact limits (2 x 2); old averages (4); q, eps (6);
    # work (13); gam (2)
    c_flops = p * (2 + 5 + 7 + 3 + 5 + 3 + 10 + 4 + 4 + 6 + 13 + 2)
    c_div = p * 4
    # (d) per automaton: CSR; the pair data (state, n, w, sig, tau) in cache after (c); read
    # dsm, szz, smean_acc, eps_p (32); write sxx, syy, sxy, szz, smean, sint, smean_acc, rsm,
    # rM (9 x 8) plus the line reads of the 7 not read before (7 x 8). Flops: per entry the
    # Love terms (tx 1, xx 7, yy 7, xy 5, yx 5, A 3 + 3 + 2 = 33 minus the shared products:
    # 32); per automaton bxy, zz, mean (7), von Mises (13), yield stress (2), sum (1)
    d_bytes = csr + 32 + 9 * 8 + 7 * 8
    d_flops = 32 * e + 23
    d_div = 2
    # (f)+(g) per automaton: CSR; per pair state, sig_ij, sig_ji, tau_ij, tau_ji, nx, ny,
    # q_ij, q_ji, S (1 + 9 x 8); fx_ext, fy_ext, tq_ext (24); fx, fy, tq written (48); omega,
    # theta, x, y, vx, vy read and written (6 x 16); inertia, mass (16), coupled (1), xb, yb
    # (16). Flops: per entry pair averages (4), side sign (1), force (5 + 5), torque (3);
    # per automaton external loads (3), rotation (3 + 2), translation (6 + 4), kinetic
    # energy (4 + 6), displacement check (5)
    fg_bytes = csr + p * (1 + 9 * 8) + 24 + 48 + 6 * 16 + 16 + 1 + 16
    fg_flops = 18 * e + 33
    fg_div = 3
    return {"(a) kinematics": (a_bytes, a_flops, a_div),
            "(b) mean stress": (b_bytes, b_flops, 1),
            "(c) pair update": (c_bytes, c_flops, c_div),
            "(d) automaton stress": (d_bytes, d_flops, d_div),
            "(f)+(g) forces, leapfrog": (fg_bytes, fg_flops, fg_div)}


def group_model(p):
    """{group: (bytes, flops, divides_and_sqrts)} per automaton-step of the stage groups of
    an elastic step, in the order MCASystem.run and the engine call them, counted with the
    conventions of stage_model: (a)+(b) pipelined; (c) pipelined with (d) and (f) in one
    pass along the rows (the pair data after (c) in cache, the CSR read once, (f) adds the
    external loads read (24) and fx, fy, tq written (48)); (g) over the contiguous automaton
    arrays (coupled 1, mass, inertia 16, fx, fy, tq 24, omega, theta, x, y, vx, vy read and
    written 6 x 16) and the displacement check (x, y, xb, yb: 32)."""
    st = stage_model(p)
    a, b, c, d, fg = (st[k] for k in st)
    e = 2 * p
    f_flops = 18 * e + 3               # the (f) terms of fg_flops: per entry, external loads
    g_flops = fg[1] - f_flops          # rotation, translation, kinetic energy, check
    return {"(a)+(b) group": (a[0] + b[0], a[1] + b[1], a[2] + b[2]),
            "(c)+(d)+(f) group": (c[0] + d[0] + 24 + 48, c[1] + d[1] + f_flops, c[2] + d[2]),
            "(g) + check": (1 + 16 + 24 + 6 * 16 + 32, g_flops, fg[2])}


def time_groups(s, M, dt, reps):
    """Median and minimum ns per automaton-step of the stage groups of an elastic step (what
    MCASystem.run calls per step, engine.stages.step_mca the same on one rank) on system
    ``s``. Advances ``s`` by ``reps`` steps."""
    K = M.kernels
    A = tuple(s.a[k] for k in K.DRIVER_A)
    P = tuple(s.p[k] for k in K.DRIVER_P)
    C = (s.row_ptr, s.col_pair, s.col_side)
    Mt = tuple(getattr(s.mt, k) for k in K.DRIVER_M)
    B = (s.box.arr, s.box.px, s.box.py)
    n = s.n
    groups = {"(a)+(b) group": lambda: K.stage_kinematics_mean(A, P, C, Mt, B, dt, n),
              "(c)+(d)+(f) group": lambda: K.stage_pair_stress_forces(A, P, C, Mt, n),
              "(g) + check": lambda: (K.stage_integrate(A, dt, 0, n),
                                      K.stage_max_disp2(A, n))}
    for f in groups.values():             # load the numba cache
        f()
    t = {k: [] for k in groups}
    for _ in range(reps):
        for k, f in groups.items():
            t0 = time.perf_counter()
            f()
            t[k].append(time.perf_counter() - t0)
    return {k: (1e9 * float(np.median(v)) / n, 1e9 * float(np.min(v)) / n)
            for k, v in t.items()}


def time_stages(M, kind, n, reps, vel):
    """Median and minimum ns per automaton-step of each stage (the stage methods of
    MCASystem: one kernel each) and of the serial step (run)."""
    s, mat, _ = make_system(M, kind, n, "elastic", vel)
    dt = s.stable_dt(0.5)
    s.run(2, dt)
    K = M.kernels

    def fused_fg():
        A = tuple(s.a[k] for k in K.DRIVER_A)
        P = tuple(s.p[k] for k in K.DRIVER_P)
        Mt = tuple(getattr(s.mt, k) for k in K.DRIVER_M)
        return lambda: K._fracture_forces_integrate(A, P, (s.row_ptr, s.col_pair, s.col_side),
                                                    Mt, dt, 0, False)
    stages = {"(a) kinematics": lambda: s.stage_kinematics(dt),
              "(b) mean stress": s.stage_mean_stress,
              "(c) pair update": s.stage_pair_update,
              "(d) automaton stress": s.stage_automaton_stress,
              "(f)+(g) forces, leapfrog": fused_fg()}
    for f in stages.values():             # load the numba cache
        f()
    t = {k: [] for k in stages}
    t["step (run)"] = []
    for _ in range(reps):
        for k, f in stages.items():
            t0 = time.perf_counter()
            f()
            t[k].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        s.run(1, dt)
        t["step (run)"].append(time.perf_counter() - t0)
    out = {k: (1e9 * float(np.median(v)) / s.n, 1e9 * float(np.min(v)) / s.n)
           for k, v in t.items()}
    out.update(time_groups(s, M, dt, reps))     # the lattice is elastic: run()'s groups
    return s, out


def _stage_row(rows, kind, stage, b, fl, dv, t):
    """Append the roofline record of one stage or group (t = (median, min) ns/aut) to
    ``rows`` and print its table line."""
    med, mn = t
    rows.append({"kind": kind, "stage": stage, "bytes": b, "flops": fl, "div_sqrt": dv,
                 "ns_median": med, "ns_min": mn, "GBs": b / med, "GFs": fl / med})
    print(f"{stage:26s} {b:6d} {fl:8d} {dv:8d} {fl / b:6.2f} {med:10.1f} ({mn:6.1f}) "
          f"{b / med:6.1f} {fl / med:6.2f}")


def roofline(args, M):
    """--roofline: per-stage bytes, flops, measured time, GB/s and GF/s; chart to PNG."""
    ceil = None
    if args.ceilings:
        with open(args.ceilings) as f:
            ceil = json.load(f)
    rows = []
    loads = []
    for kind in args.kinds:
        p = {"square": 2, "hex_x": 3, "hex_y": 3}[kind]
        model = stage_model(p)
        n = args.sizes[-1]
        load0 = os.getloadavg()[0]
        s, t = time_stages(M, kind, n, args.repeat, args.vel)
        load1 = os.getloadavg()[0]
        loads += [load0, load1]
        print(f"\n{kind}, {s.n} automata, {s.npairs} pairs, {args.repeat} repeats, load "
              f"average {load0:.2f}-{load1:.2f}")
        print(f"{'stage':26s} {'B/aut':>6s} {'flop/aut':>8s} {'div+sqrt':>8s} {'flop/B':>6s} "
              f"{'ns/aut (median, min)':>21s} {'GB/s':>6s} {'GF/s':>6s}")
        for k, (b, fl, dv) in model.items():
            _stage_row(rows, kind, k, b, fl, dv, t[k])
        # run() executes the groups of the elastic step: its bytes and flops are theirs
        print("stage groups of the elastic step (MCASystem.run and the engine call these):")
        tot_b = tot_f = 0
        for k, (b, fl, dv) in group_model(p).items():
            tot_b += b
            tot_f += fl
            _stage_row(rows, kind, k, b, fl, dv, t[k])
        med, mn = t["step (run)"]
        rows.append({"kind": kind, "stage": "step (run)", "bytes": tot_b, "flops": tot_f,
                     "ns_median": med, "ns_min": mn, "GBs": tot_b / med, "GFs": tot_f / med})
        print(f"{'step (run)':26s} {tot_b:6d} {tot_f:8d} {'':8s} {tot_f / tot_b:6.2f} "
              f"{med:10.1f} ({mn:6.1f}) {tot_b / med:6.1f} {tot_f / med:6.2f}   "
              f"= {1e9 / med:.3g} automaton-steps/s")
        if ceil:
            bw = ceil["bandwidth"]["triad"]["write_allocate_GBs"]
            print(f"bandwidth ceiling (triad, write-allocate) {bw:.1f} GB/s: the step moves "
                  f"{tot_b / med:.1f} GB/s = {tot_b / med / bw:.2f} of it; memory-bound time "
                  f"{tot_b / bw:.1f} ns/automaton-step")
    if args.roofline and ceil:
        draw_roofline(rows, ceil, args.roofline,
                      f"load average {min(loads):.1f}-{max(loads):.1f} (1 min) during the "
                      f"timings, {os.cpu_count()} cores")
        print(f"chart: {args.roofline}")
    return rows


def draw_roofline(rows, ceil, path, note=""):
    """The roofline chart of ``rows`` (roofline()) under the ceilings of ``ceil``
    (tools/stream_triad.py --json) to ``path``; ``note`` (the load average) goes under the
    title."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    bw = ceil["bandwidth"]["triad"]["write_allocate_GBs"]
    cp = ceil["compute"]
    peaks = (("scalar peak, no FMA", cp["peak_scalar_GFs"]),
             ("AVX2 peak, no FMA", cp["peak_simd_GFs"]))
    fig, ax = plt.subplots(figsize=(7.5, 5))
    xi = np.logspace(-2, 1.5, 200)
    ax.plot(xi, np.minimum(bw * xi, peaks[-1][1]), "k-", lw=1.2,
            label=f"memory {bw:.0f} GB/s (triad, write-allocate)")
    for (lab, pk), ls in zip(peaks, ("--", ":")):
        ax.plot(xi, np.minimum(bw * xi, pk), "k" + ls, lw=1)
        ax.text(xi[-1], pk * 1.05, lab, ha="right", va="bottom", fontsize=8)
    marks = {"square": "o", "hex_x": "s", "hex_y": "^"}
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    stages = sorted({r["stage"] for r in rows}, key=lambda k: (k == "step (run)", k))
    for r in rows:
        c = colors[stages.index(r["stage"]) % len(colors)]
        ax.plot(r["flops"] / r["bytes"], r["GFs"], marks[r["kind"]], color=c, ms=7,
                mfc=c if r["stage"] != "step (run)" else "none")
    for k in stages:
        ax.plot([], [], "o", color=colors[stages.index(k) % len(colors)], label=k)
    for kind, mk in marks.items():
        if any(r["kind"] == kind for r in rows):
            ax.plot([], [], mk, color="grey", label=kind)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("arithmetic intensity, flop per byte of memory traffic")
    ax.set_ylabel("float64 GF/s, one core")
    ax.set_title("MCA stage kernels on one core (roofline)"
                 + (f"\n{note}" if note else ""), fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=130)


# ---------------------------------------------------------------------------------- main
def fmt_rate(r):
    return f"{r['median']:.3g} ({r['min']:.3g}-{r['max']:.3g})"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", nargs="+", type=float, default=[1e5, 1e6])
    ap.add_argument("--kinds", nargs="+", default=["square", "hex_x"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--steps", type=int, default=0,
                    help="steps per timed run (default: 2e7 / n, at least 20)")
    ap.add_argument("--vel", type=float, default=1e-3, help="rms velocity / c_p")
    ap.add_argument("--physics", choices=("elastic", "full"), default="elastic")
    # --ranks: PLACEHOLDER for the MPI author (hpc_mca/mca/distributed.py). Only 1 rank is
    # benchmarked for now; other values are reported as unsupported and skipped.
    ap.add_argument("--ranks", type=int, nargs="+", default=[1],
                    help="MPI ranks. ONLY 1 IS SUPPORTED FOR NOW; the 2-rank figure is to be "
                         "added with the MPI layer (other values are skipped with a note)")
    ap.add_argument("--lammps", nargs="?", const="auto", default=None,
                    help="also run LAMMPS (optionally the path of lmp)")
    ap.add_argument("--esys", action="store_true", help="also run ESyS-Particle")
    ap.add_argument("--esys-max", type=float, default=1e6,
                    help="largest lattice given to ESyS-Particle")
    ap.add_argument("--esys-repeat-large", type=int, default=1,
                    help="ESyS launches for lattices of >= 5e5 particles (default 1: its "
                         "setup alone takes minutes there)")
    ap.add_argument("--root", default=ROOT, help="repository root to import hpc_mca from")
    ap.add_argument("--json", help="write all results to this file")
    ap.add_argument("--workdir", help="directory for LAMMPS/ESyS inputs (default: temp)")
    ap.add_argument("--bitwise-dump", metavar="NPZ")
    ap.add_argument("--bitwise-compare", metavar="NPZ")
    ap.add_argument("--compare", metavar="BASE_ROOT",
                    help="ratio against the code of another checkout (e.g. a git worktree of "
                         "the previous commit), runs interleaved: base, new, base, new, ...")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--stages", action="store_true",
                    help="time each stage kernel at the largest --sizes and print its bytes "
                         "and flops per automaton-step (the roofline table)")
    ap.add_argument("--ceilings", metavar="JSON",
                    help="with --stages: the output of tools/stream_triad.py --json")
    ap.add_argument("--roofline", metavar="PNG",
                    help="with --stages and --ceilings: draw the roofline chart")
    args = ap.parse_args(argv)
    bad_kind = [k for k in args.kinds if k not in ("square", "hex_x", "hex_y")]
    if bad_kind or args.repeat < 1 or args.steps < 0 or min(args.sizes) < 4:
        print(f"bench_mca: --kinds must be square, hex_x or hex_y (got {bad_kind}), --repeat "
              f">= 1, --steps >= 0, --sizes >= 4", file=sys.stderr)
        return 2
    if args.worker:
        return worker(args)
    if args.compare:
        if not os.path.isdir(os.path.join(args.compare, "hpc_mca")):
            print(f"bench_mca: --compare {args.compare}: no hpc_mca package there",
                  file=sys.stderr)
            return 2
        res = compare(args)
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"compare": res}, f, indent=1)
        return 0

    M = _import_mca(args.root)
    if args.stages:
        if args.ceilings and not os.path.isfile(args.ceilings):
            print(f"bench_mca: --ceilings {args.ceilings}: no such file", file=sys.stderr)
            return 2
        rows = roofline(args, M)
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"stages": rows}, f, indent=1)
        return 0
    if args.bitwise_dump or args.bitwise_compare:
        print(f"bitwise scenes, hpc_mca from {os.path.dirname(M.__file__)}")
        out = bitwise_scenes(M)
        if args.bitwise_dump:
            np.savez(args.bitwise_dump, **out)
            print(f"wrote {len(out)} arrays to {args.bitwise_dump}")
            return 0
        ref = np.load(args.bitwise_compare)
        skip = [k for k in ref.files if k.rsplit("/", 1)[-1] in NOT_COMPARED]
        bad = [k for k in ref.files if k not in skip and (
            k not in out or out[k].dtype != ref[k].dtype
            or out[k].tobytes() != ref[k].tobytes())]
        bad += [k for k in out if k not in ref.files]
        if skip:
            print(f"not compared ({len(skip)} arrays): " + "; ".join(
                f"{f}: {why}" for f, why in NOT_COMPARED.items()))
        if bad:
            print(f"DIFFERENT: {len(bad)} of {len(ref.files)} arrays: {', '.join(bad[:20])}")
            return 1
        print(f"BITWISE IDENTICAL: {len(ref.files) - len(skip)} arrays (every automaton and "
              f"pair field, CSR, counters, energy traces)")
        return 0

    unsupported = [r for r in args.ranks if r != 1]
    if unsupported:
        print(f"--ranks {unsupported}: NOT SUPPORTED YET, skipped; only 1 rank is benchmarked "
              f"for now (the MPI figure is to be added with hpc_mca/mca/distributed.py)")
    workdir = args.workdir or tempfile.mkdtemp(prefix="bench_mca_")
    os.makedirs(workdir, exist_ok=True)

    lmp = None
    lmp_note = None
    if args.lammps:
        lmp = find_lammps(None if args.lammps == "auto" else args.lammps)
        if lmp is None:
            lmp_note = ("LAMMPS not available: no lmp executable on PATH (install: apt-get "
                        "install -y lammps, see the header of this script)")
            print(lmp_note)
        else:
            print(f"LAMMPS: {lmp}, version {lammps_version(lmp)}")
    esys_note = None
    if args.esys:
        exe, mpirun = find_esys()
        if not exe or not mpirun:
            esys_note = ("ESyS-Particle not available: " + ("no esysparticle executable"
                         if not exe else "no mpirun") + " (install: apt-get install -y "
                         "esys-particle, see the header of this script)")
            print(esys_note)
            args.esys = False
        else:
            print(f"ESyS-Particle: {exe} (package {esys_version()}), mpirun {mpirun}")

    results = []
    print(f"hpc_mca from {os.path.dirname(M.__file__)}; physics {args.physics}, rms velocity "
          f"{args.vel:g} c_p, {args.repeat} repeats; 1 rank")
    for n in args.sizes:
        for kind in args.kinds:
            steps = args.steps or max(20, int(2e7 / n))
            r = bench_mca(M, kind, n, steps, args.repeat, args.physics, args.vel)
            results.append(r)
            print(f"  hpc_mca  {kind:6s} n={r['n']:8d} steps={steps:5d}: {fmt_rate(r)} "
                  f"automaton-steps/s, {r['bytes_per_automaton']:.0f} B/automaton, rebuilds "
                  f"{r['rebuilds']}, pairs {r['pair_count']}", flush=True)
            pk = None
            if lmp or args.esys:
                _, _, pk = make_system(M, kind, n, args.physics, args.vel)
            if lmp:
                for variant in ("bonds", "bonds+contacts"):
                    try:
                        rl = bench_lammps(lmp, pk, kind, steps, args.repeat, variant,
                                          r["disp_per_step"], workdir)
                        rl["ratio"] = r["median"] / rl["median"]
                        print(f"  LAMMPS   {kind:6s} n={rl['n']:8d} {variant:15s}: "
                              f"{fmt_rate(rl)} atom-steps/s, neighbor builds "
                              f"{rl['rebuilds']}; hpc_mca/LAMMPS = {rl['ratio']:.2f}",
                              flush=True)
                    except Exception as e:  # noqa: BLE001
                        rl = {"code": "lammps", "variant": variant, "kind": kind, "n": pk.n,
                              "error": str(e)}
                        print(f"  LAMMPS   {kind:6s} {variant}: FAILED: {e}")
                    results.append(rl)
            if args.esys and n <= args.esys_max:
                try:
                    # ESyS is ~10x slower: fewer steps, and one launch per repeat
                    e_steps = max(20, steps // 10)
                    e_rep = args.repeat if n < 5e5 else args.esys_repeat_large
                    re_ = bench_esys(pk, kind, e_steps, e_rep, r["disp_per_step"], workdir)
                    re_["ratio"] = r["median"] / re_["median"]
                    print(f"  ESyS     {kind:6s} n={re_['n']:8d} steps={re_['steps']}: "
                          f"{fmt_rate(re_)} particle-steps/s; hpc_mca/ESyS = "
                          f"{re_['ratio']:.2f}", flush=True)
                except Exception as e:  # noqa: BLE001
                    re_ = {"code": "esys", "kind": kind, "n": pk.n, "error": str(e)}
                    print(f"  ESyS     {kind:6s}: FAILED: {e}")
                results.append(re_)

    # ------------------------------------------------------------------ table
    print("\n| packing | automata | hpc_mca automaton-steps/s/core (median, min-max) | B/automaton "
          "| LAMMPS bonds | ratio | LAMMPS bonds+contacts | ratio | ESyS-Particle | ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in [x for x in results if x["code"] == "hpc_mca"]:
        row = [r["kind"], f"{r['n']:.2g}", fmt_rate(r), f"{r['bytes_per_automaton']:.0f}"]
        for code, var in (("lammps", "bonds"), ("lammps", "bonds+contacts"), ("esys", None)):
            m = [x for x in results if x["code"] == code and x["kind"] == r["kind"]
                 and x["n"] == r["n"] and (var is None or x.get("variant") == var)]
            if m and "median" in m[0]:
                row += [fmt_rate(m[0]), f"{m[0]['ratio']:.2f}"]
            elif m:
                row += ["failed", "-"]
            else:
                note = {"lammps": lmp_note, "esys": esys_note}[code]
                row += ["not available" if note else "not run", "-"]
        print("| " + " | ".join(row) + " |")
    for note in (lmp_note, esys_note):
        if note:
            print(note)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"results": results, "lammps_note": lmp_note, "esys_note": esys_note,
                       "lammps_version": lammps_version(lmp) if lmp else None,
                       "esys_version": esys_version() if args.esys else None}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
