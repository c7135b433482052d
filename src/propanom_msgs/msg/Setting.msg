# One named setting of a run, e.g. an anomaly setting of Table A.1 or a Monte Carlo dispersion.

string key                 # setting name, dotted for nested settings, e.g. "anomaly.leak_fraction"
float64 value              # setting value in SI units; NaN where the setting is not numeric
string text                # the value as text (exact repr for numbers, the value itself for strings)
