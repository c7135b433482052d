"""Filled-in instances of every propanom_msgs type, and a field-by-field comparison.

Shared by the interface tests so each message is checked with non-default values in every
field (arrays, nested messages, NaN-free floats that survive a round trip exactly).
"""

from __future__ import annotations

import math

import numpy as np

from propanom_sim import catalog


def sample_messages() -> dict[str, object]:
    """One rclpy message per propanom_msgs type, keyed by type name, every field set."""
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Header

    from propanom_msgs.msg import (
        AnomalyTruth,
        ClassProbabilities,
        DetectionFractions,
        MonitorInputs,
        NodeReady,
        OperatorState,
        SensorFrame,
        Setting,
        TrialInfo,
        ValveStates,
    )

    stamp = Time(sec=1_700_000_123, nanosec=456_789)
    header = Header(stamp=stamp, frame_id="ground_stage")
    common = {"header": header, "trial_id": "trial-000042", "sample_index": 1234, "elapsed": 566.9}
    probabilities = np.linspace(1.0, 2.0, catalog.N_CLASSES, dtype=np.float32)
    probabilities /= probabilities.sum()
    return {
        "Setting": Setting(key="anomaly.leak_fraction", value=0.0125, text="0.0125"),
        "SensorFrame": SensorFrame(
            **common,
            channel_names=list(catalog.CHANNELS),
            values=[2.1e7, 290.5, 2.8e7, 301.25, 4.1e5, 95.0, 12.5],
        ),
        "ValveStates": ValveStates(
            **common,
            valve_names=list(catalog.VALVES),
            commanded_open=[True, False, True, True, False],
            position=[1.0, 0.0, 0.5, 0.75, 0.0],
            lrv_lockup=True,
            open_switch=[True, False, False, False, False],
            closed_switch=[False, True, False, False, True],
            event_elapsed=[566.442, 566.443, 566.897],
            event_valve=[2, 2, 3],
            event_kind=[ValveStates.COMMAND_OPEN, ValveStates.CLOSED_SWITCH_BREAK, 6],
        ),
        "AnomalyTruth": AnomalyTruth(**common, class_id=21, class_name=catalog.CLASSES[21]),
        "TrialInfo": TrialInfo(
            trial_id="trial-000042",
            start=stamp,
            sample_period=1250.0 / 2720,
            n_samples=2721,
            channel_names=list(catalog.CHANNELS),
            channel_units=list(catalog.CHANNEL_UNITS),
            valve_names=list(catalog.VALVES),
            class_id=3,
            class_name=catalog.CLASSES[3],
            anomaly_start=412.5,
            anomaly_end=480.0,
            seed=2**40 + 7,
            settings=[
                Setting(key="anomaly.log10_leak_fraction", value=-2.25, text="-2.25"),
                Setting(key="class", value=math.nan, text="SOV-TOW internal leakage"),
            ],
        ),
        "DetectionFractions": DetectionFractions(
            **common,
            overall=1.75,
            anomalous=True,
            window_sizes=[1, 20, 100],
            window_strides=[1, 1, 5],
            forward_backward=[0.5, 1.75, 1.25],
            channel_names=list(catalog.CHANNELS),
            per_channel=[0.1, 0.2, 0.3, 1.75, 0.5, 0.6, 0.7],
            alarm_fraction=1.5,
            alarm_threshold=57.9,
            band_fraction=0.75,
            band_channel_names=["tower_pressure", "lox_level"],
            band_per_channel=[0.75, 0.5],
            valve_check_names=list(catalog.VALVE_FEATURES[:2]),
            valve_check_fractions=[1.5, 0.25],
            valve_features=[0.21, -0.004],
            sensor_fault_channel="ullage_temperature",
            final=False,
        ),
        "NodeReady": NodeReady(
            node="propanom_monitor", ready=True, message="waiting for detection evidence"
        ),
        "MonitorInputs": MonitorInputs(
            **common,
            input_names=["tower_pressure", "sovtow_open_travel"],
            values=[4.0e7, 0.0125],
        ),
        "ClassProbabilities": ClassProbabilities(
            **common,
            class_names=list(catalog.CLASSES),
            probabilities=probabilities.tolist(),
            predicted_class=24,
            predicted_name=catalog.CLASSES[24],
            confidence=float(probabilities[24]),
            context_samples=100,
        ),
        "OperatorState": OperatorState(
            **common,
            state=OperatorState.UNKNOWN_ANOMALY,
            state_name="unknown anomaly",
            alarm=True,
            alarm_fraction=1.25,
            first_alarm_elapsed=512.5,
            first_reported_class=7,
            first_report_elapsed=520.25,
            confidence=0.625,
            reason="valve check: SOV-HB open travel 210 ms beyond its reference, 7.0x its limit",
        ),
    }


def assert_same_fields(ros_msg: object, other: object, path: str = "msg") -> None:
    """Assert that a rclpy message and a rosbags message (or two rclpy ones) hold equal values."""
    fields = ros_msg.get_fields_and_field_types()
    for name in fields:
        a = getattr(ros_msg, name)
        b = getattr(other, name)
        where = f"{path}.{name}"
        if hasattr(a, "get_fields_and_field_types"):
            assert_same_fields(a, b, where)
        elif isinstance(a, list | tuple) and a and hasattr(a[0], "get_fields_and_field_types"):
            assert len(a) == len(b), where
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                assert_same_fields(x, y, f"{where}[{i}]")
        elif isinstance(a, float) and math.isnan(a):
            assert math.isnan(b), where
        elif isinstance(a, list | tuple | np.ndarray) or isinstance(b, np.ndarray):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=where)
        else:
            assert a == b, f"{where}: {a!r} != {b!r}"
