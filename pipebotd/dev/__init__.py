"""pipebot-dev: bring-up tools that talk to one device at a time on its real port.

Each command opens one device's port with the project's own client
(``drivers.*.client``), after checking that no mission runs (the daemon's operator
socket) and taking an exclusive lock on the port; see :mod:`pipebotd.dev.cli`.
"""
