"""Telemetry and bags: the codec, bag read/write/recover, channel maps, bag info."""
