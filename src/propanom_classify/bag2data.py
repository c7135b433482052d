"""propanom-bag2data at its old path: the converter lives in :mod:`propanom_sim.data.bag2data`.

Bags to a dataset is ground-floor work that the detector's tools and the classifier both use
(docs/architecture.md); this module re-exports it, so ``from propanom_classify import bag2data``
and ``python -m propanom_classify.bag2data`` keep working.
"""

import sys

from propanom_sim.data.bag2data import (
    convert,
    count_runs,
    decode_bag,
    expand_bag_paths,
    main,
    scan_bag,
)

__all__ = ["convert", "count_runs", "decode_bag", "expand_bag_paths", "main", "scan_bag"]

if __name__ == "__main__":
    sys.exit(main())
