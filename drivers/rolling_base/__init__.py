"""rolling_base driver."""
