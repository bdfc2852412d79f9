"""Grain material: the contact model's parameters (docs/model.md) in SI units.

Stored fields are what a user may set; everything the model derives from them (δ_eq, k_n, F_adh,
a_eq, spring constants, yield limits, E_br) is a property, so it can never go out of step.
Every modelling choice of docs/model.md is a named field with its default and its reason.
"""
from __future__ import annotations

import math
from typing import Literal

from dustcollide.schemas.base import Schema
from pydantic import ConfigDict, Field, field_validator


class Material(Schema):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    name: str = "silica-0.76um"
    radius: float = Field(0.76e-6, gt=0, description="grain radius r [m]")
    mass: float = Field(3.68e-15, gt=0, description="grain mass m [kg] (paper: 3.68e-15)")
    surface_energy: float = Field(0.025, ge=0, description="specific surface energy γ [J/m²]")
    youngs_modulus: float = Field(54e9, gt=0, description="Young's modulus Y [Pa]")
    poisson_ratio: float = Field(0.17, gt=-1, lt=0.5, description="Poisson number ν, in (−1, 0.5)")
    # CHOICE (model §3.2, reading H1): 0.5 ns Brilliantov time × Y/(1−ν²); the paper's "0.5 ns²" is
    # dimensionally impossible. Bracket with 18.5 and 55.6 Pa s when checking sensitivity.
    normal_damping: float = Field(27.8, ge=0, description="dissipation constant A of Eq. 1 [Pa s]")
    inertia_factor: float = Field(0.4, gt=0, description="I = inertia_factor·m·r² (solid sphere)")
    # Each tangential mode can be switched off (friction-free comparisons with other codes).
    sliding: bool = True
    rolling: bool = True
    twisting: bool = True
    # Yield (plastic slip) of the tangential springs; off only for conservation tests (model §8 T11).
    tangential_yield: bool = True
    # CHOICE (model §4.1): springs use the constant equilibrium contact radius a_eq = √(R_eff δ_eq).
    contact_radius: Literal["equilibrium"] = "equilibrium"
    # CHOICE (model §4.2): Mindlin-consistent G* = G/(2(2−ν)); "dustcollider" uses G/(2(1−ν²)).
    sliding_modulus: Literal["mindlin", "dustcollider"] = "mindlin"
    # CHOICE (model §4.3): critical rolling displacement ξ_r,crit [m]; test 2 Å and 32 Å too.
    rolling_critical_displacement: float = Field(8e-10, gt=0)
    # CHOICE (model §4.3): F_c in k_r = 4F_c/R_eff: DT's JKR 3πγR_eff, or the DMT pull-off 4πγR_eff.
    rolling_critical_force: Literal["jkr", "dmt"] = "jkr"
    # MECHANISM, off by default (docs/model.md §4.5, docs/calibration.md): viscous damping of the
    # sliding, rolling and twisting springs, as in Luding-type models. The damping ratio ζ of
    # each mode's small oscillation between two grains; the damped force is capped at the
    # spring's yield limit. 0 keeps the model of the paper's family (no tangential viscosity).
    tangential_damping: float = Field(0.0, ge=0, le=10, description="damping ratio ζ of the "
                                      "sliding, rolling and twisting springs (0: none)")

    @field_validator("name")
    @classmethod
    def _name_nonempty(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("material name must not be empty")
        return v

    # --- derived quantities (docs/model.md §1, §4, §6) ---
    @property
    def reduced_radius(self) -> float:
        return self.radius / 2

    @property
    def reduced_mass(self) -> float:
        return self.mass / 2

    @property
    def moment_of_inertia(self) -> float:
        return self.inertia_factor * self.mass * self.radius**2

    @property
    def effective_modulus(self) -> float:
        """E* = Y / (2(1−ν²)) for a pair of identical grains."""
        return self.youngs_modulus / (2 * (1 - self.poisson_ratio**2))

    @property
    def hertz_constant(self) -> float:
        """k_n = (4/3) E* √R_eff [N m^-3/2]."""
        return 4.0 / 3.0 * self.effective_modulus * math.sqrt(self.reduced_radius)

    @property
    def adhesion_force(self) -> float:
        """F_adh = 2πγr = 4πγR_eff (DMT pull-off) [N]."""
        return 4 * math.pi * self.surface_energy * self.reduced_radius

    @property
    def equilibrium_overlap(self) -> float:
        """δ_eq, the root of k_n δ^{3/2} = F_adh [m]."""
        return (self.adhesion_force / self.hertz_constant) ** (2.0 / 3.0)

    @property
    def equilibrium_contact_radius(self) -> float:
        return math.sqrt(self.reduced_radius * self.equilibrium_overlap)

    @property
    def shear_modulus(self) -> float:
        return self.youngs_modulus / (2 * (1 + self.poisson_ratio))

    @property
    def sliding_shear_modulus(self) -> float:
        nu = self.poisson_ratio
        if self.sliding_modulus == "mindlin":
            return self.shear_modulus / (2 * (2 - nu))
        return self.shear_modulus / (2 * (1 - nu**2))

    @property
    def sliding_stiffness(self) -> float:
        """k_s = 8 G* a [N/m]."""
        return 8 * self.sliding_shear_modulus * self.equilibrium_contact_radius

    @property
    def sliding_critical_displacement(self) -> float:
        """ξ_s,crit = (2−ν) a / (16π) [m]."""
        return (2 - self.poisson_ratio) * self.equilibrium_contact_radius / (16 * math.pi)

    @property
    def sliding_critical_force(self) -> float:
        return self.sliding_stiffness * self.sliding_critical_displacement

    @property
    def critical_force(self) -> float:
        """F_c of the rolling constant: 3πγR_eff (JKR) or 4πγR_eff (DMT)."""
        factor = 3.0 if self.rolling_critical_force == "jkr" else 4.0
        return factor * math.pi * self.surface_energy * self.reduced_radius

    @property
    def rolling_stiffness(self) -> float:
        """k_r = 4 F_c / R_eff [N/m]."""
        return 4 * self.critical_force / self.reduced_radius

    @property
    def rolling_critical_torque(self) -> float:
        return self.rolling_stiffness * self.reduced_radius * self.rolling_critical_displacement

    @property
    def twisting_stiffness(self) -> float:
        """k_t = (16/3)(G/2) a³ [N m/rad]."""
        return 16.0 / 3.0 * (self.shear_modulus / 2) * self.equilibrium_contact_radius**3

    @property
    def twisting_critical_angle(self) -> float:
        return 1.0 / (16 * math.pi)

    @property
    def twisting_critical_torque(self) -> float:
        return self.twisting_stiffness * self.twisting_critical_angle

    # --- tangential damping (off by default): η = 2 ζ √(k μ) for each mode's effective mass μ
    # of two identical grains, so that its small oscillation decays with damping ratio ζ ---
    @property
    def sliding_damping(self) -> float:
        """η_s [N s/m]: μ = 1/(2/m + 2r²/I), the slip's inertia with the grains free to spin."""
        mu = 1.0 / (2.0 / self.mass + 2.0 * self.radius**2 / self.moment_of_inertia)
        return 2.0 * self.tangential_damping * math.sqrt(self.sliding_stiffness * mu)

    @property
    def rolling_damping(self) -> float:
        """η_r [N s/m] on the rolling pseudo-force: ξ_r'' = −(2R_eff²/I)(k_r ξ_r + η_r ξ_r')."""
        return self.tangential_damping * math.sqrt(2.0 * self.rolling_stiffness
                                                   * self.moment_of_inertia) / self.reduced_radius

    @property
    def twisting_damping(self) -> float:
        """η_t [N m s/rad]: φ'' = −(2/I)(k_t φ + η_t φ')."""
        return self.tangential_damping * math.sqrt(2.0 * self.twisting_stiffness * self.moment_of_inertia)

    @property
    def breakup_energy(self) -> float:
        """E_br = (3/5) F_adh δ_eq, work to separate a contact from δ_eq [J]."""
        return 0.6 * self.adhesion_force * self.equilibrium_overlap

    @property
    def normal_period(self) -> float:
        """Period of small undamped normal oscillations about δ_eq [s] (docs/model.md §8 T4)."""
        k_lin = 1.5 * self.hertz_constant * math.sqrt(self.equilibrium_overlap)
        return 2 * math.pi * math.sqrt(self.reduced_mass / k_lin)

    def normal_force(self, overlap: float, normal_rate: float = 0.0) -> float:
        """Eq. 1, positive repulsive; zero without overlap. A reference for tests and reports."""
        if overlap <= 0:
            return 0.0
        return (self.hertz_constant * overlap**1.5 - self.adhesion_force
                - self.normal_damping * math.sqrt(self.reduced_radius * overlap) * normal_rate)


# Fields of a mechanism added after the first kernel, with the value that switches it off: at
# that value a Material's identity (identity_dump, which run keys and campaign physics hash)
# leaves it out, so every run key stored before the field existed stays valid.
OFF_BY_DEFAULT = {"tangential_damping": 0.0}


def identity_dump(material: Material) -> dict:
    """The material as run keys and campaign physics hash it (JSON mode)."""
    data = material.model_dump(mode="json")
    for name, off in OFF_BY_DEFAULT.items():
        if data.get(name) == off:
            del data[name]
    return data


# FITTED, not the paper's: the closest point to the paper's sph-sph critical velocities found by
# docs/calibration.md (A and ξ_r,crit, each inside its literature range; docs/model.md §3.2, §4.3).
FITTED = "silica-0.76um-fitted"
MATERIAL_PRESETS: dict[str, Material] = {
    "silica-0.76um": Material(),
    FITTED: Material(name=FITTED, normal_damping=55.6, rolling_critical_displacement=3.2e-9),
}


def material_preset(name: str, **overrides) -> Material:
    if name not in MATERIAL_PRESETS:
        raise ValueError(f"unknown material preset {name!r}; expected one of {sorted(MATERIAL_PRESETS)}")
    base = MATERIAL_PRESETS[name].model_dump()
    base.update(overrides)
    return Material(**base)
