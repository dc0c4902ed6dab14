"""autopilot driver."""
