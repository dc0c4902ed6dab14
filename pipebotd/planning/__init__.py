"""PP-HR hybrid path planner (§IV) and its plan model."""
