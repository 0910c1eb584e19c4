"""Assembling frame sets by sequence counter: the plant's commands and the controller's feedback.

A control period's command is six frames, a sample of feedback nine; each set carries one
8-bit ``seq``. The assemblers below collect decoded frames into complete sets, tolerate
reordering within a small window of sequence numbers, and count what goes wrong
(duplicates, sets dropped incomplete, late frames, gaps, counter restarts) in a
:class:`~drivers.can.stats.LinkStats`.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from drivers.can.dbc import feedback_slot
from drivers.can.frames import CommandFrame, FeedbackFrame, Node
from drivers.can.plausibility import FeedbackPlausibility
from drivers.can.protocol import CanProtocol
from drivers.can.sequence import seq_delta
from drivers.can.stats import LinkStats

T = TypeVar("T")
FloatArray = NDArray[np.float64]


@dataclass(slots=True)
class SetProgress(Generic[T]):
    """What one frame did to its set (a read-only value; not ``frozen``, which costs more
    to build).

    Attributes
    ----------
    accepted
        False for a duplicate or a late frame (counted), True otherwise.
    complete
        The complete set (frame name -> item) when this frame completed it, else None.
    conflict
        The frame repeats a sequence number already received for its name with another
        payload: a second sender on the bus (counted in ``stats.conflicts``).
    """

    accepted: bool
    complete: dict[str, T] | None
    conflict: bool = False


# The outcomes without a set, shared (never modified): one feed per frame need not build one.
_ACCEPTED: SetProgress[Any] = SetProgress(True, None)
_REFUSED: SetProgress[Any] = SetProgress(False, None)
_CONFLICT: SetProgress[Any] = SetProgress(False, None, conflict=True)


class SeqSetTracker(Generic[T]):
    """Collects items named after the frames of one set until a ``seq`` has them all.

    Parameters
    ----------
    names
        The frame names that make a complete set.
    stats
        Counters to update.
    same
        Whether two items of one frame name and ``seq`` carry the same payload (``==`` by
        default); a repeat that differs is a conflict, not a duplicate.
    window
        How many incomplete sequence numbers are kept at once; a frame older than the newest
        complete set by up to this many is "late", one older still means the sender restarted
        its counter (a resync: the tracker forgets its history and starts again).

    Notes
    -----
    When a set completes, every incomplete set with an older ``seq`` is dropped (counted in
    ``stats.incomplete``), and the sequence numbers skipped since the previous complete set
    are added to ``stats.seq_gaps``. The counter wraps (255 -> 0 is one step).
    """

    def __init__(
        self,
        names: Iterable[str],
        stats: LinkStats,
        window: int = 4,
        same: Callable[[T, T], bool] | None = None,
    ) -> None:
        self.names = frozenset(names)
        self._size = len(self.names)
        if not self.names:
            raise ValueError("a frame set needs at least one frame name")
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.stats = stats
        self.window = window
        self._pending: dict[int, dict[str, T]] = {}
        self._done: OrderedDict[int, dict[str, T]] = OrderedDict()  # newest complete sets
        self._same: Callable[[T, T], bool] = same if same is not None else _equal
        self.last_complete: int | None = None

    def feed(self, name: str, seq: int, item: T) -> SetProgress[T]:
        """Add ``item``, the frame ``name`` of the set numbered ``seq``."""
        if name not in self.names:
            raise ValueError(f"{name} is not one of {sorted(self.names)}")
        last = self.last_complete
        if last is not None:
            age = (seq - last + 128) % 256 - 128  # seq_delta(seq, last), inlined: the hot path
            if age <= 0:
                if age >= -self.window:
                    earlier = self._done.get(seq, {}).get(name)
                    if earlier is not None and not self._same(earlier, item):
                        self.stats.conflicts += 1
                        return _CONFLICT
                    if age == 0:
                        self.stats.duplicates += 1
                    else:
                        self.stats.late += 1
                    return _REFUSED
                self.stats.resyncs += 1
                self.stats.incomplete += len(self._pending)
                self._pending.clear()
                self._done.clear()
                self.last_complete = last = None
        pending = self._pending
        frames = pending.get(seq)
        if frames is None:
            frames = pending[seq] = {}
        elif name in frames:
            if not self._same(frames[name], item):
                self.stats.conflicts += 1
                return _CONFLICT
            self.stats.duplicates += 1
            return _REFUSED
        frames[name] = item
        if len(frames) < self._size:
            if len(pending) > self.window:
                self._trim(newest=seq)
            return _ACCEPTED
        del pending[seq]
        if pending:
            for other in [s for s in pending if seq_delta(s, seq) < 0]:
                del pending[other]
                self.stats.incomplete += 1
        if last is not None:
            self.stats.seq_gaps += max(0, seq_delta(seq, last) - 1)
        self.last_complete = seq
        done = self._done
        done[seq] = frames
        done.move_to_end(seq)
        while len(done) > self.window + 1:
            done.popitem(last=False)
        return SetProgress(True, frames)

    def _trim(self, newest: int) -> None:
        while len(self._pending) > self.window:
            oldest = min(self._pending, key=lambda s: seq_delta(s, newest))
            del self._pending[oldest]
            self.stats.incomplete += 1


def _equal(a: object, b: object) -> bool:
    return a == b


def _same_frame(a: tuple[FeedbackFrame, float], b: tuple[FeedbackFrame, float]) -> bool:
    return a[0] == b[0]


@dataclass(slots=True)
class AssembledCommand:
    """A complete control-period command, as the plant (playing the drives) applies it.

    A read-only value (not ``frozen``, which costs more to build).

    Attributes
    ----------
    seq
        Control-period counter, 0..255.
    u
        (10,) [yaw torque [N m], mass x force [N], mass y force [N], tau1..tau7 [N m]];
        zero where the frame's enable flag is clear.
    enabled
        (10,) bool: the enable flag of the frame that carried each entry.
    """

    seq: int
    u: FloatArray
    enabled: NDArray[np.bool_]

    @property
    def enable(self) -> bool:
        """True when every frame of the period was enabled."""
        return bool(self.enabled.all())


class CommandAssembler:
    """Turns decoded command frames into complete 10-vector commands (the plant's side).

    Parameters
    ----------
    protocol
        Gives the set of command frames and the size of u.
    stats
        Counters to update; the protocol's by default.
    window
        Incomplete periods kept at once (see :class:`SeqSetTracker`).
    frames
        The command frames that make a complete command; all six by default (the plant plays
        every drive). A single emulated drive passes only its own, e.g. ``("MASS_X_CMD",)``;
        the entries of u that other frames carry are then 0 and not enabled.
    """

    def __init__(
        self,
        protocol: CanProtocol,
        stats: LinkStats | None = None,
        window: int = 4,
        frames: Iterable[str] | None = None,
    ) -> None:
        self.stats = stats if stats is not None else protocol.stats
        self._nu = protocol.nu
        names = tuple(frames) if frames is not None else protocol.command_frames
        unknown = set(names) - set(protocol.command_frames)
        if unknown:
            raise ValueError(f"not command frames: {sorted(unknown)}")
        self._sets: SeqSetTracker[CommandFrame] = SeqSetTracker(names, self.stats, window)
        #: The newest complete command, or None before the first.
        self.latest: AssembledCommand | None = None

    def feed(self, frame: CommandFrame) -> AssembledCommand | None:
        """Add one decoded command frame; return the command when its period is complete.

        Duplicates, late frames and periods dropped incomplete return None and are counted;
        command frames this assembler does not wait for are ignored.
        """
        if frame.name not in self._sets.names:
            return None
        frames = self._sets.feed(frame.name, frame.seq, frame).complete
        if frames is None:
            return None
        u = [0.0] * self._nu
        enabled = [False] * self._nu
        for f in frames.values():
            on = f.enable
            for i, v in zip(f.u_index, f.values, strict=True):
                enabled[i] = on
                u[i] = v if on else 0.0
        self.latest = AssembledCommand(
            seq=frame.seq, u=np.array(u), enabled=np.array(enabled, dtype=bool)
        )
        return self.latest


@dataclass(slots=True)
class FeedbackSample:
    """One complete set of feedback, as the controller daemon reads it.

    A read-only value (not ``frozen``, which costs more to build); the six vectors are views
    of one array made for this sample alone.

    Attributes
    ----------
    qm, qm_dot, qm_force
        (2,) mass positions [m], velocities [m/s], applied forces [N] (x, y).
    qr, qr_dot, qr_tau
        (7,) joint angles [rad], velocities [rad/s], applied torques [N m].
    seq
        The sample counter common to every node, or None when the nodes' counters differ
        (free-running nodes each number their own samples; see ``node_seq``).
    node_seq
        Each sending node's counter for the frames used.
    t_oldest, t_newest
        Receive times of the oldest and the newest frame used [s] (the caller's clock). The
        age of the feedback is that of its oldest frame: the newest set of the node that sent
        last longest ago.
    node_t
        Receive time of each node's newest frame used [s].
    """

    qm: FloatArray
    qm_dot: FloatArray
    qm_force: FloatArray
    qr: FloatArray
    qr_dot: FloatArray
    qr_tau: FloatArray
    seq: int | None
    node_seq: Mapping[Node, int]
    t_oldest: float
    t_newest: float
    node_t: Mapping[Node, float] = field(default_factory=dict)


@dataclass(slots=True)
class _GroupSet:
    """One node's complete set of feedback, kept for the samples built from it.

    Attributes
    ----------
    seq
        The node's counter of the set.
    frames
        Its frames, in arrival order.
    t_oldest, t_newest
        Receive times of its oldest and newest frame [s].
    """

    seq: int
    frames: tuple[FeedbackFrame, ...]
    t_oldest: float
    t_newest: float

    def write(self, flat: list[float], slots: Mapping[str, tuple[int, int, int]]) -> None:
        """Put the set's values into ``flat`` at each frame's (position, velocity, effort)
        ``slots``: the layout of `FeedbackAssembler`'s flat vector ``[qm, qm_dot, qm_force,
        qr, qr_dot, qr_tau]``."""
        for f in self.frames:
            p, v, e = slots[f.name]
            flat[p] = f.position
            flat[v] = f.velocity
            flat[e] = f.effort


class FeedbackAssembler:
    """Collects decoded feedback frames into samples (the controller daemon's side).

    Each sending node (the two mass drives, the arm) numbers its own samples, so frames are
    grouped per node; a sample is the newest complete set of every node. In lockstep all
    nodes answer command ``seq`` k with feedback ``seq`` k, and :meth:`sample` gives that
    exact sample once every node's set for k is here.

    Parameters
    ----------
    protocol
        Gives the feedback frames and who sends them.
    stats
        Counters to update; the protocol's by default.
    window
        Incomplete sets kept at once per node (see :class:`SeqSetTracker`).
    history
        Complete sets kept per node for :meth:`sample`.
    plausibility
        When given, each complete set is checked (:class:`FeedbackPlausibility`) and one that
        fails is not used (``implausible`` says when, per node).

    Attributes
    ----------
    implausible, conflicts
        Receive time [s] of each node's newest implausible set, and of its newest frame that
        repeated a ``seq`` with another payload (a second sender); absent: never.
    """

    def __init__(
        self,
        protocol: CanProtocol,
        stats: LinkStats | None = None,
        window: int = 4,
        history: int = 16,
        plausibility: FeedbackPlausibility | None = None,
    ) -> None:
        self.stats = stats if stats is not None else protocol.stats
        self._groups = protocol.feedback_groups
        self._trackers: dict[Node, SeqSetTracker[tuple[FeedbackFrame, float]]] = {
            node: SeqSetTracker(names, self.stats, window, same=_same_frame)
            for node, names in self._groups.items()
        }
        self.plausibility = plausibility
        self.implausible: dict[Node, float] = {}
        self.conflicts: dict[Node, float] = {}
        self._history: dict[Node, OrderedDict[int, _GroupSet]] = {
            node: OrderedDict() for node in self._groups
        }
        self._history_len = history
        #: Number of masses and of arm joints in a sample.
        self._sizes = nm, nr = (protocol.spec.part_size("mass"), protocol.spec.part_size("arm"))
        #: Frame name -> its (position, velocity, effort) slots in a sample's flat vector.
        self._slots: dict[str, tuple[int, int, int]] = {}
        for fs in protocol.spec.feedback:
            part, index = feedback_slot(fs.name)
            base, n = (index, nm) if part == "mass" else (3 * nm + index, nr)
            self._slots[fs.name] = (base, base + n, base + 2 * n)
        self._flat_len = 3 * (nm + nr)
        #: The flat vector of the newest complete sets (zeros where a node sent none yet).
        self._flat = [0.0] * self._flat_len
        #: Each node's newest complete set, in the order of ``self._history``.
        self._newest: dict[Node, _GroupSet] = {}
        self._last_rx: dict[str, float] = {
            name: -math.inf for names in self._groups.values() for name in names
        }

    def feed(self, frame: FeedbackFrame, t_rx: float) -> FeedbackSample | None:
        """Add one decoded feedback frame received at ``t_rx`` [s].

        Returns
        -------
        FeedbackSample or None
            The newest sample when this frame completed its node's set and every node has a
            complete set; None otherwise (also for duplicates and late frames, counted).
        """
        name, sender, seq = frame.name, frame.sender, frame.seq
        progress = self._trackers[sender].feed(name, seq, (frame, t_rx))
        done = progress.complete
        if done is None:
            if progress.accepted:
                if t_rx > self._last_rx[name]:
                    self._last_rx[name] = t_rx
            elif progress.conflict:
                self.conflicts[sender] = t_rx
            return None
        if t_rx > self._last_rx[name]:  # a completing frame is accepted, never a conflict
            self._last_rx[name] = t_rx
        if self.plausibility is not None and not self.plausibility.check(
            seq, [f for f, _ in done.values()]
        ):
            self.implausible[sender] = t_rx
            return None
        # the set taken apart once: its frames kept, its values written into the newest
        # sample's flat vector, its receive times bounded (`_GroupSet.write`, inlined)
        slots, flat = self._slots, self._flat
        kept = []
        t_oldest, t_newest = math.inf, -math.inf
        for f, t in done.values():
            kept.append(f)
            i_p, i_v, i_e = slots[f.name]
            flat[i_p], flat[i_v], flat[i_e] = f.position, f.velocity, f.effort
            if t > t_newest:
                t_newest = t
            if t < t_oldest:
                t_oldest = t
        group = _GroupSet(seq, tuple(kept), t_oldest, t_newest)
        hist = self._history[sender]
        hist[seq] = group
        hist.move_to_end(seq)
        while len(hist) > self._history_len:
            hist.popitem(last=False)
        newest = self._newest
        if sender not in newest and len(newest) + 1 == len(self._history):
            self._newest = newest = {node: newest.get(node, group) for node in self._history}
        else:
            newest[sender] = group
        return self.latest()

    def latest(self) -> FeedbackSample | None:
        """The newest complete set of every node, or None until each node sent one."""
        newest = self._newest
        if len(newest) < len(self._history):
            return None
        # the values of the newest sets are kept in self._flat as they come: no loop over them
        return self._sample(newest, self._flat)

    def sample(self, seq: int) -> FeedbackSample | None:
        """The sample in which every node's set has sequence number ``seq``, if complete."""
        sets: dict[Node, _GroupSet] = {}
        for node, hist in self._history.items():
            found = hist.get(seq)
            if found is None:
                return None
            sets[node] = found
        return self._combine(sets)

    def has(self, seq: int) -> bool:
        """True when the complete sample with sequence number ``seq`` is here (lockstep)."""
        return all(seq in hist for hist in self._history.values())

    def frame_age(self, now: float) -> dict[str, float]:
        """Time since each feedback frame was last accepted [s]; inf for never."""
        return {name: now - t for name, t in self._last_rx.items()}

    def stale(self, now: float, max_age: float) -> tuple[str, ...]:
        """Names of the feedback frames not accepted within ``max_age`` [s] before ``now``."""
        return tuple(name for name, age in self.frame_age(now).items() if age > max_age)

    def _combine(self, sets: Mapping[Node, _GroupSet]) -> FeedbackSample:
        flat = [0.0] * self._flat_len
        for s in sets.values():
            s.write(flat, self._slots)
        return self._sample(sets, flat)

    def _sample(self, sets: Mapping[Node, _GroupSet], flat: list[float]) -> FeedbackSample:
        # one numpy array, six views of it: a sample is built up to three times a period
        # (whenever a node's set completes), so it is kept cheap
        t_oldest, t_newest = math.inf, -math.inf
        node_t: dict[Node, float] = {}
        node_seq: dict[Node, int] = {}
        for node, s in sets.items():
            node_seq[node] = s.seq
            node_t[node] = t = s.t_newest
            if t > t_newest:
                t_newest = t
            if s.t_oldest < t_oldest:
                t_oldest = s.t_oldest
        seqs = set(node_seq.values())
        a = np.array(flat)
        nm, nr = self._sizes
        m3 = 3 * nm
        return FeedbackSample(
            a[0:nm],
            a[nm : 2 * nm],
            a[2 * nm : m3],
            a[m3 : m3 + nr],
            a[m3 + nr : m3 + 2 * nr],
            a[m3 + 2 * nr :],
            seqs.pop() if len(seqs) == 1 else None,
            node_seq,
            t_oldest,
            t_newest,
            node_t,
        )
