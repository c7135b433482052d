# The monitor's inputs at one sample as its detector node conditioned them: the sensors (a
# dropped transducer held at its last good value) and the valve features (another build's
# stroke stages and an LRV simmer set aside). What a monitor card's classifier node sees.

std_msgs/Header header        # stamp: the stamp of the sensor sample these inputs describe
string trial_id               # the run this sample belongs to
uint32 sample_index           # index of the described sample, 0-based
float64 elapsed               # s since the start of operations of the described sample
string[] input_names          # names of values, in order (propanom_classify.monitor.ALL_INPUTS)
float64[] values              # one value per input, SI units (Pa, K, m, s, Pa/s)
