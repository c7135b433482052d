# One sample of the pressurization system's sensors.
# Every value is in SI units (REP 103): pressure in Pa, temperature in K, level in m.

std_msgs/Header header     # stamp: time the sample was taken; frame_id: the vehicle or test stand
string trial_id            # the run (simulated trial, recorded test or launch attempt) this sample belongs to
uint32 sample_index        # index of this sample on the run's uniform grid, 0-based
float64 elapsed            # s since the start of operations (sample_index * sample period for generated runs)
string[] channel_names     # names of the values, in order (propanom_sim.catalog.CHANNELS)
float64[] values           # one value per channel name, SI units; NaN marks a sensor with no valid reading
