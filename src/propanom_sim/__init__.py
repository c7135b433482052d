"""propanom_sim: the ground floor: the anomaly catalog, the digital twin, telemetry and bags,
the dataset, the node base, the task pool, the Monte Carlo generator and the sim node
(docs/architecture.md)."""

from propanom_sim import catalog
from propanom_sim.twin.design import PlantDesign
from propanom_sim.twin.sampling import sample_settings
from propanom_sim.twin.settings import TrialSettings
from propanom_sim.twin.simulate import Trial, simulate

__all__ = ["PlantDesign", "Trial", "TrialSettings", "catalog", "sample_settings", "simulate"]
