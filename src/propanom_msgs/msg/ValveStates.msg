# Commanded and measured state of every valve at one sample, and the discrete valve events
# (commands and limit-switch changes, time-stamped at 1 ms) since the previous sample.
# docs/plant.md, "Valve telemetry", describes the instruments.

# Kinds of discrete events (event_kind values; the same names and values as
# propanom_sim.catalog.ValveEvent).
uint8 COMMAND_OPEN=0          # the controller commands the valve open
uint8 COMMAND_CLOSE=1         # the controller commands the valve closed
uint8 LOCKUP=2                # the lockup relief valve is commanded to lock up (forced closed)
uint8 UNLOCK=3                # the lockup relief valve's lockup is released
uint8 CLOSED_SWITCH_BREAK=4   # the closed limit switch opens: the poppet left its seat
uint8 CLOSED_SWITCH_MAKE=5    # the closed limit switch closes: the poppet is seated
uint8 OPEN_SWITCH_MAKE=6      # the open limit switch closes: the poppet is fully open
uint8 OPEN_SWITCH_BREAK=7     # the open limit switch opens: the poppet left full open

std_msgs/Header header     # stamp: time the sample was taken
string trial_id            # the run this sample belongs to
uint32 sample_index        # index of this sample on the run's uniform grid, 0-based
float64 elapsed            # s since the start of operations
string[] valve_names       # valve names, in order (propanom_sim.catalog.VALVES)
bool[] commanded_open      # true where the controller commands the valve open, one per valve
float64[] position         # measured poppet position, 0 closed .. 1 fully open, one per valve
bool lrv_lockup            # true while the lockup relief valve is commanded to lock up (forced closed)
bool[] open_switch         # open limit switch made (poppet at or above catalog.OPEN_SWITCH_POSITION) at this sample, one per valve; empty: the source has no limit-switch telemetry
bool[] closed_switch       # closed limit switch made (poppet at or below catalog.CLOSED_SWITCH_POSITION) at this sample, one per valve; empty as open_switch
float64[] event_elapsed    # time of each discrete event since the previous sample (after elapsed of sample_index - 1, up to this sample's elapsed; sample 0: up to its elapsed), s since the start of operations, on 1 ms ticks, in time order
uint8[] event_valve        # valve of each event, an index into valve_names (the LRV for LOCKUP/UNLOCK)
uint8[] event_kind         # kind of each event, one of the constants above
