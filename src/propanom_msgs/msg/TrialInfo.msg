# Description of one run, published once per run on a transient-local topic so that late
# subscribers (detector, classifier, recorder) learn the run's layout before its samples.

string trial_id                   # the run this describes; per-sample messages carry the same id
builtin_interfaces/Time start     # stamp of sample 0
float64 sample_period             # s between samples on the uniform grid
uint32 n_samples                  # number of samples in the run (2721 for the standard 0-1250 s grid)
string[] channel_names            # sensor channels, in the order of SensorFrame.values
string[] channel_units            # SI unit of each channel, same order (Pa, K, m)
string[] valve_names              # valves, in the order of ValveStates fields
uint8 class_id                    # injected anomaly class, 0 = nominal; 255 when unknown (real telemetry)
string class_name                 # name of class_id, or "unknown"
float64 anomaly_start             # s since start of operations where the injected anomaly begins; NaN if none
float64 anomaly_end               # s since start of operations where the injected anomaly ends; NaN if none
uint64 seed                       # Monte Carlo seed of a simulated run, 0 for real telemetry
Setting[] settings                # the run's anomaly settings and dispersions as key/value pairs
