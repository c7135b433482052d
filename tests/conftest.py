"""Shared fixtures: a private ROS 2 context and domain per test, and a bounded spin helper.

Each ROS test gets its own rclpy Context and ROS domain id (from domain_coordinator, which
reserves the id with a lock port so parallel test processes never share one), a
SingleThreadedExecutor on that context, and ``spin_until``: a spin loop with a deadline that
fails the test with a readable message instead of hanging.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

import propanom_sim.ros.interfaces  # noqa: F401  (its Fast DDS profile, before any test inits ROS)

# Discovery stays on this host: tests never talk to another machine's participants.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

REPO = Path(__file__).resolve().parents[1]
SHIPPED_CARD = REPO / "models" / "propanom-monitor.json"


def clean_fastdds_shm() -> None:
    """Remove Fast DDS shared-memory files left by killed processes (``fastdds shm clean``).

    Measured here: with such zombie ports in /dev/shm, the processes of a graph lost the last
    100-150 messages between them for good; with them cleaned, none. Files of live
    participants are kept (Fast DDS's own check).
    """
    import shutil
    import subprocess
    import sys

    tool = shutil.which("fastdds") or os.path.join(os.path.dirname(sys.executable), "fastdds")
    if os.path.exists(tool):
        subprocess.run([tool, "shm", "clean"], capture_output=True, timeout=60, check=False)


@pytest.fixture(scope="session", autouse=True)
def _no_zombie_shared_memory() -> None:
    clean_fastdds_shm()


@pytest.fixture
def clean_shm() -> Callable[[], None]:
    """:func:`clean_fastdds_shm`, for a test that starts ROS processes."""
    return clean_fastdds_shm


@pytest.fixture
def ros_domain_id() -> Iterator[int]:
    """A ROS domain id no other test process on this machine is using."""
    import domain_coordinator

    with domain_coordinator.domain_id() as domain_id:
        yield domain_id


@pytest.fixture
def ros_context(ros_domain_id: int):
    """An initialised rclpy Context of this test's own, shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture
def executor(ros_context):
    """A SingleThreadedExecutor on this test's context; its nodes are destroyed afterwards."""
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        for node in list(ex.get_nodes()):
            ex.remove_node(node)
            node.destroy_node()
        ex.shutdown(timeout_sec=1.0)


SpinUntil = Callable[..., None]


@pytest.fixture
def spin_until(executor) -> SpinUntil:
    """``spin_until(predicate, timeout=5.0, what="...")``: spin until predicate() is true.

    Spins the test's executor in 50 ms slices; fails the test naming ``what`` (a string, or a
    callable giving one at the time of failure) when the deadline passes first.
    """

    def _spin_until(
        predicate: Callable[[], bool],
        timeout: float = 5.0,
        what: str | Callable[[], str] = "",
    ) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                text = what() if callable(what) else what
                pytest.fail(f"timed out after {timeout:.1f} s waiting for {text or predicate}")
            executor.spin_once(timeout_sec=0.05)

    return _spin_until


@pytest.fixture(scope="session")
def twin_detector_file(tmp_path_factory):
    """A detector fitted (in-sample cutoffs) on 12 nominal twin runs, saved to a file."""
    import numpy as np

    from propanom_detect import MDistanceDetector
    from propanom_sim import catalog, sample_settings, simulate

    nominal = np.stack([simulate(sample_settings(class_id=0, seed=s)).sensors for s in range(12)])
    path = tmp_path_factory.mktemp("twin-detector") / "detector.npz"
    MDistanceDetector(cutoff_folds=0).fit(nominal, catalog.CHANNELS).save(path)
    return path


@pytest.fixture(scope="session")
def small_model_file(tmp_path_factory):
    """An untrained one-layer LSTM model file (20-sample windows), normalized on a twin run."""
    import torch

    from propanom_classify.model import LSTMNet
    from propanom_classify.modelfile import build_header, save_model
    from propanom_classify.windows import WindowScheme
    from propanom_sim import catalog, sample_settings, simulate

    torch.manual_seed(1)
    net = LSTMNet(len(catalog.CHANNELS), (6,), catalog.N_CLASSES)
    sensors = simulate(sample_settings(class_id=0, seed=99)).sensors
    net.set_normalization(sensors.mean(axis=0), sensors.std(axis=0))
    path = tmp_path_factory.mktemp("small-model") / "model.pt"
    save_model(path, net, build_header(net, WindowScheme(length=20, stride=10)))
    return path


@pytest.fixture
def small_card(tmp_path, monkeypatch):
    """The shipped monitor card with a 12-run detector recipe, and a private detector cache
    (tests/test_pipeline_cli.py has its own, which also sets ROS_DOMAIN_ID)."""
    card = json.loads(SHIPPED_CARD.read_text())
    card["model"] = str(REPO / "models" / card["model"])
    if "band" in card:  # the band redline's file lies beside the shipped card
        card["band"]["file"] = str(REPO / "models" / card["band"]["file"])
    card["detector"]["nominal_seeds"] = list(range(900, 912))
    path = tmp_path / "card.json"
    path.write_text(json.dumps(card))
    monkeypatch.setenv("PROPANOM_CACHE", str(tmp_path / "cache"))
    return path
