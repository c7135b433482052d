"""The errors of propanom_classify's library code.

Each is a ValueError (bad input: a command-line tool exits 1 with its message, see
:mod:`propanom_sim.cli`); none names a ``--flag``: a tool that reads its settings from flags
says which flag in its own message. ``propanom_classify.modelfile.ModelFileError`` is the old
path of :class:`ModelFileError`.
"""

from __future__ import annotations


class ModelFileError(ValueError):
    """A model file that is missing, malformed or does not match the catalog."""


class TrainingError(ValueError):
    """Training settings, data or a checkpoint that training cannot use; says which."""


class DeviceError(ValueError):
    """A torch device, thread count or process group this machine cannot give."""


class MonitorCardError(ValueError):
    """A monitor card that is missing or is not a card."""


class CommissioningError(ValueError):
    """Runs a monitor cannot be commissioned on, or a card it will not overwrite; says which."""
