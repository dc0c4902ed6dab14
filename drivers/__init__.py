"""Device drivers of pipebotd: codecs, transports, clients and emulators.

Drivers know nothing of missions. Each device package keeps the same file
names (``codec.py``, ``client.py``, ``emulator.py``) so a reader who knows one
knows all; where a protocol's numbers are many (HerkuleX, micro-servo) they sit in
``tables.py``, which the codec re-exports. Drivers depend on the standard library,
pyserial-asyncio, numpy and mavsdk only; they report what they see through a
:data:`drivers.common.sink.Publish` callable, which the daemon binds to its message bus.
"""
