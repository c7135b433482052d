"""The dataset: the on-disk format (read by detect and classify) and bags to a dataset."""
