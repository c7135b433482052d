# LSTM class probabilities for one sample: which of the 25 classes the system is in.

std_msgs/Header header        # stamp: the stamp of the sensor sample these probabilities describe
string trial_id               # the run this sample belongs to
uint32 sample_index           # index of the described sample, 0-based
float64 elapsed               # s since the start of operations of the described sample
string[] class_names          # class names, index = class id (propanom_sim.catalog.CLASSES)
float32[] probabilities       # one probability per class, summing to 1
uint8 predicted_class         # argmax of probabilities
string predicted_name         # name of predicted_class
float32 confidence            # probability of predicted_class
uint32 context_samples        # how many samples of history the model saw (up to its window)
