"""propanom_detect: the M-distance detector, streaming fractions, relabeling, GP validation.

Plain numpy/numba, no ROS: the detector node and the CLI tools are thin wrappers.
"""

from propanom_detect.alarm import (
    AlarmRule,
    AlarmTracker,
    calibrate,
    run_alarm_rate,
    sample_alarm_rate,
)
from propanom_detect.detector import DetectionResult, MDistanceDetector, WindowFractions
from propanom_detect.errors import (
    BadSampleError,
    ChannelMismatchError,
    DetectorFileError,
    DetectorInputError,
    HorizonError,
    NonFiniteError,
    NotFittedError,
    SampleGapError,
    SampleOrderError,
    ShapeError,
    StreamInputError,
)
from propanom_detect.relabel import (
    RelabelReport,
    detect_and_relabel,
    relabel,
    relabel_paired,
    relabel_report,
)
from propanom_detect.stream import DetectionStream, StreamClosedError, StreamFractions

__all__ = [
    "AlarmRule",
    "AlarmTracker",
    "BadSampleError",
    "ChannelMismatchError",
    "DetectionResult",
    "DetectionStream",
    "DetectorFileError",
    "DetectorInputError",
    "HorizonError",
    "MDistanceDetector",
    "NonFiniteError",
    "NotFittedError",
    "RelabelReport",
    "SampleGapError",
    "SampleOrderError",
    "ShapeError",
    "StreamClosedError",
    "StreamFractions",
    "StreamInputError",
    "WindowFractions",
    "calibrate",
    "detect_and_relabel",
    "relabel",
    "relabel_paired",
    "relabel_report",
    "run_alarm_rate",
    "sample_alarm_rate",
]
