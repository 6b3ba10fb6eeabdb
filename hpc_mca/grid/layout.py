"""Field layout of the Wilkins grid arrays (the one registry for ghosts, transfers, checkpoints).

Node state is a 3-D array ``nodes[f, i, j]`` of shape (NODE_NF, n_node_cols, ny + 1) and zone
state ``zones[f, k, j]`` of shape (ZONE_NF, n_zone_cols, ny), field first ("field-contiguous":
each field of a column is a contiguous run of rows, so the kernels' inner loop over the rows
j reads and writes unit-stride vectors); ``i``/``k`` are local column indices (zone column
``k`` lies between node columns ``k`` and ``k + 1``), ``j`` the row. The two-component node
arrays (external force, prescribed velocity and its flag, coupling forces) are (2,
n_node_cols, ny + 1) the same way. A column travels (halo exchange, hand-over) packed into a
contiguous buffer. Checkpoints and state dumps keep the column-first global order
(n_cols, rows, fields) of format version 1.

Nodes store **displacements** from the reference lattice (x = x0 + i h + dx), never absolute
positions: all geometry in the kernels is built from index differences times ``h`` plus
displacement differences, so the result does not depend on which periodic image a rank
holds, and the same zone computed on two ranks is bitwise identical.

Units: m, m/s, kg per metre of thickness (plane strain, unit thickness), Pa, J per metre.
"""

# --- node fields ---------------------------------------------------------------------------
N_DX, N_DY = 0, 1        # displacement from the reference lattice position, m
N_VX, N_VY = 2, 3        # velocity at the half step t^{n+1/2}, m/s
N_MASS = 4               # lumped mass (1/4 of the surrounding active zones), kg/m
NODE_NF = 5
NODE_FIELDS = ("dx", "dy", "vx", "vy", "mass")
NODE_UNITS = ("m", "m", "m s-1", "m s-1", "kg m-1")

# --- zone fields ---------------------------------------------------------------------------
Z_SXX, Z_SYY, Z_SXY, Z_SZZ = 0, 1, 2, 3   # stress deviator, Pa
Z_P = 4                                   # pressure (positive in compression), Pa
Z_Q = 5                                   # artificial viscosity, Pa
Z_AREA = 6                                # current area, m^2 (per unit thickness)
Z_EPSP = 7                                # accumulated equivalent plastic strain, 1
Z_EINT = 8                                # internal energy (work of stress + dissipation), J/m
Z_MAT = 9                                 # material index as float; -1 = no zone here (inactive)
Z_MASS = 10                               # zone mass, kg/m (constant)
Z_F0 = 11                                 # corner forces on nodes 1..4: F0X F0Y F1X ... F3Y, N/m
ZONE_NF = Z_F0 + 8
Z_DT = ZONE_NF                            # scratch: the zone's stable step of the last update, s
ZONE_NW = ZONE_NF + 1                     # fields held per zone (state + scratch)
ZONE_FIELDS = ("sxx", "syy", "sxy", "szz", "pressure", "q", "area", "eps_p", "e_int",
               "material", "mass", "f1x", "f1y", "f2x", "f2y", "f3x", "f3y", "f4x", "f4y")
ZONE_UNITS = ("Pa", "Pa", "Pa", "Pa", "Pa", "Pa", "m2", "1", "J m-1", "1", "kg m-1",
              "N m-1", "N m-1", "N m-1", "N m-1", "N m-1", "N m-1", "N m-1", "N m-1")

# --- material table columns (mats[m, c]) ---------------------------------------------------
M_RHO, M_G, M_K, M_Y0, M_H, M_CP = 0, 1, 2, 3, 4, 5
MAT_NC = 6

# --- error codes returned by the kernels ----------------------------------------------------
ERR_NONE = 0
ERR_INVERTED = 1       # zone area <= 0 (tangled zone)
ERR_NONFINITE = 2      # NaN / inf in a zone

# --- columns of the part table ptab[p, c] (int64, one row per grid part of a rank) ------------
P_NOWN = 0       # owned node columns n (local columns 1..n; 0 and n+1 are ghosts)
P_START = 1      # global (unwrapped) column of local node column 1
P_NCOLS = 2      # global node columns of the part (nxz, or nxz + 1 if not periodic)
P_NXZ = 3        # global zone columns
P_PERIODIC = 4   # 1 for a part periodic along x
P_NY = 5         # zone rows (node rows: ny + 1)
P_LIN_K0, P_LIN_K1 = 6, 7   # linear zones (grid.linear): global zone columns [k0, k1) of the part
P_LIN_J0, P_LIN_J1 = 8, 9   # ... and rows [j0, j1); k1 <= k0: none
P_NTAB = 10
# part geometry pgeo[p, c] (float64): x0, y0 of the reference corner, zone size h, m
G_X0, G_Y0, G_H = 0, 1, 2
