"""Training on several processes (``torchrun``): the process group and the few collectives.

``torchrun --nproc-per-node K -m propanom_classify.training.train ...`` starts K processes with
``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``, ``LOCAL_WORLD_SIZE`` and ``MASTER_ADDR/PORT`` in the
environment. :func:`process_group` turns that into a :class:`Ranks` and a process group
(backend ``nccl`` for ``--device cuda``, ``gloo`` on CPU); without it (no ``WORLD_SIZE`` or
``WORLD_SIZE=1``) it gives the single-process ``Ranks()`` and creates no group, so a plain run
does exactly what it did before. Every collective here is a no-op for one process.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta

import numpy as np
import torch
import torch.distributed as dist

from propanom_classify.errors import DeviceError

#: Seconds a collective (and the start-up rendezvous) may wait for the other ranks; override
#: with ``PROPANOM_DIST_TIMEOUT_S``. A rank that dies is noticed sooner: torchrun stops the rest.
DEFAULT_TIMEOUT_S = 600.0


@dataclass(frozen=True)
class Ranks:
    """This process's place among the training processes (one process: the defaults)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    local_world_size: int = 1
    backend: str | None = None  # None: no process group

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the one process that prints and writes files."""
        return self.rank == 0

    def threads(self, requested: int | None) -> int | None:
        """CPU threads for this process: the node's ``requested`` (None or 0: all cores)
        shared among the local ranks, at least 1 each. One process: ``requested`` unchanged."""
        if not self.distributed or (requested is not None and requested < 0):
            return requested  # setup_torch applies the default or reports the bad value
        return max(1, (requested or os.cpu_count() or 1) // self.local_world_size)

    def device(self, device: str) -> str:
        """``cuda`` -> this process's GPU ``cuda:LOCAL_RANK``; ``cpu`` unchanged."""
        return f"cuda:{self.local_rank}" if device == "cuda" and self.distributed else device

    def shard(self, indices: np.ndarray) -> np.ndarray:
        """This rank's contiguous part of ``indices`` (sizes differ by at most 1; may be empty).

        Contiguous, so the ranks' parts in rank order are ``indices`` again.
        """
        if not self.distributed:
            return indices
        return np.array_split(np.asarray(indices), self.world_size)[self.rank]

    def _comm_device(self) -> torch.device:
        return (
            torch.device("cuda", self.local_rank) if self.backend == "nccl" else torch.device("cpu")
        )

    def sum(self, values: Sequence[float]) -> list[float]:
        """Element-wise sum over the ranks (float64), the same on every rank."""
        if not self.distributed:
            return [float(v) for v in values]
        t = torch.tensor(
            [float(v) for v in values], dtype=torch.float64, device=self._comm_device()
        )
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return t.tolist()

    def from_main(self, values: Sequence[float]) -> list[float]:
        """Rank 0's ``values`` on every rank (so decisions taken from them agree)."""
        if not self.distributed:
            return [float(v) for v in values]
        t = torch.tensor(
            [float(v) for v in values], dtype=torch.float64, device=self._comm_device()
        )
        dist.broadcast(t, src=0)
        return t.tolist()

    def gather(self, array: np.ndarray) -> list[np.ndarray]:
        """Every rank's ``array``, in rank order, on every rank."""
        if not self.distributed:
            return [array]
        out: list[np.ndarray | None] = [None] * self.world_size
        dist.all_gather_object(out, array)
        return [a for a in out if a is not None]

    def check_same(self, module: torch.nn.Module) -> None:
        """Raise on every rank unless all ranks hold bit-identical parameters and buffers.

        DDP broadcasts rank 0's weights at the start and every rank then applies the same
        averaged gradient; this checks that it stayed so (a cheap broadcast for this model).
        """
        if not self.distributed:
            return
        dev = self._comm_device()
        mine = torch.cat(
            [t.detach().reshape(-1).to(dev, torch.float64) for t in module.state_dict().values()]
        )
        main = mine.clone()
        dist.broadcast(main, src=0)
        differ = torch.tensor([float(not torch.equal(mine, main))], dtype=torch.float64, device=dev)
        dist.all_reduce(differ, op=dist.ReduceOp.SUM)
        if differ.item():
            raise RuntimeError(
                f"the weights of {int(differ.item())} rank(s) differ from rank 0's; "
                "distributed training went out of step"
            )


def launched() -> bool:
    """True when this process is one of several started by torchrun (``WORLD_SIZE`` > 1)."""
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


@contextmanager
def process_group(device: str, timeout_s: float | None = None) -> Iterator[Ranks]:
    """The :class:`Ranks` of this process, inside a process group when launched by torchrun.

    Backend ``nccl`` for ``device == "cuda"`` (each rank on GPU ``LOCAL_RANK``), ``gloo``
    otherwise. The group is destroyed on leaving, also on error. A group that already exists
    (a caller's own) is used and left alone.
    """
    if not launched():
        yield Ranks()
        return
    if not dist.is_available():
        raise DeviceError("WORLD_SIZE > 1 but this torch has no torch.distributed")
    world = int(os.environ["WORLD_SIZE"])
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(world)))
    backend = "nccl" if device == "cuda" else "gloo"
    if backend == "nccl":
        if not torch.cuda.is_available():
            raise DeviceError("device cuda: no CUDA device is available (this torch is CPU-only?)")
        if local_rank >= torch.cuda.device_count():
            raise DeviceError(
                f"local rank {local_rank} has no GPU ({torch.cuda.device_count()} visible): "
                "start at most as many processes per node as there are GPUs"
            )
        torch.cuda.set_device(local_rank)
    own = not dist.is_initialized()
    if own:
        if timeout_s is None:
            timeout_s = float(os.environ.get("PROPANOM_DIST_TIMEOUT_S", DEFAULT_TIMEOUT_S))
        dist.init_process_group(backend, timeout=timedelta(seconds=timeout_s))
    try:
        yield Ranks(
            rank=dist.get_rank(),
            world_size=dist.get_world_size(),
            local_rank=local_rank,
            local_world_size=local_world,
            backend=dist.get_backend(),
        )
    finally:
        if own:
            dist.destroy_process_group()
