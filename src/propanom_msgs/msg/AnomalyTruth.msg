# What the simulator injected at this sample: the ground truth for training and scoring.
# Published by simulated runs only; a real test has no truth topic.

std_msgs/Header header     # stamp: time the sample was taken
string trial_id            # the run this sample belongs to
uint32 sample_index        # index of this sample on the run's uniform grid, 0-based
float64 elapsed            # s since the start of operations
uint8 class_id             # injected anomaly class at this sample, 0 = nominal (propanom_sim.catalog.CLASSES)
string class_name          # name of class_id, e.g. "SOV-TOW fail open"
