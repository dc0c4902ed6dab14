"""The task manager in parts (h11 style): phases, events, actions, state, machine, progress.

Import it as one: ``from pipebotd.mission import task_manager as tm``.
"""
