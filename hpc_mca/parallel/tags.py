"""The one table of MPI message tags (every point-to-point message of the code has its tag here).

A tag identifies what a message carries between two ranks; two exchanges in flight at the
same time must not share one. Grid messages carry the part index in the low bits.
"""

GRID_HALO = 100              # ghost node columns, every step (+ part index is not needed:
                             # one packed message per neighbour carries every part)
GRID_HALO_ZONES = 110        # ghost zone columns after a column hand-over
GRID_HANDOVER = 200          # columns moving to a neighbour: + 4 * part + (0..3)
MCA_MIGRATE = 300            # automata (and +1: their pairs) changing owner
MCA_GHOST = 400              # full ghost automata at a rebuild
MCA_KINEMATICS = 500         # per-step stage exchanges of ghost automata fields
MCA_MEAN_STRESS = 501
MCA_STRESS = 502
MCA_FORCES = 503
MCA_VELOCITIES = 504
OBJECTS = 7007               # small pickled objects (counts, metadata)


def kind_of(tag):
    """The traffic class of a message tag (for the per-step message and byte counts)."""
    if GRID_HALO <= tag < GRID_HANDOVER:
        return "halo"
    if GRID_HANDOVER <= tag < MCA_MIGRATE:
        return "handover"
    if MCA_MIGRATE <= tag < MCA_KINEMATICS:
        return "migration"
    if MCA_KINEMATICS <= tag < MCA_KINEMATICS + 100:
        return "stages"
    return "other"
