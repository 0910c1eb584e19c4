"""CAN and MAVLink I/O and their wire codecs; knows nothing of control."""
