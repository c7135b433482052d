"""propanom_classify."""
