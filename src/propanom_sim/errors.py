"""The errors of propanom_sim: every problem its code finds in what it is given.

Each is a ValueError (bad input: a file, a map, a bag, a dataset; a command-line tool exits 1
with its message, see :mod:`propanom_sim.cli`) but :class:`SchedulerError`, a RuntimeError:
the cluster, not the input, is at fault. The modules that raise them re-export them under
their old names (``propanom_sim.bag.bags.BagError`` and so on).
"""

from __future__ import annotations


class BagError(ValueError):
    """A bag that cannot be read as the project's telemetry; the message names the bag."""


class MapError(ValueError):
    """A map file that cannot be applied; the message names the file and the entry."""


class ReplayError(ValueError):
    """A bag or map that cannot be replayed; the message names what is wrong."""


class DatasetError(ValueError):
    """A dataset that cannot be written or read as asked; the message names what and where."""


class SchedulerError(RuntimeError):
    """The cluster cannot run the work: unreachable, no workers, other package versions, or a
    task that failed for reasons of its environment (or kept killing its workers)."""


class UsageError(Exception):
    """A command line that asks for something the tool cannot do (exit status 2).

    Raised by command-line code only, about its arguments: library code raises the errors
    above (or its package's), which never name a ``--flag``.
    """
