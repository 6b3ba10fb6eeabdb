"""MCA material data and the material table (small arrays indexed by material id)."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields as dc_fields

import numpy as np

from .fields import FRACTURE_IDS

INF = math.inf


@dataclass
class Material:
    """One MCA material (SI units: Pa, kg m-3, m, m s-1).

    Parameters
    ----------
    G, K : shear and bulk modulus, Pa.
    rho : density, kg m-3.
    D : coefficient of the mean-stress term in the pair law (1.2). ``None`` (default) gives
        the many-body value D = lambda/K_bulk = 1 - 2G/(3K). ``D = 0`` is the pair-spring
        DEM variant (no many-body term; central + tangential springs of stiffness 2G).
    Y0, H : von Mises yield stress and linear hardening modulus, Pa (Y0 = inf: elastic).
    fracture : "none", "drucker_prager" (sigma_c, sigma_t), "stress_intensity"
        (sigma_crit) or "pair_strain" (h_break, m).
    mu : Coulomb friction coefficient of unlinked contacts.
    bondable, sigma_bond, h_bond, v_bond, weld_factor : bonding of unlinked contacts (1.14):
        a contact of two bondable materials links when (-sigma_hat >= sigma_bond or
        h <= -h_bond) and |dl|/dt <= v_bond; the new link keeps q, sigma, tau and its
        strength is weld_factor x the material strength.
    overlap_frac : overlap guard; a pair with r < overlap_frac (q0_ij + q0_ji) stops the run.
    damp : pair damping rate beta, 1/s (:mod:`hpc_mca.mca.damping`); 0 = none.
    """

    G: float
    K: float
    rho: float
    D: float | None = None
    Y0: float = INF
    H: float = 0.0
    fracture: str = "none"
    sigma_c: float = INF
    sigma_t: float = INF
    sigma_crit: float = INF
    h_break: float = INF
    mu: float = 0.0
    bondable: bool = False
    sigma_bond: float = INF
    h_bond: float = INF
    v_bond: float = INF
    weld_factor: float = 1.0
    overlap_frac: float = 0.5
    damp: float = 0.0

    @classmethod
    def from_E_nu(cls, E: float, nu: float, rho: float, **kw) -> "Material":
        """Material from Young's modulus and Poisson ratio (plane strain uses them as is)."""
        G = E / (2.0 * (1.0 + nu))
        K = E / (3.0 * (1.0 - 2.0 * nu))
        return cls(G=G, K=K, rho=rho, **kw)

    @classmethod
    def from_G_nu(cls, G: float, nu: float, rho: float, **kw) -> "Material":
        return cls.from_E_nu(2.0 * G * (1.0 + nu), nu, rho, **kw)

    @property
    def lam(self) -> float:
        return self.K - 2.0 * self.G / 3.0

    @property
    def nu(self) -> float:
        return self.lam / (2.0 * (self.lam + self.G))

    @property
    def M(self) -> float:
        """P-wave modulus lambda + 2G."""
        return self.lam + 2.0 * self.G

    @property
    def D_eff(self) -> float:
        return self.lam / self.K if self.D is None else float(self.D)

    @property
    def cp(self) -> float:
        """Continuum plane-strain P speed sqrt((lambda+2G)/rho)."""
        return math.sqrt(self.M / self.rho)

    @property
    def cs(self) -> float:
        return math.sqrt(self.G / self.rho)

    def validate(self) -> None:
        if not (self.G > 0 and self.K > 0 and self.rho > 0):
            raise ValueError("Material needs G > 0, K > 0, rho > 0")
        if self.fracture not in FRACTURE_IDS:
            raise ValueError(f"unknown fracture criterion {self.fracture!r}; "
                             f"choose one of {sorted(FRACTURE_IDS)}")
        if self.D is None and self.nu > 0.45:
            raise ValueError(f"nu = {self.nu:.3f} > 0.45: the closure (1.4) degenerates as nu -> 1/2")
        if self.fracture == "drucker_prager" and not (0 < self.sigma_t < INF and 0 < self.sigma_c < INF):
            raise ValueError("drucker_prager needs finite sigma_c > 0 and sigma_t > 0")


# material table columns: name -> dtype (one 1-D array per column, indexed by material id)
MATERIAL_COLUMNS = {
    "G": np.float64, "K": np.float64, "D": np.float64, "rho": np.float64,
    "Y0": np.float64, "H": np.float64, "fcrit": np.int64, "sigma_c": np.float64,
    "sigma_t": np.float64, "sigma_crit": np.float64, "h_break": np.float64, "mu": np.float64,
    "bondable": np.int64, "sigma_bond": np.float64, "h_bond": np.float64, "v_bond": np.float64,
    "weld_factor": np.float64, "overlap_frac": np.float64, "damp": np.float64,
}


class MaterialTable:
    """Materials as small 1-D arrays indexed by material id (``table.G[m]`` etc.)."""

    def __init__(self, materials):
        if isinstance(materials, Material):
            materials = [materials]
        self.materials = list(materials)
        for m in self.materials:
            m.validate()
        n = len(self.materials)
        for name, dt in MATERIAL_COLUMNS.items():
            setattr(self, name, np.zeros(n, dtype=dt))
        for k, m in enumerate(self.materials):
            self.G[k] = m.G
            self.K[k] = m.K
            self.D[k] = m.D_eff
            self.rho[k] = m.rho
            self.Y0[k] = m.Y0
            self.H[k] = m.H
            self.fcrit[k] = FRACTURE_IDS[m.fracture]
            self.sigma_c[k] = m.sigma_c
            self.sigma_t[k] = m.sigma_t
            self.sigma_crit[k] = m.sigma_crit
            self.h_break[k] = m.h_break
            self.mu[k] = m.mu
            self.bondable[k] = 1 if m.bondable else 0
            self.sigma_bond[k] = m.sigma_bond
            self.h_bond[k] = m.h_bond
            self.v_bond[k] = m.v_bond
            self.weld_factor[k] = m.weld_factor
            self.overlap_frac[k] = m.overlap_frac
            self.damp[k] = m.damp

    def __len__(self):
        return len(self.materials)

    def __getitem__(self, k) -> Material:
        return self.materials[k]

    def state_dict(self) -> dict:
        return {"materials": [{f.name: getattr(m, f.name) for f in dc_fields(m)}
                              for m in self.materials]}

    @classmethod
    def from_state_dict(cls, d: dict) -> "MaterialTable":
        return cls([Material(**m) for m in d["materials"]])
