"""Non-blocking receive of decoded frames: a bus endpoint and the protocol, read without threads.

For a loop that reads its sockets itself (the daemon's lockstep loop) instead of leaving each
bus to a reader thread::

    reader = FrameReader(endpoint, protocol)
    sel.register(reader.fileno(), selectors.EVENT_READ)   # where the bus has one
    ...
    for frame in reader.poll(0.0):                         # every frame pending, decoded
        ...

It reads through `CanEndpoint.poll_frames` (on the bench bus: records decoded straight into
frames, no ``can.Message`` each). Own frames (the loopback of udp_multicast) are dropped by
the endpoint before any decoding;
frames that do not decode are counted (in the protocol's `LinkStats` and in
`FrameReader.rejected`) and skipped, never raised.
"""

from __future__ import annotations

from drivers.can.bus import CanEndpoint
from drivers.can.frames import Frame
from drivers.can.protocol import CanProtocol


class FrameReader:
    """Receives and decodes every frame pending on one endpoint, without blocking or threads.

    Parameters
    ----------
    endpoint
        The open bus endpoint (its own ids set, so that echoes are dropped before decoding).
        The reader does not own it: closing it stays with the caller.
    protocol
        Decodes the frames and counts each outcome in ``protocol.stats``.

    Attributes
    ----------
    rejected
        Frames received that did not decode (unknown id, malformed, out of range).
    last_error
        The one-line reason of the newest rejected frame, or None.
    """

    def __init__(self, endpoint: CanEndpoint, protocol: CanProtocol) -> None:
        self.endpoint = endpoint
        self.protocol = protocol
        self.rejected = 0
        self.last_error: str | None = None

    def fileno(self) -> int:
        """The endpoint's file descriptor (see `CanEndpoint.fileno`); raises `BusError`."""
        return self.endpoint.fileno()

    def poll(self, timeout: float = 0.0, max_frames: int = 10_000) -> list[Frame]:
        """Wait up to ``timeout`` [s] for a frame, then decode it and every frame waiting.

        Parameters
        ----------
        timeout
            Longest wait for the first frame [s]; 0 never blocks.
        max_frames
            Largest number of frames read in one call (bounds it under a flood).

        Returns
        -------
        list of Frame
            The decoded frames, oldest first; frames that did not decode are left out (and
            counted).

        Raises
        ------
        BusError
            When the bus is closed or fails (the caller reopens it).
        """
        frames, rejected = self.endpoint.poll_frames(self.protocol, timeout, max_frames)
        if rejected:
            self.rejected += len(rejected)
            self.last_error = str(rejected[-1])
        return frames
