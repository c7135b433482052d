"""Fixed design of the ground-to-vehicle pressurization system (not dispersed per trial).

Sizes are those of a medium launch vehicle's LO2 stage and its ground helium system: a 0.5 m^3
forged-steel ground Tower at 35-37 MPa, a 0.4 m^3 composite Helium Bottle (COPV) at 27-30 MPa,
a 3.0 m diameter x 3.6 m LO2 tank (25.4 m^3) with a helium ullage at 0.16-0.32 MPa.
Flow areas are effective CdA (m^2) of each valve fully open; stroke times in s.
"""

from __future__ import annotations

import math

AMBIENT_PRESSURE_PA = 101_325.0
LOX_TEMPERATURE_K = 90.2  # LO2 saturation at 1 atm

TOWER_BORE_M = 0.56
TOWER_LENGTH_M = 2.0  # vertical cylinder
TOWER_VOLUME_M3 = 0.25 * math.pi * TOWER_BORE_M**2 * TOWER_LENGTH_M  # 0.49 m^3
TOWER_AREA_M2 = math.pi * TOWER_BORE_M * TOWER_LENGTH_M + 0.5 * math.pi * TOWER_BORE_M**2
TOWER_WALL_HEAT_CAPACITY_J_K = 6.0e5  # ~1.25 t of 40 mm steel at 480 J/(kg K)
TOWER_EXTERNAL_UA_W_K = 20.0  # outdoor free convection, ~5 W/(m^2 K)

BOTTLE_VOLUME_M3 = 0.4
BOTTLE_LENGTH_M = 2.0 * (3.0 * 0.4 / (4.0 * math.pi)) ** (1.0 / 3.0)  # sphere diameter
BOTTLE_AREA_M2 = math.pi * BOTTLE_LENGTH_M**2
BOTTLE_WALL_HEAT_CAPACITY_J_K = 1.0e5  # liner + overwrap
BOTTLE_EXTERNAL_UA_W_K = 13.0

TANK_DIAMETER_M = 3.0
TANK_HEIGHT_M = 3.6
TANK_VOLUME_M3 = 0.25 * math.pi * TANK_DIAMETER_M**2 * TANK_HEIGHT_M
TANK_WALL_HEAT_CAPACITY_J_K = 3.0e5  # dry (ullage) part of the aluminium wall
TANK_EXTERNAL_UA_W_K = 25.0  # through the foam insulation
TANK_WALL_TO_LIQUID_UA_W_K = 30.0  # conduction down the wall into the wetted part

#: Valve order follows catalog.VALVES: SOV-TOW, SOV-HB, SOV-PT1, SOV-PT2, LRV.
VALVE_CDA_M2 = (2.8e-5, 2.5e-5, 5.0e-6, 5.0e-6, 1.0e-3)
VALVE_OPEN_TIME_S = (0.05, 0.05, 0.05, 0.05, 0.25)
VALVE_CLOSE_TIME_S = (0.05, 0.05, 0.05, 0.05, 0.30)

#: Schedule (s): lockup and SOV-PT test at 1100, unlock at 1125, pre-launch from 1200 in three
#: pressure-band steps.
T_LOCKUP_VALVE_TEST_S = 1100.0
T_UNLOCK_S = 1125.0
T_LOCKUP_PRELAUNCH_S = 1200.0
T_PRELAUNCH_STEP2_S = 1215.0
T_PRELAUNCH_STEP3_S = 1230.0

#: Integrator steps per output sample (max step = sample period / this); 1 keeps the fixed-step
#: trial within 0.1 % of the SciPy reference (tested limit 0.5 %).
STEPS_PER_SAMPLE = 1

#: 1-sigma transducer noise per channel (catalog.CHANNELS order, SI units): 0.02 % of a
#: 50 MPa range for Tower and Bottle, 0.03 % of 700 kPa for the ullage, 0.2 K for the
#: temperatures, 2 mm for the LO2 level probe. Out-of-catalog sensor faults are sized in it.
SENSOR_NOISE_SIGMA: tuple[float, ...] = (10.0e3, 0.2, 10.0e3, 0.2, 200.0, 0.2, 0.002)
