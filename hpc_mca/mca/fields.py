"""The one registry of MCA per-automaton and per-pair fields (names, dtypes, units, roles).

Everything that must travel with an automaton or a pair (MPI migration, ghost copies,
checkpoints) is listed here, so a generic layer can pack/unpack it by iterating over the
registry instead of naming fields by hand.

Roles
-----
``state``   persistent state: must be migrated and checkpointed.
``derived`` recomputed by :class:`~hpc_mca.mca.system.MCASystem` (local indices); never
            migrated, rebuilt from the ``gid`` fields after any reordering.
``work``    per-step scratch written by one stage and read by later stages of the same step
            (see README.md for which stage needs which ghost field fresh); not checkpointed.

Units: SI throughout (m, s, kg per metre of thickness, Pa, J per metre of thickness,
plane strain with unit thickness, so "areas" S are lengths and "volumes" Omega are areas).

Pair states (``pair.state``): ``LINKED`` (1) bonded pair, ``CONTACT`` (0) unlinked pair in
contact, ``NEAR`` (-1) unlinked pair inside the neighbour-list cut-off but not touching (it
carries no force and enters no sum; it is the Verlet candidate that becomes a contact when it
touches, and is removed at the next neighbour rebuild if it has moved out of range).
"""
from __future__ import annotations

import numpy as np

LINKED = 1
CONTACT = 0
NEAR = -1

# fracture criterion ids (material table column ``fcrit``)
FRAC_NONE = 0
FRAC_DRUCKER_PRAGER = 1   # 0.5(a+1) s_int + 1.5(a-1) s_mean >= s_c, a = s_c/s_t
FRAC_STRESS_INTENSITY = 2  # s_int >= s_crit
FRAC_PAIR_STRAIN = 3       # h = r - (q0_ij + q0_ji) >= h_break
FRACTURE_IDS = {"none": FRAC_NONE, "drucker_prager": FRAC_DRUCKER_PRAGER,
                "stress_intensity": FRAC_STRESS_INTENSITY, "pair_strain": FRAC_PAIR_STRAIN}

# error / status codes returned by the driver kernel
STATUS_OK = 0
STATUS_REBUILD = 1
STATUS_OVERLAP = 2

# ---------------------------------------------------------------------------------------------
# per-automaton fields: name -> (dtype, unit, role, description)
AUTOMATON_FIELDS: dict[str, tuple] = {
    "gid":       (np.int64,   "1",      "state", "permanent global id"),
    "x":         (np.float64, "m",      "state", "centre position x at t^n (not wrapped)"),
    "y":         (np.float64, "m",      "state", "centre position y at t^n (not wrapped)"),
    "vx":        (np.float64, "m s-1",  "state", "velocity x at t^{n-1/2} (t^{n+1/2} after step)"),
    "vy":        (np.float64, "m s-1",  "state", "velocity y at t^{n-1/2}"),
    "theta":     (np.float64, "rad",    "state", "rotation angle (ccw)"),
    "omega":     (np.float64, "rad s-1", "state", "angular velocity at t^{n-1/2}"),
    "mass":      (np.float64, "kg m-1", "state", "mass m = rho*vol"),
    "inertia":   (np.float64, "kg m",   "state", "moment of inertia J"),
    "vol":       (np.float64, "m2",     "state", "reference volume Omega"),
    "d":         (np.float64, "m",      "state", "automaton size d (q0 = d/2)"),
    "sref":      (np.float64, "m",      "state", "reference contact area S for new contacts"),
    "mat":       (np.int64,   "1",      "state", "material id (row of the material table)"),
    "coupled":   (np.int8,    "1",      "state", "1: translation slaved from outside"),
    "sxx":       (np.float64, "Pa",     "state", "averaged (Love) stress xx"),
    "syy":       (np.float64, "Pa",     "state", "averaged (Love) stress yy"),
    "sxy":       (np.float64, "Pa",     "state", "averaged (Love) stress xy, symmetrised"),
    "szz":       (np.float64, "Pa",     "state", "accumulated sigma_zz"),
    "smean":     (np.float64, "Pa",     "state", "(sxx+syy+szz)/3 from the Love stress"),
    "sint":      (np.float64, "Pa",     "state", "stress intensity (von Mises)"),
    "smean_acc": (np.float64, "Pa",     "state", "accumulated sum of d(sigma_mean), eq. (1.4)"),
    "eps_p":     (np.float64, "1",      "state", "accumulated equivalent plastic strain"),
    "fx_ext":    (np.float64, "N m-1",  "state", "external force x (user set, constant)"),
    "fy_ext":    (np.float64, "N m-1",  "state", "external force y"),
    "tq_ext":    (np.float64, "N",      "state", "external torque"),
    "contact_side": (np.int8, "1",      "state", "1 above the contact surface at the start, "
                                                 "0 below, -1 outside the contact block (0 "
                                                 "everywhere in a job without one: unused)"),
    "anchor":    (np.int8,    "1",      "state", "1: anchors a body (outer rows of the contact "
                                                 "block; friction monitor, snapshots)"),
    # --- per-step work arrays
    "dsm":       (np.float64, "Pa",     "work",  "d(sigma_mean) of this step, stage (b)"),
    "wsum":      (np.float64, "1",      "work",  "W_i = sum of active Love weights, stage (b)"),
    "rsm":       (np.float64, "Pa",     "work",  "mean stress used by the plastic return, stage (d)"),
    "rM":        (np.float64, "1",      "work",  "plastic return factor M (1: elastic), stage (d)"),
    "fx":        (np.float64, "N m-1",  "work",  "total force x at t^n, stage (f)"),
    "fy":        (np.float64, "N m-1",  "work",  "total force y at t^n, stage (f)"),
    "tq":        (np.float64, "N",      "work",  "total torque at t^n, stage (f)"),
    "xb":        (np.float64, "m",      "work",  "x at the last neighbour rebuild"),
    "yb":        (np.float64, "m",      "work",  "y at the last neighbour rebuild"),
}

# per-pair fields, pairs stored once with gid_i < gid_j
PAIR_FIELDS: dict[str, tuple] = {
    "gid_i":   (np.int64,   "1",     "state",   "gid of the first automaton (smaller gid)"),
    "gid_j":   (np.int64,   "1",     "state",   "gid of the second automaton"),
    "i":       (np.int64,   "1",     "derived", "local index of gid_i"),
    "j":       (np.int64,   "1",     "derived", "local index of gid_j"),
    "state":   (np.int8,    "1",     "state",   "1 linked, 0 contact, -1 near (inactive)"),
    "q_ij":    (np.float64, "m",     "state",   "distance centre i -> contact face"),
    "q_ji":    (np.float64, "m",     "state",   "distance centre j -> contact face"),
    "q0_ij":   (np.float64, "m",     "state",   "reference q_ij (contact exists while r < q0_ij+q0_ji)"),
    "q0_ji":   (np.float64, "m",     "state",   "reference q_ji"),
    "r_prev":  (np.float64, "m",     "state",   "centre distance at the previous step"),
    "sig_ij":  (np.float64, "Pa",    "state",   "normal specific force of i's half (tension +)"),
    "sig_ji":  (np.float64, "Pa",    "state",   "normal specific force of j's half"),
    "tau_ij":  (np.float64, "Pa",    "state",   "tangential specific force of i's half (along t_ij)"),
    "tau_ji":  (np.float64, "Pa",    "state",   "tangential specific force of j's half (along t_ji)"),
    "S":       (np.float64, "m",     "state",   "contact area (length x unit thickness)"),
    "w_ij":    (np.float64, "1",     "state",   "Love weight q0_ij S / Omega_i"),
    "w_ji":    (np.float64, "1",     "state",   "Love weight q0_ji S / Omega_j"),
    "eps_ij":  (np.float64, "1",     "state",   "accumulated normal pair strain of i's half"),
    "eps_ji":  (np.float64, "1",     "state",   "accumulated normal pair strain of j's half"),
    "gam_ij":  (np.float64, "1",     "state",   "accumulated shear pair strain of i's half"),
    "gam_ji":  (np.float64, "1",     "state",   "accumulated shear pair strain of j's half"),
    "strength": (np.float64, "1",    "state",   "strength factor (1 original link, weld factor)"),
    "work":    (np.float64, "J m-1", "state",   "work done on the pair (stored elastic energy)"),
    # --- per-step work arrays (stage (a) outputs)
    "nx":      (np.float64, "1",     "work",    "unit normal i -> j, x"),
    "ny":      (np.float64, "1",     "work",    "unit normal i -> j, y"),
    "rcur":    (np.float64, "m",     "work",    "centre distance at t^n (minimum image)"),
    "dh":      (np.float64, "m",     "work",    "normal increment r^n - r^{n-1}"),
    "dl":      (np.float64, "m",     "work",    "tangential increment of the contact point"),
    "de0_ij":  (np.float64, "1",     "work",    "elastic partition without mean-stress term"),
    "de0_ji":  (np.float64, "1",     "work",    "elastic partition, j's half"),
}


def field_names(registry: dict, roles=("state",)) -> tuple[str, ...]:
    """Names of the fields of ``registry`` whose role is in ``roles`` (registry order)."""
    return tuple(k for k, v in registry.items() if v[2] in roles)


def allocate(registry: dict, n: int) -> dict[str, np.ndarray]:
    """Zero-filled arrays for every field of ``registry`` with ``n`` entries."""
    return {k: np.zeros(n, dtype=v[0]) for k, v in registry.items()}
