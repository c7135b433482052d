"""propanom_sim: the digital twin, anomaly catalog, Monte Carlo generator and sim node."""

from propanom_sim import catalog
from propanom_sim.sampling import sample_settings
from propanom_sim.settings import TrialSettings
from propanom_sim.simulate import Trial, simulate

__all__ = ["Trial", "TrialSettings", "catalog", "sample_settings", "simulate"]
