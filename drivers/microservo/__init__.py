"""microservo driver."""
