"""Helium properties for the twin: real-gas equation of state and transport, in SI units.

Equation of state: virial form truncated at the second coefficient, in density,

    P = rho R T (1 + B(T) rho),      Z = 1 + B(T) rho,

with an *effective* B(T) = B0 + B1 T fitted to NIST helium compressibility at 10-40 MPa and
250-320 K (it absorbs the third virial term, so Z is 1.10-1.18 at 20-40 MPa and 290 K, as
tabulated). The consistent internal energy is u = cv T - R T^2 B'(T) rho, which inverts in
closed form for T given (rho, u), so no iteration and no property-library call per step.
Transport (viscosity, conductivity) follows the dilute-gas power law ~T^0.7, which holds for
helium to a few percent up to 40 MPa.

All functions are numba-compiled scalars so the plant kernel can inline them.
"""

from __future__ import annotations

import math

from numba import njit

#: Specific gas constant of helium, J/(kg K).
R_HE: float = 2077.1
#: Ratio of specific heats of a monatomic gas.
GAMMA: float = 5.0 / 3.0
#: Ideal-gas specific heats, J/(kg K).
CV_HE: float = 1.5 * R_HE
CP_HE: float = 2.5 * R_HE
#: Effective second virial coefficient B(T) = B0 + B1 T, m^3/kg and m^3/(kg K).
B0_HE: float = 3.5e-3
B1_HE: float = -1.0e-6
#: Dilute-gas viscosity (Pa s) and conductivity (W/(m K)) at 300 K; both scale as T^0.7.
MU_300: float = 1.99e-5
K_300: float = 0.1567
#: Prandtl number of helium (nearly constant with T).
PRANDTL_HE: float = CP_HE * MU_300 / K_300


@njit(cache=True)
def virial_b(temperature_k: float) -> float:
    """Effective second virial coefficient B(T), m^3/kg."""
    return B0_HE + B1_HE * temperature_k


@njit(cache=True)
def pressure(density: float, temperature_k: float) -> float:
    """Pressure (Pa) from density (kg/m^3) and temperature (K)."""
    return density * R_HE * temperature_k * (1.0 + virial_b(temperature_k) * density)


@njit(cache=True)
def compressibility(density: float, temperature_k: float) -> float:
    """Compressibility factor Z = P / (rho R T)."""
    return 1.0 + virial_b(temperature_k) * density


@njit(cache=True)
def internal_energy(density: float, temperature_k: float) -> float:
    """Specific internal energy (J/kg), zero at 0 K for the ideal gas part."""
    return CV_HE * temperature_k - R_HE * B1_HE * temperature_k * temperature_k * density


@njit(cache=True)
def temperature(density: float, specific_energy: float) -> float:
    """Temperature (K) that gives ``specific_energy`` (J/kg) at ``density`` (kg/m^3).

    Solves k T^2 + cv T - u = 0 with k = -R B1 rho >= 0, in the cancellation-free form.
    """
    k = -R_HE * B1_HE * density
    return 2.0 * specific_energy / (CV_HE + math.sqrt(CV_HE * CV_HE + 4.0 * k * specific_energy))


@njit(cache=True)
def density(pressure_pa: float, temperature_k: float) -> float:
    """Density (kg/m^3) at pressure (Pa) and temperature (K): root of B rho^2 + rho - P/(RT)."""
    rho_ideal = pressure_pa / (R_HE * temperature_k)
    b = virial_b(temperature_k)
    return 2.0 * rho_ideal / (1.0 + math.sqrt(1.0 + 4.0 * b * rho_ideal))


@njit(cache=True)
def enthalpy(density: float, temperature_k: float) -> float:
    """Specific enthalpy h = u + P/rho (J/kg)."""
    return internal_energy(density, temperature_k) + R_HE * temperature_k * (
        1.0 + virial_b(temperature_k) * density
    )


@njit(cache=True)
def viscosity_conductivity(temperature_k: float) -> tuple[float, float]:
    """Dynamic viscosity (Pa s) and thermal conductivity (W/(m K)) at ``temperature_k``."""
    x = (temperature_k / 300.0) ** 0.7
    return MU_300 * x, K_300 * x
