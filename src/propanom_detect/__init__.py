"""propanom_detect."""
