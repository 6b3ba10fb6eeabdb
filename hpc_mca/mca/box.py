"""Periodic box of an MCA system (general 2x2 cell, optionally deforming affinely)."""
from __future__ import annotations

import numpy as np


class Box:
    """Periodic cell ``H`` (columns = lattice vectors a, b) and its rate ``Hdot``.

    Only the directions flagged periodic are wrapped (minimum image in fractional
    coordinates s = H^-1 dr). For a non-periodic direction the corresponding column only has
    to keep H invertible. ``Hdot`` gives the velocity of the periodic images (affine
    deformation of the cell, e.g. homogeneous-strain patch tests): the relative velocity of a
    partner seen through image k is V_j - V_i - Hdot k.
    """

    def __init__(self, H=None, periodic=(False, False), Hdot=None):
        self.periodic = (bool(periodic[0]), bool(periodic[1]))
        self.H = np.eye(2) if H is None else np.array(H, dtype=np.float64).reshape(2, 2)
        self.Hdot = np.zeros((2, 2)) if Hdot is None else np.array(Hdot, dtype=np.float64).reshape(2, 2)
        self.arr = np.zeros(12)
        self._pack()

    @classmethod
    def rectangular(cls, Lx=None, Ly=None):
        """Orthogonal box; a length given as None means that direction is not periodic."""
        H = np.diag([Lx if Lx else 1.0, Ly if Ly else 1.0])
        return cls(H, (Lx is not None, Ly is not None))

    def _pack(self):
        if abs(np.linalg.det(self.H)) <= 0.0:
            raise ValueError("box matrix H is singular")
        self.arr[0:4] = self.H.ravel()
        self.arr[4:8] = np.linalg.inv(self.H).ravel()
        self.arr[8:12] = self.Hdot.ravel()

    def set(self, H=None, Hdot=None):
        """Update the cell (e.g. each step of an affinely deformed periodic patch)."""
        if H is not None:
            self.H = np.array(H, dtype=np.float64).reshape(2, 2)
        if Hdot is not None:
            self.Hdot = np.array(Hdot, dtype=np.float64).reshape(2, 2)
        self._pack()

    @property
    def px(self) -> int:
        return int(self.periodic[0])

    @property
    def py(self) -> int:
        return int(self.periodic[1])

    @property
    def orthogonal(self) -> bool:
        return self.H[0, 1] == 0.0 and self.H[1, 0] == 0.0

    def min_image(self, dx, dy):
        """numpy version of kernels.min_image (same arithmetic)."""
        dx = np.asarray(dx, dtype=np.float64)
        dy = np.asarray(dy, dtype=np.float64)
        if not (self.px or self.py):
            return dx.copy(), dy.copy()
        a = self.arr
        s0 = a[4] * dx + a[5] * dy
        s1 = a[6] * dx + a[7] * dy
        k0 = np.floor(s0 + 0.5) if self.px else np.zeros_like(dx)
        k1 = np.floor(s1 + 0.5) if self.py else np.zeros_like(dx)
        return dx - (a[0] * k0 + a[1] * k1), dy - (a[2] * k0 + a[3] * k1)

    def state_dict(self) -> dict:
        return {"H": self.H.copy(), "Hdot": self.Hdot.copy(), "periodic": self.periodic}

    @classmethod
    def from_state_dict(cls, d) -> "Box":
        return cls(d["H"], d["periodic"], d["Hdot"])
