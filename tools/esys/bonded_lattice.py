"""ESyS-Particle side of tools/bench_mca.py: a bonded 2D lattice, time-stepping timed.

Run (as tools/bench_mca.py --esys does; ESyS needs 1 master + N worker MPI processes, and
its Debian package is built against Open MPI):

    OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 \
    mpirun.openmpi -np 2 --oversubscribe esysparticle tools/esys/bonded_lattice.py \
        LATTICE.npz STEPS DISP_PER_STEP OUT.json [REPEAT]

LATTICE.npz (written by bench_mca.py from hpc_mca.mca.make_packing): x, y, pi, pj, Lx, Ly.
Particles: RotSphere, radius 0.5 (d = 1), mass 1, in the z = 0 plane with
force2dComputations; bonds: RotBondPrms (normal, shear, torsion, bending springs, unscaled,
unbreakable) between the lattice neighbours; unbonded touching pairs: RotFrictionPrms
(excluded for bonded pairs), neighbour search with verletDist 0.1 (the MCA skin); periodic
(circular) in x and y where ESyS accepts it. Random velocities give the same rms
displacement per step as the MCA run. Timed: sim.runTimeStep() loops only (REPEAT times).
"""
import json
import sys
import time

import numpy as np
from esys.lsm import LsmMpi, RotBondPrms, RotFrictionPrms
from esys.lsm.geometry import SimpleSphere, TaggedIdConnection
from esys.lsm.util import BoundingBox, Vec3


def main():
    npz, steps, disp, out = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
    repeat = int(sys.argv[5]) if len(sys.argv) > 5 else 1
    L = np.load(npz)
    x, y, pi, pj = L["x"], L["y"], L["pi"], L["pj"]
    Lx, Ly = float(L["Lx"]), float(L["Ly"])
    n = x.size
    info = {"n": int(n), "bonds": int(pi.size), "steps": steps}
    t_setup = time.time()
    sim = LsmMpi(numWorkerProcesses=1, mpiDimList=[1, 1, 1])
    sim.initNeighbourSearch(particleType="RotSphere", gridSpacing=1.25, verletDist=0.1)
    kbond = 50.0
    dt = 0.1 / np.sqrt(8 * kbond)
    sim.setTimeStepSize(float(dt))
    sim.setNumTimeSteps(steps * repeat + 10)
    periodic = None
    for circ in ([True, True, False], [True, False, False], [False, False, False]):
        try:
            sim.setSpatialDomain(BoundingBox(Vec3(0.0, 0.0, -1.0), Vec3(Lx, Ly, 1.0)),
                                 circDimList=circ)
            periodic = circ
            break
        except Exception as e:  # noqa: BLE001
            info.setdefault("domain_errors", []).append(f"{circ}: {e}")
    info["periodic"] = periodic
    sim.force2dComputations(True)
    sim.createParticles([SimpleSphere(Vec3(float(x[k]), float(y[k]), 0.0), 0.5, int(k), 0, 1.0)
                         for k in range(n)])
    sim.createConnections([TaggedIdConnection(int(a), int(b), 1) for a, b in zip(pi, pj)])
    r2 = 0.5 * 0.5
    sim.createInteractionGroup(RotBondPrms(name="bonds", normalK=kbond, shearK=kbond,
                                           torsionK=kbond * r2, bendingK=kbond * r2,
                                           normalBrkForce=1e30, shearBrkForce=1e30,
                                           torsionBrkForce=1e30, bendingBrkForce=1e30,
                                           tag=1, scaling=False))
    sim.createInteractionGroup(RotFrictionPrms(name="friction", normalK=kbond,
                                               dynamicMu=0.6, staticMu=0.6, shearK=kbond,
                                               scaling=False))
    sim.createExclusion("bonds", "friction")
    info["interactions"] = ["RotBondPrms", "RotFrictionPrms (excluded for bonded pairs)"]
    v = disp / dt
    rng = np.random.default_rng(1)
    vel = v * rng.standard_normal((n, 2))
    t_vel = time.time()
    for k in range(n):
        sim.setParticleVelocity(int(k), Vec3(float(vel[k, 0]), float(vel[k, 1]), 0.0))
    info["velocity_setup_s"] = time.time() - t_vel
    for _ in range(10):                 # warm-up (first neighbour search, interaction setup)
        sim.runTimeStep()
    info["setup_s"] = time.time() - t_setup
    times = []
    for _ in range(repeat):
        t0 = time.time()
        for _ in range(steps):
            sim.runTimeStep()
        times.append(time.time() - t0)
    info["times"] = times
    info["time"] = float(np.median(times))
    info["version"] = sim.getLsmVersion() if hasattr(sim, "getLsmVersion") else "?"
    with open(out, "w") as f:
        json.dump(info, f)
    sim.exit()


if __name__ == "__main__":
    main()
