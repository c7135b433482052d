# The operator state of one sample (propanom_classify.monitor): the one thing a control room
# acts on. The alarm is causal and latched for the run; a class is reported once the alarm is
# up and the classifier has named the same class on the monitor's debounce of consecutive
# samples (the latest such class is shown).

int16 NOMINAL=0                # state: no alarm
int16 UNKNOWN_ANOMALY=-1       # state: alarmed, but no trained class reported
int16 SENSOR_FAULT=-2          # state: a transducer fails its validation checks (sensor_channel)
int16 INSTRUMENT_FAULT=-3      # state: a valve's limit switch the pressures contradict, or the valve telemetry lost (instrument_valve, instrument_switch)

std_msgs/Header header         # stamp: the stamp of the sensor sample this state describes
string trial_id                # the run this sample belongs to
uint32 sample_index            # index of the described sample, 0-based
float64 elapsed                # s since the start of operations of the described sample
int16 state                    # NOMINAL, a reported anomaly class 1..24 (propanom_sim.catalog.CLASSES), UNKNOWN_ANOMALY, SENSOR_FAULT or INSTRUMENT_FAULT
string state_name              # catalog.CLASSES[state], "unknown anomaly", "sensor fault on CHANNEL" or "instrument fault: VALVE SWITCH limit switch"
string sensor_channel          # with SENSOR_FAULT: the faulty channel (catalog.CHANNELS); empty otherwise
string instrument_valve        # with INSTRUMENT_FAULT: the valve (catalog.VALVES), or "valve telemetry" when it was lost; empty otherwise
string instrument_switch       # with INSTRUMENT_FAULT on a valve: "open" or "closed"; empty otherwise
bool alarm                     # the latched alarm: true from the run's first alarmed sample on
float64 alarm_fraction         # causal alarm fraction (detector over its threshold, valve limit checks); 1 = alarm level
float64 first_alarm_elapsed    # elapsed of the run's first alarmed sample; NaN until the alarm is up
int16 first_reported_class     # the run's first reported class (1..24); 0 until a class is reported
float64 first_report_elapsed   # elapsed of the first reported class; NaN until a class is reported
float32 confidence             # the calibrated probability that the reported class is right (propanom_classify.confidence); NaN when no class is reported
string reason                  # why the alarm stands (propanom_classify.reasons): the part that raised it and what it saw, a sensor check's once one fails; empty before the alarm
