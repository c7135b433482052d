"""The detector's studies: GP validation and its figures, the held-out false-alarm rate, the
detectability study (one implementation each)."""
