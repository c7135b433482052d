"""What every propanom node shares: the spin entry point, /diagnostics, parameter descriptors.

Imports rclpy: only nodes and ROS tools import this module, never algorithm code.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from propanom_sim import interfaces

# DiagnosticStatus levels are ROS `byte`s (bytes of length 1 in rclpy); nodes use ints.
OK, WARN, ERROR, STALE = (
    int.from_bytes(b, "little")
    for b in (
        DiagnosticStatus.OK,
        DiagnosticStatus.WARN,
        DiagnosticStatus.ERROR,
        DiagnosticStatus.STALE,
    )
)
_LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


def spin(
    make_node: Callable[..., Node],
    args: Sequence[str] | None = None,
    *,
    until: Callable[[Node], bool] | None = None,
) -> int:
    """Init rclpy, spin one node until shutdown (or ``until(node)``), and shut down.

    The body of every node's ``main``: Ctrl-C, SIGTERM and an external shutdown end the spin
    quietly; the node is destroyed and rclpy shut down in every case.
    """
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        if until is None:
            executor.spin()
        else:
            while rclpy.ok() and not until(node):
                executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:  # RCLError: a shutdown (SIGTERM) raced the executor's wait set
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            counts = getattr(node, "exit_counts", None)
            if callable(counts):  # what went in and out, for whoever reads the log
                if rclpy.ok():
                    node.get_logger().info(f"exiting: {counts()}")
                else:  # shut down by a signal: /rosout is gone, stderr is not
                    print(f"[{node.get_name()}] exiting: {counts()}", file=sys.stderr)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def wait_for_delivery(node: Node, timeout_s: float = 10.0) -> bool:
    """Block until every reliable publisher of ``node`` has its messages acknowledged.

    A source that exits right after its last sample would otherwise take the messages still
    in its writer history with it: subscribers in other processes miss the end of the run.
    Returns False when a publisher was not acknowledged within ``timeout_s`` each.
    """
    from rclpy.duration import Duration
    from rclpy.qos import ReliabilityPolicy

    acked = True
    for pub in node.publishers:
        if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
            acked &= pub.wait_for_all_acked(Duration(seconds=timeout_s))
    return acked


def int_param(description: str, lo: int, hi: int, read_only: bool = False) -> ParameterDescriptor:
    """A descriptor for an integer parameter in [lo, hi]."""
    return ParameterDescriptor(
        type=ParameterType.PARAMETER_INTEGER,
        description=description,
        read_only=read_only,
        integer_range=[IntegerRange(from_value=lo, to_value=hi, step=1)],
    )


def float_param(
    description: str, lo: float, hi: float, read_only: bool = False
) -> ParameterDescriptor:
    """A descriptor for a floating-point parameter in [lo, hi]."""
    return ParameterDescriptor(
        type=ParameterType.PARAMETER_DOUBLE,
        description=description,
        read_only=read_only,
        floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi, step=0.0)],
    )


def str_param(description: str, read_only: bool = False) -> ParameterDescriptor:
    """A descriptor for a string parameter."""
    return ParameterDescriptor(
        type=ParameterType.PARAMETER_STRING, description=description, read_only=read_only
    )


def bool_param(description: str, read_only: bool = False) -> ParameterDescriptor:
    """A descriptor for a boolean parameter."""
    return ParameterDescriptor(
        type=ParameterType.PARAMETER_BOOL, description=description, read_only=read_only
    )


def declare(node: Node, name: str, default: Any, descriptor: ParameterDescriptor) -> Any:
    """Declare a parameter; an invalid override is refused, reported, and the default kept.

    rclpy raises when a ``-p name:=value`` override breaks the descriptor's range; a node
    must keep running and say why, so the default is used and the reason logged.
    """
    from rclpy.exceptions import InvalidParameterValueException

    try:
        return node.declare_parameter(name, default, descriptor).value
    except InvalidParameterValueException as exc:
        node.get_logger().error(f"parameter {name}: {exc}; using the default {default!r}")
        node._propanom_param_errors = [*getattr(node, "_propanom_param_errors", []), str(exc)]
        overrides = node._parameter_overrides
        overrides.pop(name, None)
        return node.declare_parameter(name, default, descriptor).value


class Diagnostics:
    """One DiagnosticStatus for a node on /diagnostics, published at 1 Hz and on changes.

    ``update(level, message, **values)`` sets the status; a level change is published at once
    so an ERROR is never hidden behind the 1 s period.
    """

    def __init__(self, node: Node, name: str, hardware_id: str = "propanom", period: float = 1.0):
        self._node = node
        self._pub = node.create_publisher(
            DiagnosticArray, interfaces.DIAGNOSTICS.name, interfaces.DIAGNOSTICS.qos.to_rclpy()
        )
        self._status = DiagnosticStatus(
            name=f"{node.get_name()}: {name}", message="starting", hardware_id=hardware_id
        )
        self._level = OK
        self._values: dict[str, str] = {}
        self._timer = node.create_timer(period, self.publish)
        for error in getattr(node, "_propanom_param_errors", []):
            self.update(ERROR, f"invalid parameter: {error}")

    @property
    def level(self) -> int:
        return self._level

    @property
    def message(self) -> str:
        return self._status.message

    def update(self, level: int, message: str, **values: Any) -> None:
        changed = level != self._level or message != self._status.message
        self._level = level
        self._status.level = bytes([level])
        self._status.message = message
        self._values.update({k: str(v) for k, v in values.items()})
        if changed:
            log = self._node.get_logger()
            text = f"{_LEVEL_NAMES.get(level, level)}: {message}"
            # rclpy ties a severity to each call site: one call per level.
            if level >= ERROR:
                log.error(text)
            elif level == WARN:
                log.warning(text)
            else:
                log.info(text)
            self.publish()

    def set_values(self, **values: Any) -> None:
        self._values.update({k: str(v) for k, v in values.items()})

    def publish(self) -> None:
        self._status.values = [KeyValue(key=k, value=v) for k, v in self._values.items()]
        msg = DiagnosticArray(status=[self._status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(msg)


class InputMonitor:
    """Health of a node's sensor input, reported through its :class:`Diagnostics`.

    ``frame()`` on every input message, ``error(text)`` on a bad one. A timer calls
    ``check()`` once a second: no frame for ``stall_periods`` sample periods inside a run
    raises a WARN ("input stalled"); an ERROR is held until ``hold_s`` seconds pass with no
    new bad input, then the status returns to OK with the last fault kept in ``last_error``.
    """

    def __init__(
        self, node: Node, diagnostics: Diagnostics, stall_periods: int, hold_s: float = 2.0
    ):
        self.diagnostics = diagnostics
        self.stall_periods = stall_periods
        self.hold_s = hold_s
        self.period = 1.0  # s between samples; set from TrialInfo
        self.active = False  # inside a run
        self.errors = 0
        self._last_frame = time.monotonic()
        self._last_error = 0.0
        node.create_timer(1.0, self.check)

    def frame(self) -> None:
        self._last_frame = time.monotonic()

    def error(self, text: str) -> None:
        self.errors += 1
        self._last_error = time.monotonic()
        self.diagnostics.update(ERROR, text, errors=self.errors, last_error=text)

    def check(self) -> None:
        now = time.monotonic()
        level = self.diagnostics.level
        if level == ERROR:
            if now - self._last_error > self.hold_s:
                self.diagnostics.update(OK, "running; see last_error for the last fault")
            return
        silent = now - self._last_frame
        if self.active and silent > self.stall_periods * self.period:
            self.diagnostics.update(WARN, f"input stalled: no sensor frame for {silent:.1f} s")
        elif level == WARN and silent <= self.period:
            self.diagnostics.update(OK, "input resumed")
