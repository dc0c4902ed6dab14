"""Shared pieces of the device drivers: the publish sink, the serial transport, errors."""
