"""herkulex driver."""
