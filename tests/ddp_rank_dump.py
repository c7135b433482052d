"""``propanom-train`` under torchrun, each rank also writing its final weights and history.

Run by tests/test_ddp.py as ``torchrun ... tests/ddp_rank_dump.py DUMP_DIR <train args>``:
the tool itself (``train.main``), with every result ``train.train`` returns kept and written
to ``DUMP_DIR/rank<R>.pt`` (``{"net": state_dict, "history": JSON}``), so the ranks can be
compared. Test support: the package knows nothing of it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

from propanom_classify.training import train


def main(argv: list[str]) -> int:
    dump, args = Path(argv[0]), argv[1:]
    results: list[train.TrainResult] = []
    run = train.train

    def keep(cfg: train.TrainConfig) -> train.TrainResult:
        res = run(cfg)
        results.append(res)
        return res

    train.train = keep  # main looks train() up in its module when it runs
    code = train.main(args)
    dump.mkdir(parents=True, exist_ok=True)
    for res in results:
        torch.save(
            {"net": res.final_state, "history": json.dumps(res.history)},
            dump / f"rank{res.rank}.pt",
        )
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
