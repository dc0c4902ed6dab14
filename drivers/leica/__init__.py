"""leica driver."""
