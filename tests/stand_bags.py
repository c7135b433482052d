"""Foreign telemetry for the replay tests: a bag of standard message types and its map."""

from __future__ import annotations

from propanom_sim.ros import interfaces

#: A channel map of :func:`write_stand_bag`'s topics onto three of the project's channels.
STAND_MAP = (
    "trial_id: hotfire-1\n"
    "channels:\n"
    "  tower_pressure: {topic: /stand/tower/pressure, field: fluid_pressure}\n"
    "  tower_temperature: {topic: /stand/tower/temperature, field: temperature,"
    " offset: 273.15}\n"
    "  bottle_pressure: {topic: /stand/bottle, field: data, scale: 1.0e6}\n"
)


def write_stand_bag(path, n: int = 50) -> None:
    """A test-stand bag of sensor_msgs FluidPressure, Temperature and std_msgs Float64
    (n samples at 0.5 s), written by rosbags' own mcap writer as another tool would."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = interfaces.typestore()
    FluidPressure = store.types["sensor_msgs/msg/FluidPressure"]
    Temperature = store.types["sensor_msgs/msg/Temperature"]
    Float64 = store.types["std_msgs/msg/Float64"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        p = w.add_connection(
            "/stand/tower/pressure", "sensor_msgs/msg/FluidPressure", typestore=store
        )
        t = w.add_connection(
            "/stand/tower/temperature", "sensor_msgs/msg/Temperature", typestore=store
        )
        b = w.add_connection("/stand/bottle", "std_msgs/msg/Float64", typestore=store)
        for i in range(n):
            ns = 10**18 + i * 500_000_000
            head = Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="")
            w.write(
                t,
                ns - 1,
                store.serialize_cdr(
                    Temperature(header=head, temperature=20.0 + i, variance=0.0), t.msgtype
                ),
            )
            w.write(b, ns - 1, store.serialize_cdr(Float64(data=28.0 + i / 100), b.msgtype))
            w.write(
                p,
                ns,
                store.serialize_cdr(
                    FluidPressure(header=head, fluid_pressure=3.5e7 + i, variance=0.0), p.msgtype
                ),
            )
