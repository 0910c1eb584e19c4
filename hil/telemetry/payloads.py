"""How the loop's `CycleSnapshot` and `LifecycleEvent` become payload maps of the schema."""

from __future__ import annotations

from typing import Any

from hil.telemetry.snapshot import CycleSnapshot, LifecycleEvent


def state_fields(snap: CycleSnapshot, platform: str, seq: int, wall_time: float) -> dict[str, Any]:
    """The entries of a ``hil.state`` payload (without ``schema``/``version``).

    Parameters
    ----------
    snap
        The cycle.
    platform
        Platform id.
    seq
        Per-topic message counter.
    wall_time
        UNIX time when the loop handed the cycle over [s].
    """
    q = snap.q.tolist()
    qdot = snap.qdot.tolist()
    return {
        "platform": platform,
        "seq": seq,
        "wall_time": wall_time,
        "t": float(snap.t),
        "cycle": int(snap.cycle),
        "state": snap.state,
        "law": snap.law,
        "q": q,
        "qdot": qdot,
        "xc": snap.xc.tolist(),
        "xc_dot": snap.xc_dot.tolist(),
        "phi": q[0:2],
        "phi_dot": qdot[0:2],
        "gamma_des": float(snap.gamma_des),
        "qr_des": snap.qr_des.tolist(),
        "qm_star": snap.qm_star.tolist(),
        "y_ddot_ref": snap.y_ddot_ref.tolist(),
        "u": snap.u.tolist(),
        "faults": list(snap.faults),
    }


def lifecycle_fields(
    ev: LifecycleEvent, platform: str, seq: int, wall_time: float
) -> dict[str, Any]:
    """The entries of a ``hil.lifecycle`` payload (without ``schema``/``version``)."""
    return {
        "platform": platform,
        "seq": seq,
        "wall_time": wall_time,
        "t": float(ev.t),
        "state": ev.state,
        "previous": ev.previous,
        "faults": list(ev.faults),
        "reason": ev.reason,
    }
