"""Training stages and the harness they share (``s2c train <stage>``)."""
