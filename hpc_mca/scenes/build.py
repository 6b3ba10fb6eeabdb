"""Turn a validated job into the solvers' global descriptions (same on every rank).

* the material table ``mats`` (n_materials, MAT_NC);
* the grid parts: the grid blocks are laid on one lattice of the common cell size and
  split into connected components, each of which must be a rectangle (a part); the zones
  of its ``model = "linear"`` blocks must form one rectangle of it (grid.linear).
"""
import numpy as np

from hpc_mca.grid import layout as L
from hpc_mca.grid.part import PartGeometry


class SceneError(ValueError):
    """A job that is valid TOML but describes a scene this version cannot build."""


def material_table(job):
    """(n_materials, MAT_NC) float64: rho, G, K, yield stress (inf if elastic), H, c_p."""
    mats = np.zeros((len(job.materials), L.MAT_NC))
    for m, mat in enumerate(job.materials):
        mats[m, L.M_RHO] = mat.density
        mats[m, L.M_G] = mat.shear_modulus
        mats[m, L.M_K] = mat.bulk_modulus
        mats[m, L.M_Y0] = mat.yield_stress
        mats[m, L.M_H] = mat.hardening
        mats[m, L.M_CP] = mat.cp
    return mats


def grid_parts(job):
    """Grid parts of the job as a list of :class:`PartGeometry` (may be empty).

    The grid blocks lie on one lattice of the common cell size; blocks that share an edge
    (of positive length) belong to one part, and each part must be a rectangle. Works on
    the blocks' index rectangles only (no array of the domain's size), parts ordered by
    their lower-left zone (x first).
    """
    h = job.grid_cell
    if h is None:
        return []
    x_lo, x_hi, y_lo, y_hi = job.bounds
    nx = int(round((x_hi - x_lo) / h))
    rects = []
    lin_of = {}                                   # rect -> a model = "linear" block's
    for b in job.blocks:
        if b.kind != "grid":
            continue
        i0 = int(round((b.x0 - x_lo) / h))
        j0 = int(round((b.y0 - y_lo) / h))
        rects.append((i0, i0 + b.nx, j0, j0 + b.ny, job.material_index(b.material)))
        lin_of[rects[-1]] = b.model == "linear"   # (blocks do not overlap: rects unique)
    # union-find of blocks sharing an edge
    parent = list(range(len(rects)))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, (ai0, ai1, aj0, aj1, _) in enumerate(rects):
        for b, (bi0, bi1, bj0, bj1, _) in enumerate(rects[:a]):
            side_x = (ai1 == bi0 or bi1 == ai0) and min(aj1, bj1) > max(aj0, bj0)
            side_y = (aj1 == bj0 or bj1 == aj0) and min(ai1, bi1) > max(ai0, bi0)
            if side_x or side_y:
                parent[find(a)] = find(b)
    groups = {}
    for a in range(len(rects)):
        groups.setdefault(find(a), []).append(rects[a])
    comps = []
    for members in groups.values():
        i0 = min(r[0] for r in members)
        i1 = max(r[1] for r in members)
        j0 = min(r[2] for r in members)
        j1 = max(r[3] for r in members)
        comps.append((i0, j0, i1, j1, members))
    parts = []
    for i0, j0, i1, j1, members in sorted(comps, key=lambda c: (c[0], c[1])):
        cells = sum((r[1] - r[0]) * (r[3] - r[2]) for r in members)
        if cells != (i1 - i0) * (j1 - j0):
            raise SceneError(
                f"blocks: the grid blocks around x={x_lo + i0 * h:.4g} m, "
                f"y={y_lo + j0 * h:.4g} m form a non-rectangular region; grid blocks "
                "that touch must together form a rectangle")
        periodic = job.periodic_x and i0 == 0 and i1 == nx
        if job.periodic_x and not periodic:
            raise SceneError(
                f"blocks: with domain.periodic_x every grid region must span the whole "
                f"width; the one at y={y_lo + j0 * h:.4g} m does not")
        local = tuple((r[0] - i0, r[1] - i0, r[2] - j0, r[3] - j0, r[4]) for r in members)
        parts.append(PartGeometry(index=len(parts), x0=x_lo + i0 * h, y0=y_lo + j0 * h,
                                  h=h, nxz=int(i1 - i0), ny=int(j1 - j0),
                                  periodic=periodic, rects=local,
                                  linear=_linear_rect(job, [lr for lr, r in zip(local, members)
                                                            if lin_of[r]],
                                                      periodic, int(i1 - i0),
                                                      x_lo + i0 * h, y_lo + j0 * h)))
    return parts


def _linear_rect(job, lin, periodic, nxz, x0, y0):
    """(k0, k1, j0, j1) of a part's linear zones (grid.linear): ``lin`` are the part-local
    (i0, i1, j0, j1, material) rectangles of its model = "linear" blocks, which must
    together form one rectangle (spanning the whole width nxz in a periodic part);
    (0, 0, 0, 0) if there are none. x0, y0: the part's lower-left corner, m."""
    if not lin:
        return (0, 0, 0, 0)
    k0, k1 = min(r[0] for r in lin), max(r[1] for r in lin)
    j0, j1 = min(r[2] for r in lin), max(r[3] for r in lin)
    h = job.grid_cell
    where = f"around x={x0 + k0 * h:.4g} m, y={y0 + j0 * h:.4g} m"
    if sum((r[1] - r[0]) * (r[3] - r[2]) for r in lin) != (k1 - k0) * (j1 - j0):
        raise SceneError(f"blocks: the model = \"linear\" grid blocks {where} do not form "
                         "one rectangle; a grid region (touching grid blocks) may hold one "
                         "rectangle of linear zones")
    if periodic and (k0 != 0 or k1 != nxz):
        raise SceneError(f"blocks: the model = \"linear\" grid blocks {where} must span "
                         "the whole width with domain.periodic_x")
    return (int(k0), int(k1), int(j0), int(j1))


def column_costs(parts, zone_cost=1.0):
    """Centre x and estimated cost of every grid column (for the strip decomposition)."""
    xs, cs = [], []
    for g in parts:
        cols = np.arange(g.nxz)
        xs.append(g.node_x(cols))
        cs.append(zone_cost * g.active_per_column())
    if not xs:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(xs), np.concatenate(cs).astype(float)


def mca_materials(job):
    """MCA material table, one row per job material (same indices as the grid's table)."""
    from hpc_mca.mca.materials import Material, MaterialTable

    rows = []
    for m in job.materials:
        rows.append(Material.from_E_nu(
            m.young, m.poisson, m.density, Y0=m.yield_stress, H=m.hardening,
            fracture=m.fracture, sigma_c=m.compressive_strength, sigma_t=m.tensile_strength,
            sigma_crit=m.critical_stress_intensity, h_break=m.break_distance, mu=m.friction,
            bondable=m.bondable, sigma_bond=m.bond_stress, h_bond=m.bond_overlap,
            v_bond=m.bond_slip_velocity, weld_factor=m.weld_factor,
            overlap_frac=m.overlap_limit, damp=m.pair_damping))
    return MaterialTable(rows)



def coupled_grid_step(b, faces, geoms):
    """The grid step h (m) of mca block ``b``'s coupled ``faces``, after checking that the
    block's packing can be coupled there and that h is a whole multiple of its automaton
    size; raises ValueError / SceneError (one line naming the block) otherwise."""
    from hpc_mca.coupling.lattice import check_coupled_faces

    check_coupled_faces(b, faces)
    h = geoms[faces[0].part].h
    ratio = h / b.cell
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise SceneError(f"blocks: mca block '{b.name}': the grid cell ({h:g} m) "
                         f"must be a whole multiple of the automaton size "
                         f"({b.cell:g} m) for the coupling")
    return h

def mca_global_system(job, geoms=None):
    """Every automaton of the job's ``mca`` blocks (gids in block order), or None.

    Returns ``(system, coupling_table)``: the MCASystem is built identically on every rank
    with contacts off (each rank keeps its strip of it, see
    :class:`hpc_mca.mca.distributed.DistributedMCA`); the table lists the automata coupled
    to grid parts (:func:`hpc_mca.coupling.lattice.coupling_table`), empty without grid.
    Blocks are packed separately: two mca blocks that touch meet as unlinked contacts. A
    block that touches a grid part gets the node-centred lattice with half automata on its
    faces (docs/theory.md#interface-nodes-and-half-automata): square on any faces, hex_x on one horizontal face, hex_y on one
    vertical face (:func:`hpc_mca.coupling.lattice.check_coupled_faces`).
    """
    from hpc_mca.coupling.lattice import (coupling_table,
                                          find_coupled_faces, node_centred_packing,
                                          scale_half_automata)
    from hpc_mca.mca.box import Box
    from hpc_mca.mca.packing import block
    from hpc_mca.mca.system import MCASystem

    geoms = grid_parts(job) if geoms is None else geoms
    blocks = [b for b in job.blocks if b.kind == "mca"]
    if not blocks:
        return None, None
    x_lo, x_hi, _, _ = job.bounds
    packings, node_centred, faces_of = [], [], []
    for b in blocks:
        periodic = job.periodic_x and abs(b.x0 - x_lo) < 1e-12 and abs(b.x1 - x_hi) < 1e-12
        if job.periodic_x and not periodic:
            raise SceneError(f"blocks: with domain.periodic_x the mca block '{b.name}' must "
                             "span the whole width")
        faces = find_coupled_faces(b, geoms)
        mat = job.material_index(b.material)
        try:
            if faces:
                coupled_grid_step(b, faces, geoms)
                packings.append(node_centred_packing(b, mat, periodic, job.mca.inertia,
                                                     faces, job.mca.substeps))
            else:
                packings.append(block(b.packing, b.x0, b.x1, b.y0, b.y1, b.cell,
                                      material=mat, periodic=(periodic, False),
                                      inertia=job.mca.inertia))
        except ValueError as exc:
            raise SceneError(f"blocks: mca block '{b.name}': {exc}") from None
        node_centred.append(bool(faces))
        faces_of.append(faces)
    for i, b in enumerate(blocks):
        for j, c in enumerate(blocks):
            if i != j and node_centred[i] and _share_face(b, c):
                raise SceneError(f"blocks: mca block '{b.name}' is coupled to a grid block and "
                                 f"also touches mca block '{c.name}'; use one mca block "
                                 "between grid blocks in this version")
    box = Box.rectangular(x_hi - x_lo if job.periodic_x else None, None)
    d_min = min(b.cell for b in blocks)
    system = MCASystem(mca_materials(job), packings, box=box, skin=job.mca.skin * d_min,
                       contacts=False)
    info, faces_by_slice = [], []
    off = 0
    for pk, nc, faces, b in zip(packings, node_centred, faces_of, blocks):
        sl = slice(off, off + pk.n)
        if nc:
            info.append((sl, b))
            faces_by_slice.append((sl, faces))
        off += pk.n
    table = None
    if info:
        scale_half_automata(system.a, system.p, info, job.periodic_x)
        table = coupling_table(system.a, faces_by_slice, geoms)
    off = 0
    for pk, b in zip(packings, blocks):
        if b.contact is not None:
            try:
                apply_contact_surface(system, slice(off, off + pk.n), b.contact,
                                      job.material_index(b.contact.material))
            except ValueError as exc:
                raise SceneError(f"blocks: mca block '{b.name}': {exc}") from None
        off += pk.n
    if job.mca.velocity_noise > 0.0:
        add_velocity_noise(system.a, job.mca.velocity_noise, job.mca.seed)
    return system, table


def add_velocity_noise(a, sigma, seed):
    """Add random initial velocities to the free automata (in place).

    Each component is drawn from a normal distribution of standard deviation ``sigma``
    (m/s) by a generator seeded with ``seed``, in gid order, so every rank and every
    restart builds the same field. The mass-weighted mean is removed, so the noise carries
    no momentum. Coupled automata are left alone: their grid nodes drive them. This gives
    independent realisations of a chaotic run (sliding friction) that differ only in a
    perturbation far below any physical velocity.
    """
    rng = np.random.default_rng(seed)
    order = np.argsort(a["gid"], kind="stable")
    noise = rng.normal(0.0, sigma, size=(len(order), 2))
    free = order[a["coupled"][order] == 0]
    draw = noise[a["coupled"][order] == 0]
    m = a["mass"][free]
    for c, key in enumerate(("vx", "vy")):
        v = draw[:, c]
        a[key][free] += v - np.sum(m * v) / np.sum(m)


def apply_contact_surface(system, sl, contact, material):
    """Cut the links across a rough contact surface and give its layer the surface material.

    Automata above and below y_s(x) become two bodies that touch as unlinked neighbours
    (state NEAR: the neighbour search turns them into contacts where they press); those
    within ``contact.layer`` of the surface get ``material`` (density, so mass and inertia,
    follow it).
    """
    a, p = system.a, system.p
    idx = np.arange(sl.start, sl.stop)
    ys = contact.height(a["x"][idx])
    above = np.zeros(len(a["gid"]), dtype=np.int8)
    inside = np.zeros(len(a["gid"]), dtype=bool)
    above[idx] = (a["y"][idx] > ys).astype(np.int8)
    inside[idx] = True
    y_up, y_down = a["y"][idx][above[idx] == 1], a["y"][idx][above[idx] == 0]
    if contact.amplitude > 0 and len(y_up) and len(y_down) and y_down.max() < y_up.min():
        # every row lies wholly on one side: the roughness fell between two rows and the
        # bodies would meet on a flat plane, two perfectly matched lattices
        raise ValueError(f"contact.amplitude = {contact.amplitude:g} m is not resolved: the "
                         f"surface passes between two rows of automata (y = "
                         f"{y_down.max():.6g} and {y_up.min():.6g} m) and cuts the lattice "
                         "flat; put contact.y on a row or make the amplitude at least half "
                         "the distance between rows")
    # body membership by gid (1 above, 0 below, -1 elsewhere) for the friction diagnostics
    side = np.full(int(a["gid"].max()) + 1, -1, dtype=np.int8)
    side[a["gid"][idx]] = above[idx]
    system.contact_side = side
    # the automata that belong to a body for sure: the block's outer rows (coupled to the
    # grid in a hybrid scene, carrying the loads in an all-automata one)
    y = a["y"][idx]
    half = 0.5 * a["d"][idx]
    outer = (y - half <= y.min() + 1e-3 * half) | (y + half >= y.max() - 1e-3 * half)
    anchor = np.zeros(len(side), dtype=bool)
    anchor[a["gid"][idx][outer]] = True
    system.contact_anchor = anchor
    a["contact_side"][:] = side[a["gid"]]          # the automata's own fields (they migrate)
    a["anchor"][:] = anchor[a["gid"]]
    cut = contact_layer_and_cut(system, idx, ys, above, inside, contact, material)
    system.build_adjacency()
    return cut


def contact_layer_and_cut(system, idx, ys, above, inside, contact, material):
    """The contact block's layer within ``contact.layer`` of y_s gets ``material`` (mass and
    inertia follow its density), and its linked pairs across the surface become unlinked
    neighbours (state NEAR, stresses zero). idx : the block's automata; ys : y_s at them;
    above, inside : (n,) per automaton of the system. Returns the number of links cut (the
    adjacency is the caller's to rebuild)."""
    from hpc_mca.mca.fields import NEAR

    a, p = system.a, system.p
    layer = idx[np.abs(a["y"][idx] - ys) <= contact.layer]
    rho_old = system.mt.rho[a["mat"][layer]]
    rho_new = system.mt.rho[material]
    for k in ("mass", "inertia"):
        a[k][layer] = a[k][layer] * rho_new / rho_old
    a["mat"][layer] = material
    i, j = p["i"], p["j"]
    cut = inside[i] & inside[j] & (above[i] != above[j]) & (p["state"] == 1)
    p["state"][cut] = NEAR
    for k in ("sig_ij", "sig_ji", "tau_ij", "tau_ji"):
        p[k][cut] = 0.0
    return int(cut.sum())


def _share_face(b, c, tol=1e-12):
    """Whether two rectangles share a boundary segment of positive length."""
    ox = min(b.x1, c.x1) - max(b.x0, c.x0)
    oy = min(b.y1, c.y1) - max(b.y0, c.y0)
    touch_x = abs(b.x1 - c.x0) < tol or abs(c.x1 - b.x0) < tol
    touch_y = abs(b.y1 - c.y0) < tol or abs(c.y1 - b.y0) < tol
    return (touch_x and oy > tol) or (touch_y and ox > tol)
