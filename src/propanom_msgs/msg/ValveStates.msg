# Commanded and measured state of every valve at one sample.

std_msgs/Header header     # stamp: time the sample was taken
string trial_id            # the run this sample belongs to
uint32 sample_index        # index of this sample on the run's uniform grid, 0-based
float64 elapsed            # s since the start of operations
string[] valve_names       # valve names, in order (propanom_sim.catalog.VALVES)
bool[] commanded_open      # true where the controller commands the valve open, one per valve
float64[] position         # measured poppet position, 0 closed .. 1 fully open, one per valve
bool lrv_lockup            # true while the lockup relief valve is commanded to lock up (forced closed)
