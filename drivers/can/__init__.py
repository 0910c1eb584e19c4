"""CAN: the DBC protocol (one source of truth), its codec, and python-can bus handling."""
