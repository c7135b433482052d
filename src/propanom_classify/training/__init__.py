"""Training the classifier: the loop, its checkpoints and resume, torchrun / DDP."""
