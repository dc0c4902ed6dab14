"""The mission: task manager, its runner, and the messages it records."""
