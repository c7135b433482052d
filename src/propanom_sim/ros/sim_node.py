"""propanom-sim: the digital twin as a live telemetry source.

Simulates trials back to back and publishes each one on the project's telemetry topics at a
chosen real-time factor: TrialInfo (transient local) first, then per sample SensorFrame,
ValveStates (with the limit switches and events of ``ValveTelemetry.from_trial``) and
AnomalyTruth, and /clock. The per-sample messages are the same CDR bytes the generator writes
into bags (:mod:`propanom_sim.bag.telemetry`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from builtin_interfaces.msg import Time
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from propanom_sim import catalog
from propanom_sim.bag import telemetry
from propanom_sim.ros import flow, interfaces, rosnode
from propanom_sim.twin.instruments import ValveTelemetry


class SimNode(Node):
    """Publishes simulated trials; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__("propanom_sim", **kwargs)
        self.diagnostics = rosnode.Diagnostics(self, "simulator")  # first: it reports bad params
        p = rosnode
        self.anomaly_class = p.declare(
            self,
            "anomaly_class",
            0,
            p.int_param(
                "anomaly class id: 0 = nominal, 1..24 the catalog, 100.. out-of-catalog faults "
                "(catalog.NOVEL, for evaluation)",
                0,
                max(catalog.NOVEL_IDS),
            ),
            check=_class_error,  # inside the range, between the catalogs
        )
        self.seed = p.declare(
            self,
            "seed",
            0,
            p.int_param("Monte Carlo seed of the first trial; trial k uses seed + k", 0, 2**62),
        )
        self.trial_id = p.declare(
            self, "trial_id", "", p.str_param("id of the first trial; empty: sim-<class>-<seed>")
        )
        design_file = p.declare(
            self, "design_file", "", p.str_param("YAML file of the plant's build ('': the twin's)")
        )
        from propanom_sim.twin.design import PlantDesign

        #: The build of the plant the trials run on (None: the twin's design numbers).
        self.design = PlantDesign.load(design_file) if design_file else None
        self.trials = p.declare(
            self, "trials", 1, p.int_param("trials to run back to back", 1, 10**6)
        )
        self.real_time_factor = p.declare(
            self,
            "real_time_factor",
            1.0,
            p.float_param(
                "1 = wall clock, 10 = ten times faster, 0 = as fast as possible", 0.0, 1e5
            ),
        )
        self.frame_id = p.declare(self, "frame_id", "ground_stage", p.str_param("header frame id"))
        self.wait_for_subscribers = p.declare(
            self,
            "wait_for_subscribers",
            0,
            p.int_param(
                "start a trial only once this many sensor subscribers have matched", 0, 100
            ),
        )
        self.settle_s = p.declare(
            self,
            "settle_s",
            flow.DEFAULT_SETTLE_S,
            p.float_param(
                "then start only once no subscriber has matched for this long, s", 0.0, 3600.0
            ),
        )
        self.wait_for = p.declare(
            self,
            "wait_for",
            "",
            p.str_param(
                "start a trial only once these nodes (comma-separated) say they are ready on "
                "/propanom/ready; empty: the project's consumer nodes on the graph; none: no node",
                read_only=True,
            ),
        )
        self.ready_timeout_s = p.declare(
            self,
            "ready_timeout_s",
            flow.DEFAULT_READY_TIMEOUT_S,
            p.float_param("then start without the nodes not ready, saying who, s", 0.0, 86400.0),
        )
        self._waiting = flow.ReadyNodes(self.wait_for).listen(self)
        self.shutdown_when_done = p.declare(
            self,
            "shutdown_when_done",
            False,
            p.bool_param("shut the node down after the last trial"),
        )
        # rclpy's pattern: validate in the on-set callback, apply in the post-set one.
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        def pub(topic: interfaces.Topic, msg_class=None):
            cls = msg_class or topic.msg_class()
            return self.create_publisher(cls, topic.name, topic.qos.to_rclpy())

        self._pub_trial = pub(interfaces.TRIAL)
        self._pub_sensors = pub(interfaces.SENSORS)
        self._pub_valves = pub(interfaces.VALVES)
        self._pub_truth = pub(interfaces.TRUTH)
        self._pub_clock = pub(interfaces.CLOCK, Clock)
        self._gate: flow.StartGate | None = None  # made for each trial
        self._flow = flow.AckFlow([self._pub_sensors, self._pub_valves, self._pub_truth])

        self.trials_done = 0
        self.samples_published = 0
        self._run: telemetry.EncodedRun | None = None
        self._next = 0
        self._t0 = 0.0
        self._timer = self.create_timer(self._period(), self._tick)

    # -- parameters ---------------------------------------------------------------------
    def _period(self) -> float:
        """Timer period in s: one sample period over the real-time factor (0: every spin)."""
        rtf = self.real_time_factor
        # A 2 ms tick publishes each sample within 2 ms of its due time.
        return 0.0 if rtf == 0 else min(catalog.SAMPLE_PERIOD / rtf, 0.002)

    def _check_parameters(self, params: Sequence[Parameter]) -> SetParametersResult:
        """rclpy's on-set callback: refuse what the descriptors' ranges cannot say."""
        for param in params:
            if param.name == "trial_id" and any(c.isspace() for c in param.value):
                return SetParametersResult(
                    successful=False, reason="trial_id must not contain whitespace"
                )
            if param.name == "anomaly_class" and (reason := _class_error(param.value)):
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: Sequence[Parameter]) -> None:
        """rclpy's post-set callback: the values set go into use."""
        for param in params:
            setattr(self, param.name, param.value)
            if param.name == "real_time_factor" and self._run is not None:
                # Re-anchor the schedule so the change applies from the next sample on.
                self._t0 = time.monotonic() - self._elapsed_of(self._next) / max(param.value, 1e-12)
        if any(p.name == "real_time_factor" for p in params):
            self._timer.cancel()
            self._timer = self.create_timer(self._period(), self._tick)

    # -- trials ---------------------------------------------------------------------------
    def _start_trial(self) -> None:
        from propanom_sim import sample_settings, simulate

        k = self.trials_done
        seed = self.seed + k
        base = self.trial_id or f"sim-{self.anomaly_class:02d}-{self.seed}"
        trial_id = base if self.trials == 1 else f"{base}-{k:04d}"
        try:
            settings = sample_settings(class_id=self.anomaly_class, seed=seed, design=self.design)
            trial = simulate(settings)
        except ValueError as exc:
            self.diagnostics.update(rosnode.ERROR, f"cannot simulate trial {trial_id}: {exc}")
            self.trials_done += 1
            return
        start_ns = self.get_clock().now().nanoseconds
        self._run = telemetry.encode_run(
            trial,
            trial_id,
            seed=seed,
            settings=settings.to_dict(),
            start_ns=start_ns,
            frame_id=self.frame_id,
            instruments=ValveTelemetry.from_trial(trial),
        )
        self._next = 0
        self._t0 = time.monotonic()
        self._pub_trial.publish(self._run.trial_info)
        self.diagnostics.update(
            rosnode.OK,
            f"running trial {trial_id}",
            trial_id=trial_id,
            anomaly_class=catalog.class_name(self.anomaly_class),
            seed=seed,
        )

    def expect_subscribers(self, n: int) -> None:
        """Wait for ``n`` more sensor subscribers before the next trial starts."""
        self.wait_for_subscribers += int(n)

    def _graph_ready(self) -> bool:
        """The start gate of the next trial (:class:`flow.StartGate`), reported while closed."""
        if self._gate is None:
            publishers = [self._pub_trial, self._pub_sensors, self._pub_valves, self._pub_truth]
            self._gate = flow.StartGate(
                publishers,
                self._pub_sensors,
                min_subscribers=self.wait_for_subscribers,
                settle_s=self.settle_s if self.trials_done == 0 else 0.0,
                waiting=self._waiting,
                ready_timeout_s=self.ready_timeout_s,
            )
        if self._gate.ready():
            if self._gate.gave_up:
                self.diagnostics.update(
                    rosnode.WARN,
                    f"starting without {', '.join(self._gate.gave_up)}: not ready after "
                    f"{self.ready_timeout_s:g} s",
                )
            self._gate = None
            return True
        if self.diagnostics.level != rosnode.ERROR:  # a trial that failed stays shown
            self.diagnostics.update(rosnode.OK, self._gate.status())
        return False

    def _elapsed_of(self, index: int) -> float:
        assert self._run is not None
        return float(self._run.timestamps[index] - self._run.start_ns) / telemetry.NS_PER_S

    @property
    def done(self) -> bool:
        return self.trials_done >= self.trials and self._run is None

    def _tick(self) -> None:
        if self._run is None:
            if self.trials_done >= self.trials:
                return
            if not self._graph_ready():
                return
            self._start_trial()
            if self._run is None:
                return
        run = self._run
        if self.real_time_factor == 0:
            if not self._flow.may_publish():
                return  # the readers have not acknowledged the last window yet
            due = self._next + 1
        else:
            self._flow.report_stall(self.diagnostics)
            ahead = (time.monotonic() - self._t0) * self.real_time_factor
            due = self._next
            while due < run.n_samples and self._elapsed_of(due) <= ahead:
                due += 1
        for i in range(self._next, min(due, run.n_samples)):
            sensors, valves, truth = run.sample(i)
            self._pub_sensors.publish(sensors)
            if valves:  # b"": this sample's valve telemetry was lost (an instrument fault)
                self._pub_valves.publish(valves)
            self._pub_truth.publish(truth)
            stamp = int(run.timestamps[i])
            sec, nanosec = divmod(stamp, telemetry.NS_PER_S)
            self._pub_clock.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))
            self.samples_published += 1
            self._flow.published()
        self._next = min(due, run.n_samples)
        self.diagnostics.set_values(sample=self._next, samples_published=self.samples_published)
        if self._next >= run.n_samples:
            self._run = None
            self.trials_done += 1
            if self.trials_done >= self.trials:
                self.diagnostics.update(rosnode.OK, f"finished {self.trials_done} trial(s)")
                if self.shutdown_when_done:
                    rosnode.wait_for_delivery(self)  # subscribers get the whole run first
                    self.context.try_shutdown()


def _class_error(class_id: int) -> str | None:
    """Why ``class_id`` is no class the twin simulates, or None."""
    if 0 <= class_id < catalog.N_CLASSES or catalog.is_novel(class_id):
        return None
    return (
        f"anomaly_class {class_id} is neither a catalog class (0..24) nor an out-of-catalog "
        "fault (catalog.NOVEL_IDS)"
    )


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: ``propanom-sim --ros-args -p anomaly_class:=21 -p seed:=7``."""
    return rosnode.spin(SimNode, args)
