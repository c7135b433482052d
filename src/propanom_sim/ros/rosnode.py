"""What every propanom node shares: the spin entry point, /diagnostics, parameter descriptors.

Imports rclpy: only nodes and ROS tools import this module, never algorithm code.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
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

from propanom_sim.ros import interfaces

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
    return all_acked(reliable(node.publishers), timeout_s)


def reliable(publishers: Sequence[Any]) -> list[Any]:
    """The reliable ones of ``publishers`` (only they are ever acknowledged)."""
    from rclpy.qos import ReliabilityPolicy

    return [p for p in publishers if p.qos_profile.reliability == ReliabilityPolicy.RELIABLE]


def all_acked(publishers: Sequence[Any], timeout_s: float = 0.0) -> bool:
    """Whether every one of ``publishers`` has its messages acknowledged, waiting up to
    ``timeout_s`` each (0: a poll)."""
    from rclpy.duration import Duration

    return all([p.wait_for_all_acked(Duration(seconds=timeout_s)) for p in publishers])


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


def declare(
    node: Node,
    name: str,
    default: Any,
    descriptor: ParameterDescriptor,
    check: Callable[[Any], str | None] | None = None,
) -> Any:
    """Declare a parameter; an invalid override is refused, reported, and the default kept.

    rclpy raises when a ``-p name:=value`` override breaks the descriptor's range; ``check``
    (value -> the reason it is wrong, or None; writable parameters) refuses what a range
    cannot say. A node must keep running and say why, so the default is declared instead
    (``ignore_override``) and the reason logged and, when the node has made its
    :class:`Diagnostics` (``node.diagnostics``) before declaring, put on /diagnostics (ERROR).
    """
    from rclpy.exceptions import InvalidParameterValueException

    try:
        value = node.declare_parameter(name, default, descriptor).value
    except InvalidParameterValueException as exc:
        reason = str(exc)
    else:
        reason = check(value) if check is not None else None
        if reason is None:
            return value
        node.undeclare_parameter(name)
    node.get_logger().error(f"parameter {name}: {reason}; using the default {default!r}")
    diagnostics = getattr(node, "diagnostics", None)
    if isinstance(diagnostics, Diagnostics):
        diagnostics.update(ERROR, f"invalid parameter: {reason}")
    return node.declare_parameter(name, default, descriptor, ignore_override=True).value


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
    """Health of a node's input, reported through its :class:`Diagnostics`.

    Two kinds of trouble, kept apart:

    - ``fault(text)``: the node cannot do its job (no detector, no model). ERROR, held, saying
      why, until ``ready(message)`` says it can;
    - ``bad_input(text)``: one message could not be used. It is counted (``errors``) and kept
      (``last_error``), the status is WARN until ``hold_s`` seconds pass with no new bad
      input, then OK again; the node goes on.

    ``frame()`` on every input message. A timer calls ``check()`` once a second: no frame for
    ``stall_periods`` sample periods inside a run raises a WARN ("input stalled").
    """

    def __init__(
        self, node: Node, diagnostics: Diagnostics, stall_periods: int, hold_s: float = 2.0
    ):
        self.diagnostics = diagnostics
        self.stall_periods = stall_periods
        self.hold_s = hold_s
        self.period = 1.0  # s between samples; set from TrialInfo
        self.input_name = "sensor frame"  # what the node's input is called when it stalls
        self.active = False  # inside a run
        self.errors = 0
        self.fault_text: str | None = None
        self._last_frame = time.monotonic()
        self._last_error = 0.0
        self._input_warning = False
        node.create_timer(1.0, self.check)

    def frame(self) -> None:
        self._last_frame = time.monotonic()

    def fault(self, text: str, **values: Any) -> None:
        """The node cannot work: ERROR with ``text`` until :meth:`ready`."""
        self.fault_text = text
        self.diagnostics.update(ERROR, text, **values)

    def ready(self, message: str, **values: Any) -> None:
        """The node can work (again): OK with ``message``."""
        self.fault_text = None
        self._input_warning = False
        self.diagnostics.update(OK, message, **values)

    def bad_input(self, text: str) -> None:
        """One message could not be used: count it, keep it, WARN for a while."""
        self.errors += 1
        self._last_error = time.monotonic()
        if self.fault_text is not None:  # the status stays the fault, which says more
            self.diagnostics.set_values(errors=self.errors, last_error=text)
            return
        self._input_warning = True
        self.diagnostics.update(WARN, text, errors=self.errors, last_error=text)

    def check(self) -> None:
        if self.fault_text is not None:
            return
        now = time.monotonic()
        silent = now - self._last_frame
        stalled = self.active and silent > self.stall_periods * self.period
        if self._input_warning:
            if now - self._last_error <= self.hold_s:
                return
            self._input_warning = False
            if not stalled:
                self.diagnostics.update(OK, "running; see last_error for the last bad input")
                return
        if stalled:
            text = f"input stalled: no {self.input_name} for {silent:.1f} s"
            self.diagnostics.update(WARN, text)
        elif self.diagnostics.level == WARN and silent <= self.period:
            self.diagnostics.update(OK, "input resumed")


#: The longest run a TrialInfo may announce (interfaces owns the fact).
MAX_RUN_SAMPLES = interfaces.MAX_RUN_SAMPLES
#: The longest trial id a message may carry; a longer one is not a name but garbage.
MAX_TRIAL_ID = 256
#: What loading a node's file (detector, model, card) raises when the file will not do.
LOAD_ERRORS = (OSError, ValueError, RuntimeError, KeyError, TypeError)


def describe(msg: Any) -> str:
    """``trial ID sample I`` of a per-sample message (``trial ID`` without a sample index)."""
    trial_id = str(getattr(msg, "trial_id", ""))
    if len(trial_id) > 40:
        trial_id = f"{trial_id[:32]}...({len(trial_id)} characters)"
    text = f"trial {trial_id or repr('')}"
    if hasattr(msg, "sample_index"):
        text += f" sample {msg.sample_index}"
    return text


def report(msg: Any, text: str) -> str:
    """``text`` about ``msg``, prefixed with :func:`describe` (and said only once)."""
    where = describe(msg)
    sample = f"sample {getattr(msg, 'sample_index', '')}: "
    if text.startswith(sample):
        text = text[len(sample) :]
    return f"{where}: {text}"


def check_identity(msg: Any) -> None:
    """ValueError unless a per-sample message names its run and has a valid stamp."""
    trial_id = msg.trial_id
    if not trial_id:
        raise ValueError("empty trial id; message ignored")
    if len(trial_id) > MAX_TRIAL_ID:
        raise ValueError(f"trial id longer than {MAX_TRIAL_ID} characters; message ignored")
    header = getattr(msg, "header", None)
    if header is not None and header.stamp.nanosec >= 1_000_000_000:
        raise ValueError(f"header stamp nanosec {header.stamp.nanosec} >= 1e9; message ignored")


def check_trial_info(info: Any) -> None:
    """ValueError unless a TrialInfo describes a run a node can size its state by."""
    if not info.trial_id or len(info.trial_id) > MAX_TRIAL_ID:
        raise ValueError(f"trial id must have 1..{MAX_TRIAL_ID} characters; TrialInfo ignored")
    if not 1 <= info.n_samples <= MAX_RUN_SAMPLES:
        raise ValueError(
            f"n_samples must be 1..{MAX_RUN_SAMPLES}, got {info.n_samples}; TrialInfo ignored"
        )
    if not (math.isfinite(info.sample_period) and info.sample_period >= 0):
        raise ValueError(
            f"sample_period must be finite and >= 0, got {info.sample_period}; TrialInfo ignored"
        )


def guarded(health: InputMonitor, callback: Callable[[Any], None], label: str = ""):
    """``callback`` for a subscription: a ValueError it raises is a bad input, not a crash.

    Every validation in the project raises ValueError (its own error types derive from it):
    the message is reported through ``health`` (count, ``last_error``, WARN), naming its trial
    and sample, and the node goes on with the next message.
    """

    def on_message(msg: Any) -> None:
        try:
            callback(msg)
        except ValueError as exc:
            health.bad_input(label + report(msg, str(exc)))

    return on_message


@dataclass(frozen=True)
class _FileParameter:
    """A file a :class:`SensorNode` loads: what it is, how it loads and goes into use."""

    what: str
    load: Callable[[str], Any]
    install: Callable[[Any], dict[str, Any]]
    ready: str


class SensorNode(Node):
    """Base of the nodes that consume the telemetry (detector, classifier, monitor).

    It owns the node's /diagnostics and input health, the ``stall_periods`` parameter, the
    TrialInfo bookkeeping (:attr:`expected`: run lengths by trial id) and the run under way
    (:attr:`trial_id`, :meth:`start_run`, :meth:`end_run`: a run's silence after its last
    sample is no stall). A node loads what it needs through :meth:`file_parameter`: until a
    load succeeds it stays in ERROR, saying why; setting the parameter at run time loads the
    new file (or refuses it, saying why). Its subscriptions go through :meth:`subscribe`: a
    callback raises ValueError for a message it cannot use, and the guard records and reports
    it (see :func:`guarded`). What went in and out (:meth:`exit_counts`) and the per-sample
    cost (:meth:`cost_values`) are said the same way by every node.
    """

    #: Runs whose TrialInfo is kept (the oldest is forgotten first).
    MAX_TRIALS = 64
    #: Whether a sensor frame's handling is its sample's cost (a node that pairs a frame
    #: with another message records the cost where the pair is processed).
    time_frames = True
    #: How /diagnostics names the per-sample cost: ``{cost_key}_{statistic}_{unit}`` for each
    #: statistic (``mean`` or ``pNN``), in ``ms`` (two decimals) or ``us`` (none).
    cost_key = "cost"
    cost_unit = "ms"
    cost_statistics: tuple[str, ...] = ("p50", "p99")
    #: What :attr:`published` counts: in the exit line, and its key on /diagnostics.
    published_name = "published"
    published_key = "published"

    def __init__(self, name: str, role: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.diagnostics = Diagnostics(self, role)  # first: it reports invalid parameters
        self.stall_periods = declare(
            self,
            "stall_periods",
            10,
            int_param("WARN after this many sample periods without a sensor frame", 1, 10**6),
        )
        self.health = InputMonitor(self, self.diagnostics, self.stall_periods)
        self.expected: dict[str, int] = {}
        self.trial_id: str | None = None  # the run under way
        self.frames_received = 0
        self.published = 0
        self._files: dict[str, _FileParameter] = {}
        self._pending: dict[str, Any] = {}  # loaded by the on-set check, installed after
        self._cost_s: list[float] = []
        #: Samples of the run under way the node processed, and whether one is open.
        self._run_done = 0
        self._run_open = False
        self._run_trial: str | None = None
        #: Samples of all runs so far the node did not process (said per run at its end).
        self.samples_missed_total = 0
        self._installed = False  # a file went into use
        self._subscribed = False  # its inputs are subscribed
        topic = interfaces.READY
        self._pub_ready = self.create_publisher(topic.msg_class(), topic.name, topic.qos.to_rclpy())
        # rclpy's pattern: the on-set callback validates (a file loads, or the set is
        # refused), the post-set callback applies what was set.
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    # -- what the node loads --------------------------------------------------------------
    @property
    def loaded(self) -> bool:
        """Whether the node can do its job (no fault)."""
        return self.health.fault_text is None

    def file_parameter(
        self,
        name: str,
        description: str,
        what: str,
        load: Callable[[str], Any],
        install: Callable[[Any], dict[str, Any]],
        default: str = "",
        ready: str = "waiting for sensor frames",
        optional: bool = False,
    ) -> None:
        """Declare the file parameter ``name`` and load it now and whenever it is set.

        ``load(path)`` reads the file into what the node needs, changing nothing in the node;
        it raises one of :data:`LOAD_ERRORS` when the file will not do. ``install(loaded)``
        puts it in use and returns the values to report. Until a load succeeds the node is in
        ERROR ("no <what> loaded: why"); a set at run time loads the file while rclpy checks
        the new value (a failed load refuses the set, with the reason, and what was loaded
        before stays in use) and installs it once the value is set. An ``optional`` file
        left unset at start-up is not loaded and no fault (another file parameter does the
        node's job).
        """
        path = declare(self, name, default, str_param(description))
        self._files[name] = _FileParameter(what, load, install, ready)
        if optional and not path:
            return
        try:
            loaded = self._load(name, path)
        except LOAD_ERRORS as exc:
            self.health.fault(f"no {what} loaded: {exc}")
        else:
            self._install(name, path, loaded)

    def require_file(self, what: str, names: Sequence[str]) -> None:
        """After optional file parameters ``names``: ERROR unless one of them loaded."""
        unset = not any(self.get_parameter(n).value for n in names)
        if unset and self.loaded:  # (a failed load is its own fault)
            either = " or ".join(names)
            self.health.fault(f"no {what} loaded: parameter {either} is not set")
        self.announce()

    def _load(self, name: str, path: str) -> Any:
        if not path:
            raise ValueError(f"parameter {name} is not set")
        return self._files[name].load(path)

    def _install(self, name: str, path: str, loaded: Any) -> None:
        file = self._files[name]
        self.health.ready(file.ready, **{name: path, **file.install(loaded)})
        self._installed = True
        self.announce()

    @property
    def ready(self) -> bool:
        """Whether the node can process a run's first sample: a file loaded, no fault, its
        inputs subscribed."""
        return self._installed and self._subscribed and self.loaded

    def announce(self) -> None:
        """Say on /propanom/ready whether the node is :attr:`ready` (latched: sources that
        start later learn it too)."""
        msg = self._pub_ready.msg_type()
        msg.node, msg.ready, msg.message = self.get_name(), self.ready, self.diagnostics.message
        self._pub_ready.publish(msg)

    def _check_parameters(self, params: Sequence[Any]) -> Any:
        """rclpy's on-set callback: a new file must load, or the set is refused."""
        from rcl_interfaces.msg import SetParametersResult

        self._pending.clear()
        for param in params:
            if param.name not in self._files:  # (a file parameter is declared before this)
                continue
            what = self._files[param.name].what
            try:
                self._pending[param.name] = self._load(param.name, param.value)
            except LOAD_ERRORS as exc:
                self._pending.clear()
                if self.loaded:  # what was loaded before stays in use
                    self.get_logger().error(f"{param.name}: {exc}; no new {what} loaded")
                else:
                    self.health.fault(f"no {what} loaded: {exc}")
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: Sequence[Any]) -> None:
        """rclpy's post-set callback: what was set goes into use."""
        for param in params:
            if param.name in self._pending:
                self._install(param.name, param.value, self._pending.pop(param.name))
            elif param.name == "stall_periods":
                self.health.stall_periods = param.value

    # -- inputs ---------------------------------------------------------------------------
    def subscribe(self, topic: interfaces.Topic, callback: Callable[[Any], None]) -> None:
        """Subscribe a per-sample topic; bad messages are recorded, never raised."""

        def checked(msg: Any) -> None:
            check_identity(msg)
            callback(msg)

        self.create_subscription(
            topic.msg_class(),
            topic.name,
            guarded(self.health, checked),
            topic.qos.subscription_profile(),  # keep-all: a reader behind loses nothing
        )

    def subscribe_inputs(
        self, *others: tuple[interfaces.Topic, Callable[[Any], None]], sensors: bool = True
    ) -> None:
        """Subscribe TrialInfo, the sensor frames (:meth:`on_frame`; ``sensors``), then
        ``others``.

        TrialInfo first: the executor takes ready subscriptions in this order, so a run's
        info that arrived with its first frame is handled before it.
        """
        topic = interfaces.TRIAL
        self.create_subscription(
            topic.msg_class(),
            topic.name,
            guarded(self.health, self._on_trial, "TrialInfo of "),
            topic.qos.subscription_profile(),
        )
        if sensors:
            self.subscribe(interfaces.SENSORS, self._on_sensors)
        for other, callback in others:
            self.subscribe(other, callback)
        self._subscribed = True
        self.announce()

    def _on_trial(self, info: Any) -> None:
        check_trial_info(info)
        self.expected.pop(info.trial_id, None)
        self.expected[info.trial_id] = int(info.n_samples)
        while len(self.expected) > self.MAX_TRIALS:
            del self.expected[next(iter(self.expected))]
        if info.sample_period > 0:
            self.health.period = float(info.sample_period)

    def _on_sensors(self, frame: Any) -> None:
        self.frames_received += 1
        self.health.frame()
        if not self.loaded:
            return
        if not self.time_frames:
            self.on_frame(frame)
            return
        start = time.perf_counter()
        self.on_frame(frame)
        self.record_cost(time.perf_counter() - start)

    # -- the run under way ----------------------------------------------------------------
    def start_run(self, trial_id: str, first: int = 0) -> None:
        """``trial_id`` is the run under way from its sample ``first``: its input is watched
        for stalls. A node that joins a run after its sample 0 says how many it missed (a
        WARN, counted in ``errors``): its outputs do not cover the whole run. The run before,
        if it never reached its last sample, is closed (:meth:`end_run`)."""
        self._close_run()
        self.trial_id = trial_id
        self._run_trial = trial_id
        self._run_done = 0
        self._run_open = True
        self.health.active = True
        if first > 0:
            self.health.bad_input(
                f"trial {trial_id}: joined the run at sample {first}; {first} sample(s) "
                "before it missed"
            )

    def end_run(self) -> None:
        """The run is over: silence is not a stall. How many of its samples (its TrialInfo's
        count) the node did not process is said: ``samples_missed`` on /diagnostics, and,
        where any, a WARN naming the trial (counted in ``errors``)."""
        self.health.active = False
        self._close_run()

    def _close_run(self) -> None:
        if not self._run_open:
            return
        self._run_open = False
        trial_id = self._run_trial
        n = self.expected.get(trial_id)
        if n is None:
            return
        missed = max(n - self._run_done, 0)
        self.samples_missed_total += missed
        self.diagnostics.set_values(
            samples_missed=missed, samples_missed_total=self.samples_missed_total
        )
        if missed:
            self.health.bad_input(
                f"trial {trial_id}: {missed} of {n} sample(s) not processed by this node"
            )

    def sample_done(self, trial_id: str, sample_index: int) -> bool:
        """Count sample ``sample_index`` of ``trial_id`` as one the node processed
        (what :meth:`end_run` counts), and say whether it is the run's last (by its
        TrialInfo)."""
        self._run_done += 1
        return int(sample_index) == self.expected.get(trial_id, -1) - 1

    def on_frame(self, frame: Any) -> None:
        """One sensor frame (the node is loaded); ValueError for a frame it cannot use."""
        raise NotImplementedError

    def bad_input(self, msg: Any, text: str) -> None:
        """Report a bad input the node handles itself (and goes on with this message)."""
        self.health.bad_input(report(msg, text))

    def bad_sample(self, key: tuple[str, int], text: str) -> None:
        """Report a sample, by (trial id, sample index), that gives no output (a half that
        was never paired, a gap)."""
        self.health.bad_input(f"trial {key[0]} sample {key[1]}: {text}")

    # -- costs ----------------------------------------------------------------------------
    def record_cost(self, seconds: float) -> None:
        """Per-sample cost; every 200 samples :meth:`cost_values` go on /diagnostics."""
        self._cost_s.append(seconds)
        if len(self._cost_s) >= 200:
            self.diagnostics.set_values(**self.cost_values(np.array(self._cost_s)))
            self._cost_s.clear()

    def cost_values(self, cost_s: np.ndarray) -> dict[str, Any]:
        """The diagnostic values of the last 200 per-sample costs (s), then the counts."""
        scale, digits = {"ms": (1e3, 2), "us": (1e6, 0)}[self.cost_unit]
        cost = cost_s * scale
        values: dict[str, Any] = {}
        for statistic in self.cost_statistics:
            value = cost.mean() if statistic == "mean" else np.percentile(cost, int(statistic[1:]))
            values[f"{self.cost_key}_{statistic}_{self.cost_unit}"] = f"{value:.{digits}f}"
        return {**values, "frames_received": self.frames_received, **self.count_values()}

    def count_values(self) -> dict[str, Any]:
        """What the node reports beside its cost (every 200 samples)."""
        return {self.published_key: self.published, "trial_id": self.trial_id}

    def exit_counts(self) -> str:
        """Frames received and messages published (logged when the node exits)."""
        received = f"{self.frames_received} sensor frames received"
        return f"{received}, {self.published} {self.published_name}"
