"""The CAN codec: model vectors <-> (arbitration id, payload) frames, laid out by the DBC only.

Encoders (:mod:`drivers.can.encoder`) clamp physical values to the DBC's ranges and count it;
the decoder (:mod:`drivers.can.decoder`) rejects any frame that is not exactly as the DBC says,
with one :class:`~drivers.can.errors.FrameError` subclass per kind of problem. The layout
itself is read from the DBC by :mod:`drivers.can.dbc` (with cantools); every payload is packed
and unpacked by :mod:`drivers.can.codec`, generated from the same DBC by
``python -m drivers.can.codegen`` and equal to cantools bit for bit
(tests/drivers/test_can_codec_reference.py, tests/drivers/test_can_codec.py). python-can's
messages are made and read at the bus edge only (:mod:`drivers.can.message`).
"""

from __future__ import annotations

from drivers.can.decoder import CanDecoder
from drivers.can.encoder import CanEncoder


class CanProtocol(CanEncoder, CanDecoder):
    """Encoder and decoder of every frame of the protocol (the DBC loaded once).

    Parameters
    ----------
    dbc_path
        The DBC file; the package's ``pendulum_hil.dbc`` by default.
    stats
        Counters to update (decoded, rejected, clamped); a fresh :class:`LinkStats` by default;
        the encoder and the decoder share them.

    Raises
    ------
    ProtocolDefinitionError
        When the DBC and the binding to the model's vectors disagree, or :mod:`drivers.can.codec`
        was generated from another DBC.

    Notes
    -----
    Encoders clamp physical values to the DBC range, add the number of clamped values to
    ``stats.clamped`` and name them in :attr:`last_clamped`; values that are not finite, and
    counters outside 0..255, raise :class:`EncodeError` instead. :meth:`decode` rejects every
    frame that is not exactly as the DBC says, with a :class:`FrameError` subclass, and counts
    each outcome in ``stats``.
    """
