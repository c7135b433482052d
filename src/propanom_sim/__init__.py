"""propanom_sim: the digital twin, anomaly catalog, Monte Carlo generator and sim node."""

from propanom_sim import catalog

__all__ = ["catalog"]
