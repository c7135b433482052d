"""propanom-train under torchrun: 2 gloo ranks on CPU against the one-process run.

Each run is
``python -m torch.distributed.run --nproc-per-node 2 -m propanom_classify.training.train`` on
the tiny synthetic set of test_classify_train.py (16 training trials, batch 5: every step
splits 3 + 2 trials, and the last step's single trial leaves rank 1 a zero-weight dummy).
Every wait has a deadline; a run that passes it is killed, torchrun and its workers.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import torch

from propanom_classify.modelfile import read_header
from propanom_classify.training import train
from propanom_classify.training.distributed import Ranks
from propanom_classify.training.train import TrainConfig, run_paths
from synthetic import write_synthetic_dataset

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

RANK_DUMP = Path(__file__).with_name("ddp_rank_dump.py")
RUN_TIMEOUT_S = 120.0  # one torchrun start-up + 3 tiny epochs takes about 10 s here
EPOCHS, BATCH, SEED, LR = 3, 5, 5, 1e-2
#: 1 vs 2 ranks (same global batches, float summation order differs); measured on the 2-core
#: CPU: losses 1.7e-7 relative, weights 6.9e-5 absolute (Adam turns rounding noise in tiny
#: gradients into steps up to lr), macro F1 equal (docs/classifier.md).
LOSS_RTOL, WEIGHT_ATOL, F1_ATOL = 1e-5, 1e-3, 1e-3


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("ds") / "tiny"
    write_synthetic_dataset(path, trials_per_class=6, n_samples=200, classes=(0, 2, 3, 17))
    return path


def _args(dataset, out, *extra: str) -> list[str]:
    """CLI arguments, the same run as :func:`_cfg` (default model size)."""
    return [
        str(dataset),
        "--out",
        str(out),
        "--epochs",
        str(EPOCHS),
        "--batch-size",
        str(BATCH),
        "--seed",
        str(SEED),
        "--lr",
        str(LR),
        "--precision",
        "fp32",
        "--threads",
        "2",  # the node's threads: 1 per rank
        *extra,
    ]


def _cfg(dataset, out, **kw) -> TrainConfig:
    base = dict(
        dataset=str(dataset),
        out=str(out),
        epochs=EPOCHS,
        batch_size=BATCH,
        seed=SEED,
        lr=LR,
        precision="fp32",
        threads=1,
        progress=False,
    )
    return TrainConfig(**(base | kw))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _torchrun(dataset, out, *extra: str, dump=None) -> subprocess.Popen:
    """Start 2 ranks (torchrun starts each worker in a session of its own)."""
    env = {
        **os.environ,
        "MASTER_ADDR": "127.0.0.1",
        "GLOO_SOCKET_IFNAME": "lo",
        "PROPANOM_DIST_TIMEOUT_S": "60",
    }
    argv = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-addr",
        "127.0.0.1",
        "--master-port",
        str(_free_port()),
        # with dump: the tool, each rank also writing its final weights there
        *(
            ["-m", "propanom_classify.training.train"]
            if dump is None
            else [str(RANK_DUMP), str(dump)]
        ),
        *_args(dataset, out, *extra),
    ]
    return subprocess.Popen(
        argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM to torchrun (as a scheduler's preemption): it stops its workers. Within 30 s,
    else torchrun and the workers are killed."""
    workers = psutil.Process(proc.pid).children(recursive=True) if proc.poll() is None else []
    proc.send_signal(signal.SIGTERM)
    try:
        proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate(timeout=30)
    _, alive = psutil.wait_procs(workers, timeout=30)
    for w in alive:
        w.kill()


def _finish(proc: subprocess.Popen) -> tuple[str, str]:
    """(stdout, stderr) of a run that must exit 0 within the deadline."""
    try:
        out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        _stop(proc)
        pytest.fail(f"torchrun did not finish within {RUN_TIMEOUT_S:.0f} s")
    assert proc.returncode == 0, err[-4000:]
    return out, err


def _net(path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["net"]


@pytest.fixture(scope="module")
def one_rank(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("one") / "m.pt"
    return train.train(_cfg(dataset, out))


@pytest.fixture(scope="module")
def two_ranks(dataset, tmp_path_factory):
    """The uninterrupted 2-rank run (progress on): (result dir, model path, stdout, stderr)."""
    where = tmp_path_factory.mktemp("two")
    out = where / "run" / "m.pt"
    stdout, stderr = _finish(_torchrun(dataset, out, dump=where / "dump"))
    return where, out, stdout, stderr


def test_ranks_hold_identical_weights_and_only_rank0_writes(two_ranks):
    where, out, stdout, stderr = two_ranks
    dumps = [torch.load(where / "dump" / f"rank{r}.pt", weights_only=True) for r in (0, 1)]
    assert dumps[0]["net"].keys() == dumps[1]["net"].keys()
    for k, v in dumps[0]["net"].items():
        assert torch.equal(v, dumps[1]["net"][k]), k
    assert dumps[0]["history"] == dumps[1]["history"]  # also the seconds: rank 0's everywhere
    ckpt = torch.load(run_paths(out)[1], map_location="cpu", weights_only=True)
    for k, v in ckpt["net"].items():
        assert torch.equal(v, dumps[0]["net"][k]), k
    assert ckpt["world_size"] == 2 and ckpt["epoch"] == EPOCHS
    assert read_header(out)["training"]["world_size"] == 2
    assert sorted(p.name for p in out.parent.iterdir()) == sorted(
        p.name for p in run_paths(out)
    )  # no per-rank or temporary files
    assert stdout.count("best epoch") == 1  # the closing line, rank 0 only
    for e in range(1, EPOCHS + 1):
        assert stderr.count(f"epoch {e}: train") == 1, stderr[-2000:]


def test_two_ranks_match_one_rank(one_rank, two_ranks):
    _, out, _, _ = two_ranks
    two = json.loads(torch.load(run_paths(out)[1], weights_only=True)["history"])
    assert len(two) == len(one_rank.history) == EPOCHS
    for a, b in zip(one_rank.history, two, strict=True):
        assert b["train_loss"] == pytest.approx(a["train_loss"], rel=LOSS_RTOL)
        assert b["val_loss"] == pytest.approx(a["val_loss"], rel=LOSS_RTOL)
        assert b["val_macro_f1"] == pytest.approx(a["val_macro_f1"], abs=F1_ATOL)
    w1, w2 = _net(one_rank.checkpoint_path), _net(run_paths(out)[1])
    for k in ("mean", "std"):  # the normalization is the same computation on every rank
        assert torch.equal(w1[k], w2[k])
    for k, v in w1.items():
        torch.testing.assert_close(w2[k], v, rtol=0.0, atol=WEIGHT_ATOL, msg=k)


def test_resume_after_sigterm_reproduces_uninterrupted_run(dataset, two_ranks, tmp_path):
    _, straight, _, _ = two_ranks
    out = tmp_path / "run" / "m.pt"
    ckpt = run_paths(out)[1]
    proc = _torchrun(dataset, out, "--no-progress")
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while not ckpt.is_file():  # stop it as soon as rank 0 has checkpointed epoch 1
        if proc.poll() is not None or time.monotonic() > deadline:
            _stop(proc)
            pytest.fail(
                f"no checkpoint before the run ended or the deadline (rc {proc.returncode})"
            )
        time.sleep(0.01)
    _stop(proc)
    stopped_at = int(torch.load(ckpt, weights_only=True)["epoch"])
    print(f"stopped with the checkpoint of epoch {stopped_at} of {EPOCHS}")
    assert stopped_at < EPOCHS, "the run finished before the stop: nothing was interrupted"
    (tmp_path / "copy").mkdir()
    for p in run_paths(out)[1:]:  # the interrupted state, for the 1-rank resume below
        (tmp_path / "copy" / p.name).write_bytes(p.read_bytes())

    _finish(_torchrun(dataset, out, "--no-progress", "--resume"))
    a = json.loads(torch.load(run_paths(straight)[1], weights_only=True)["history"])
    b = json.loads(torch.load(ckpt, weights_only=True)["history"])
    assert [r["epoch"] for r in b] == list(range(1, EPOCHS + 1))
    for ra, rb in zip(a, b, strict=True):  # same world size: bit-identical
        assert (ra["train_loss"], ra["val_loss"]) == (rb["train_loss"], rb["val_loss"])
    wa, wb = _net(run_paths(straight)[1]), _net(ckpt)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    best_a, best_b = (torch.load(m, weights_only=True)["state_dict"] for m in (straight, out))
    assert all(torch.equal(best_a[k], best_b[k]) for k in best_a)  # the best-model files

    # Another world size resumes the same optimization (to float rounding): 1 process here.
    one = train.train(_cfg(dataset, tmp_path / "copy" / "m.pt", resume=True))
    for ra, rc in zip(a, one.history, strict=True):
        assert rc["train_loss"] == pytest.approx(ra["train_loss"], rel=LOSS_RTOL)
        assert rc["val_loss"] == pytest.approx(ra["val_loss"], rel=LOSS_RTOL)
    wc = _net(one.checkpoint_path)
    for k, v in wa.items():
        torch.testing.assert_close(wc[k], v, rtol=0.0, atol=WEIGHT_ATOL, msg=k)


def test_single_process_ranks_change_nothing():
    r = Ranks()
    idx = np.arange(7)
    assert not r.distributed and r.is_main and r.threads(None) is None and r.threads(3) == 3
    assert r.shard(idx) is idx and r.sum([1.5, 2]) == [1.5, 2.0] and r.device("cuda") == "cuda"
    parts = [Ranks(rank=k, world_size=3, local_world_size=3).shard(idx) for k in range(3)]
    assert [len(p) for p in parts] == [3, 2, 2]
    np.testing.assert_array_equal(np.concatenate(parts), idx)  # contiguous, in rank order
    assert Ranks(rank=1, world_size=2, local_world_size=2).threads(5) == 2
    assert Ranks(rank=1, world_size=4, local_world_size=4).threads(2) == 1
    cores = os.cpu_count() or 1
    assert Ranks(rank=1, world_size=2, local_world_size=2).threads(0) == max(1, cores // 2)
    assert Ranks(rank=1, world_size=2, local_world_size=2).threads(-1) == -1  # reported later
    assert Ranks(rank=1, world_size=2, local_rank=1, local_world_size=2).device("cuda") == "cuda:1"


def test_windows_sampler_two_ranks_match_one_rank(dataset, tmp_path):
    """--sampler windows under torchrun: each rank its slice of every batch of windows; the
    last batch holds one window, so rank 1 runs a zero-weight dummy."""
    extra = ("--sampler", "windows", "--windows-per-epoch", "51", "--batch-size", "25")
    one = train.train(
        _cfg(dataset, tmp_path / "one" / "m.pt", sampler="windows", windows_per_epoch=51,
             batch_size=25, class_weights="sqrt-inverse")
    )  # fmt: skip
    out = tmp_path / "two" / "m.pt"
    _finish(_torchrun(dataset, out, *extra, "--class-weights", "sqrt-inverse"))
    two = json.loads(torch.load(run_paths(out)[1], weights_only=True)["history"])
    assert len(two) == len(one.history) == EPOCHS
    for a, b in zip(one.history, two, strict=True):
        assert b["train_loss"] == pytest.approx(a["train_loss"], rel=LOSS_RTOL)
        assert b["val_loss"] == pytest.approx(a["val_loss"], rel=LOSS_RTOL)
    w1 = torch.load(run_paths(tmp_path / "one" / "m.pt")[1], weights_only=True)["net"]
    for k, v in _net(run_paths(out)[1]).items():
        torch.testing.assert_close(v, w1[k], atol=WEIGHT_ATOL, rtol=0)
    assert read_header(out)["training"]["config"]["sampler"] == "windows"
