"""Where each sensor reads on this rank: the SENS kernel table of engine.stages.sample_sensors.

A sensor in a grid part reads the velocity of the node nearest to its reference position and
the stress of the zone containing it (grid.probe.locate); a sensor outside every grid part
reads the automaton nearest to it at the start (by gid). Each rank fills the sensors whose
node, zone or automaton it owns; the others stay NaN and the recorder merges the ranks.
"""
import numpy as np

from hpc_mca.grid.probe import locate


def nearest_automata(sensors, geoms, a):
    """Sensor index -> gid of the automaton nearest to it, for sensors not in a grid part.
    a : automaton arrays with x, y, gid (the job's automata at the start)."""
    out = {}
    for s, sen in enumerate(sensors):
        if locate(geoms, sen.x, sen.y) is not None or a["x"].size == 0:
            continue
        k = int(np.argmin((a["x"] - sen.x) ** 2 + (a["y"] - sen.y) ** 2))
        out[s] = int(a["gid"][k])
    return out


class Sensors:
    """The job's sensors mapped to this rank's local arrays (rebuilt when they change).

    sensors : the job's; geoms : grid part geometries; mca_gids : sensor index -> gid of the
    automaton it reads (sensors outside the grid).
    """

    def __init__(self, sensors, geoms, mca_gids):
        self.n = len(sensors)
        self.where = [locate(geoms, s.x, s.y) for s in sensors]
        self.mca_gids = dict(mca_gids)
        self._key = None

    def bundle(self, grid, mca):
        """SENS = (g_tab (n, 5) int64 rows (part, local node column, row, local zone column,
        zone row), -1 where not held here; m_idx (n,) local automaton index or -1)."""
        key = (grid.version if grid is not None else None,
               mca.version if mca is not None else None)
        if key == self._key:
            return self._sens
        g_tab = np.full((self.n, 5), -1, dtype=np.int64)
        for s, loc in enumerate(self.where):
            if loc is None or grid is None:
                continue
            p, i, j, k, l = loc
            part = grid.parts[p]
            li = part.global_to_local_col(i)
            lk = part.global_to_local_col(k)
            if li is None and lk is None:
                continue
            g_tab[s] = (p, -1 if li is None else li, j, -1 if lk is None else lk, l)
        m_idx = np.full(self.n, -1, dtype=np.int64)
        if mca is not None:
            for s, gid in self.mca_gids.items():
                k = mca.local_index(gid)
                if k is not None:
                    m_idx[s] = k
        self._sens = (g_tab, m_idx)
        self._key = key
        return self._sens
