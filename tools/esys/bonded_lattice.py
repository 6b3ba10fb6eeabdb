"""ESyS-Particle side of tools/bench_mca.py: a bonded 2D lattice, time-stepping timed.

Run (as tools/bench_mca.py --esys does; ESyS needs 1 master + N worker MPI processes, and
its Debian package is built against Open MPI):

    OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 \
    mpirun.openmpi -np 2 --oversubscribe esysparticle tools/esys/bonded_lattice.py \
        LATTICE.txt STEPS DISP_PER_STEP OUT.json [REPEAT [run|step [bonds|bonds+friction]]]

LATTICE.txt (written by bench_mca.py from hpc_mca.mca.make_packing; plain text because
the Python embedded in esysparticle has no numpy): line 1 "n m Lx Ly", then n lines
"x y", then m lines "i j" (0-based lattice-neighbour pairs).
Particles: RotSphere, radius 0.5 (d = 1), mass 1, in the z = 0 plane with
force2dComputations; bonds: RotBondPrms (normal, shear, torsion, bending springs, unscaled,
unbreakable) between the lattice neighbours; unbonded touching pairs: RotFrictionPrms
(excluded for bonded pairs), neighbour search with verletDist 0.1 (the MCA skin); periodic
(circular) in x, and in y when Ly is a whole number of grid cells (else y is open and the
bonds across y are dropped; reported in OUT.json). Random velocities give the same rms
displacement per step as the MCA run. Timed: REPEAT calls of sim.run() of STEPS steps each
(mode run, default; the time-stepping loop only) or of Python loops of sim.runTimeStep().
"""
import json
import sys
import time

import random
from esys.lsm import LsmMpi, RotBondPrms, RotFrictionPrms
from esys.lsm.geometry import SimpleSphere, TaggedIdConnection
from esys.lsm.util import BoundingBox, Vec3


def main():
    npz, steps, disp, out = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
    repeat = int(sys.argv[5]) if len(sys.argv) > 5 else 1
    with open(npz) as f:
        head = f.readline().split()
        n, m, Lx, Ly = int(head[0]), int(head[1]), float(head[2]), float(head[3])
        xy = [tuple(map(float, f.readline().split())) for _ in range(n)]
        pairs = [tuple(map(int, f.readline().split())) for _ in range(m)]
    info = {"n": int(n), "bonds": m, "steps": steps}
    t_setup = time.time()
    sim = LsmMpi(numWorkerProcesses=1, mpiDimList=[1, 1, 1])
    kbond = 50.0
    dt = 0.1 / (8 * kbond) ** 0.5
    # ESyS needs the extent of a circular (periodic) dimension to be a whole number of
    # neighbour-grid cells (it aborts the worker otherwise): pick the grid spacing from Lx,
    # make y circular too if Ly fits, else keep y open and drop the bonds across y.
    ncell = int(Lx // 1.25)
    grid = Lx / ncell
    fits_y = abs(Ly / grid - round(Ly / grid)) < 1e-9 * (Ly / grid)
    periodic = [True, True, False] if fits_y else [True, False, False]
    if not fits_y:
        pairs = [(a, b) for a, b in pairs if abs(xy[a][1] - xy[b][1]) < 0.5 * Ly]
    info["periodic"] = periodic
    info["bonds"] = len(pairs)
    info["grid_spacing"] = grid
    sim.initNeighbourSearch(particleType="RotSphere", gridSpacing=grid, verletDist=0.1)
    sim.setTimeStepSize(float(dt))
    sim.setNumTimeSteps(steps * repeat + 10)
    sim.setSpatialDomain(BoundingBox(Vec3(0.0, 0.0, -grid), Vec3(Lx, Ly, grid)),
                         circDimList=periodic)
    sim.force2dComputations(True)
    sim.createParticles([SimpleSphere(Vec3(xy[k][0], xy[k][1], 0.0), 0.5, k, 0, 1.0)
                         for k in range(n)])
    sim.createConnections([TaggedIdConnection(a, b, 1) for a, b in pairs])
    r2 = 0.5 * 0.5
    sim.createInteractionGroup(RotBondPrms(name="bonds", normalK=kbond, shearK=kbond,
                                           torsionK=kbond * r2, bendingK=kbond * r2,
                                           normalBrkForce=1e30, shearBrkForce=1e30,
                                           torsionBrkForce=1e30, bendingBrkForce=1e30,
                                           tag=1, scaling=False))
    variant = sys.argv[7] if len(sys.argv) > 7 else "bonds+friction"
    info["variant"] = variant
    info["interactions"] = ["RotBondPrms"]
    if variant == "bonds+friction":
        sim.createInteractionGroup(RotFrictionPrms(name="friction", normalK=kbond,
                                                   dynamicMu=0.6, staticMu=0.6, shearK=kbond,
                                                   scaling=False))
        sim.createExclusion("bonds", "friction")
        info["interactions"].append("RotFrictionPrms (excluded for bonded pairs)")
    v = disp / dt
    rng = random.Random(1)
    t_vel = time.time()
    for k in range(n):
        sim.setParticleVelocity(k, Vec3(v * rng.gauss(0.0, 1.0), v * rng.gauss(0.0, 1.0), 0.0))
    info["velocity_setup_s"] = time.time() - t_vel
    mode = sys.argv[6] if len(sys.argv) > 6 else "run"
    info["mode"] = mode
    times = []
    if mode == "run":
        # two warm-up steps (first neighbour search and interaction set-up), then one
        # sim.run() of STEPS steps, the master's time-stepping loop in C++ (a second run()
        # call does not return in this ESyS version, so REPEAT is ignored here; the benchmark
        # repeats by launching the script again)
        sim.setNumTimeSteps(steps + 2)
        sim.runTimeStep()
        sim.runTimeStep()
        info["setup_s"] = time.time() - t_setup
        t0 = time.time()
        sim.run()
        times.append(time.time() - t0)
    else:
        for _ in range(10):             # warm-up (first neighbour search)
            sim.runTimeStep()
        info["setup_s"] = time.time() - t_setup
        for _ in range(repeat):
            t0 = time.time()
            for _ in range(steps):
                sim.runTimeStep()
            times.append(time.time() - t0)
    info["times"] = times
    info["time"] = sorted(times)[len(times) // 2]
    info["version"] = sim.getLsmVersion() if hasattr(sim, "getLsmVersion") else "?"
    with open(out, "w") as f:
        json.dump(info, f)
    if mode != "run":
        sim.exit()                      # run() has already shut the workers down


if __name__ == "__main__":
    main()
