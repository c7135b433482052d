"""The classifier's and the monitor's studies: the study datasets, the product-mode study,
the operator, novel-fault and redline evaluations."""
