"""The protocol's shape as the DBC gives it: frame names, ids, senders and the codec's check."""

from __future__ import annotations

from pathlib import Path

from drivers.can import codec
from drivers.can.dbc import DBC_PATH, dbc_sha256, load_spec
from drivers.can.errors import ProtocolDefinitionError, UnknownFrameError
from drivers.can.frames import Node
from drivers.can.stats import LinkStats


class ProtocolLayout:
    """The DBC, loaded once and checked against the generated codec, and its frame layout.

    Parameters
    ----------
    dbc_path
        The DBC file; the package's ``pendulum_hil.dbc`` by default.
    stats
        Counters to update (decoded, rejected, clamped); a fresh :class:`LinkStats` by default.

    Raises
    ------
    ProtocolDefinitionError
        When the DBC and the binding to the model's vectors disagree, or :mod:`drivers.can.codec`
        was generated from another DBC.
    """

    def __init__(self, dbc_path: str | Path = DBC_PATH, stats: LinkStats | None = None) -> None:
        #: The DBC, loaded and checked (shared by every instance in the process).
        self.spec = load_spec(dbc_path)
        if dbc_sha256(dbc_path) != codec.DBC_SHA256:
            raise ProtocolDefinitionError(
                f"drivers/can/codec.py was generated from another DBC than {dbc_path}: "
                "run python -m drivers.can.codegen"
            )
        self.stats = stats if stats is not None else LinkStats()
        self._nu = sum(len(i) for i in self.spec.command_index.values())

    @property
    def nu(self) -> int:
        """Length of the command vector u."""
        return self._nu

    @property
    def command_frames(self) -> tuple[str, ...]:
        """Names of the command frames of one control period, in id order."""
        return tuple(s.name for s in self.spec.commands)

    @property
    def feedback_frames(self) -> tuple[str, ...]:
        """Names of the feedback frames of one sample, in id order."""
        return tuple(s.name for s in self.spec.feedback)

    @property
    def feedback_groups(self) -> dict[Node, tuple[str, ...]]:
        """Feedback frame names by sending node; each node numbers its samples itself."""
        return self.spec.feedback_groups

    def frame_id(self, name: str) -> int:
        """Arbitration id of the DBC frame ``name``."""
        return self.spec.frame(name).frame_id

    def frame_name(self, frame_id: int) -> str:
        """Name of the DBC frame with arbitration id ``frame_id``."""
        try:
            return self.spec.by_id[frame_id].name
        except KeyError:
            raise UnknownFrameError(f"0x{frame_id:03X}", "not in the DBC") from None

    def frame_label(self, frame_id: int) -> str:
        """How errors name the frame with id ``frame_id``: its DBC label, else ``0x...``."""
        spec = self.spec.by_id.get(frame_id)
        return spec.label if spec is not None else f"0x{frame_id:03X}"

    def heartbeat_id(self, node: Node) -> int:
        """Arbitration id of ``node``'s heartbeat (0x700 + node id)."""
        return self.spec.heartbeat_id(node)

    def transmit_ids(self, node: Node) -> frozenset[int]:
        """Ids that only ``node`` transmits: the own ids a bus endpoint drops on receive.

        Frames that several nodes may send (ESTOP) are left out; their payload names the sender.
        """
        return self.spec.transmit_ids(node)
