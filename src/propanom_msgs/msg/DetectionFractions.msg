# Mahalanobis-distance detection fractions for one sample (paper Eqs. 2-4).
# A fraction is the M-distance over the nominal cutoff: above 1 is off-nominal.
# Provisional values use backward windows only and are published at once; the final value
# for a sample follows when its forward windows are complete (window size - 1 samples later).

std_msgs/Header header        # stamp: the stamp of the sensor sample these fractions describe
string trial_id               # the run this sample belongs to
uint32 sample_index           # index of the described sample, 0-based
float64 elapsed               # s since the start of operations of the described sample
float64 overall               # F_ovr: max over window sizes of forward_backward (NaN if unavailable)
bool anomalous                # overall > 1
uint32[] window_sizes         # window sizes T in samples, e.g. [1, 20, 100]
uint32[] window_strides       # stride of each window size in samples, e.g. [1, 1, 5]
float64[] forward_backward    # F_FB per window size (provisional: the backward window only)
string[] channel_names        # channels of per_channel, in order
float64[] per_channel         # per-channel overall fraction, for diagnosis (which sensor is off)
# The monitor's evidence: filled on the provisional messages of a detector node run by a
# monitor card (propanom_classify.live.LiveEvidence), what /propanom/state is made from;
# NaN or empty otherwise (finals, a detector_file alone). Each float64[] is followed by a
# float64: Fast CDR pads an empty float64[] to 8 bytes where rosbags does not, and the
# scalar's own alignment makes the two agree.
float64[] band_per_channel    # the band check's fraction per channel (band_channel_names), 1 = the edge of its widened band
float64 alarm_fraction        # causal alarm fraction without the band check: the larger of overall over alarm_threshold and the valve limit checks; 1 = alarm level
float64[] valve_check_fractions  # each valve check's fraction of its limit (valve_check_names), 1 = at the limit
float64 alarm_threshold       # the card's alarm threshold: overall and per_channel over it are at the alarm level at 1 (NaN: none)
float64[] valve_features      # the valve feature each check judged (s, Pa or Pa/s; 0 = nothing to judge)
float64 band_fraction         # the band check's fraction, its largest channel's (NaN: no band here)
string[] band_channel_names   # the band check's channels, in order
string[] valve_check_names    # the valve limit checks (propanom_sim.catalog.VALVE_FEATURES), in order
string sensor_fault_channel   # a channel failing its sensor checks at this sample (catalog.CHANNELS); empty if none
string instrument_valve       # a valve whose limit switch the pressures contradict here (catalog.VALVES), or "valve telemetry" where it was lost; empty if none
string instrument_switch      # with instrument_valve a valve: its lying switch, "open" or "closed" (catalog.SWITCHES)
bool switch_check_pending     # a switch disagrees with its valve's command or other switch and the pressures have not told yet (no class is newly reported)
bool final                    # false for provisional values, true once forward windows are complete
