"""The ESTOP latch every node keeps: any STOP latches it, only a CLEAR from CONTROLLER ends it."""

from __future__ import annotations

from drivers.can.frames import EstopAction, EstopFrame, EstopReason, Node


class EstopLatch:
    """Applies the protocol's emergency-stop rule to the ESTOP frames a node receives.

    A frame with action STOP from any node latches the stop (the node outputs zero force or
    torque and reports state ESTOP); it stays latched until a frame with action CLEAR from
    CONTROLLER. A CLEAR from any other node is ignored and counted.

    Attributes
    ----------
    latched
        True while the stop holds.
    source, reason
        Who latched it, and why (the first STOP since the last clear).
    ignored_clears
        CLEAR frames from nodes other than CONTROLLER.
    """

    def __init__(self) -> None:
        self.latched = False
        self.source: Node | None = None
        self.reason: EstopReason | None = None
        self.ignored_clears = 0

    def feed(self, frame: EstopFrame) -> bool:
        """Apply one ESTOP frame; return whether the stop is latched afterwards."""
        if frame.action == EstopAction.STOP:
            if not self.latched:
                self.latched, self.source, self.reason = True, frame.source_node, frame.reason
        elif frame.source_node == Node.CONTROLLER:
            self.latched, self.source, self.reason = False, None, None
        else:
            self.ignored_clears += 1
        return self.latched
