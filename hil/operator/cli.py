"""Telemetry subcommands of ``hil``: telemetry (live view), record, plot, command.

Exit status: 0 on success; 1 when nothing was received in time or a command was refused;
2 for a bad argument (one line, raised as `hil.errors.UsageError`).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from hil.errors import UsageError
from hil.telemetry.keys import DEFAULT_ENDPOINT

if TYPE_CHECKING:
    import zenoh

    from hil.operator.recording import McapRecorder
    from hil.telemetry.keys import Keys

DEFAULT_PLATFORM = "platform1"
SECRET_ENV = "HIL_COMMAND_SECRET"
#: ``--once`` waits this long after the first state for a timing message too [s].
_ONCE_WAIT_S = 1.0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the telemetry subcommands to the ``hil`` parser."""
    _add_telemetry(sub)
    _add_record(sub)
    _add_plot(sub)
    _add_command(sub)


def _add_telemetry(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``hil telemetry``: the live view of a daemon's telemetry."""
    p = sub.add_parser("telemetry", help="live view of a running daemon's telemetry (zenoh)")
    _add_zenoh(p)
    p.add_argument("--once", action="store_true", help="print one view and exit")
    p.add_argument(
        "--timeout",
        type=float,
        default=5.0,
        help="give up when nothing arrives within this many seconds (5)",
    )
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument(
        "--counters",
        action="store_true",
        help="show every counter of the daemon's status (default: a few key ones)",
    )
    p.set_defaults(func=_cmd_telemetry)


def _add_record(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``hil record``: the telemetry stream to MCAP (and CSV)."""
    p = sub.add_parser("record", help="record the telemetry stream to MCAP (and CSV)")
    _add_zenoh(p)
    p.add_argument("--out", metavar="FILE", help="MCAP file to write")
    p.add_argument("--csv", metavar="FILE", help="also export the states as log.csv columns")
    p.add_argument(
        "--no-scene",
        action="store_true",
        help="leave out the 3D scene channels (hil/<id>/scene, hil/<id>/tf) Foxglove draws",
    )
    p.add_argument(
        "--export", metavar="MCAP", help="no recording: export an existing MCAP recording to --csv"
    )
    p.add_argument(
        "--recover",
        metavar="MCAP",
        help="no recording: rewrite a recording cut short (recorder killed) as a complete file "
        "(--out, default MCAP with .recovered.mcap)",
    )
    p.add_argument(
        "--duration", type=float, help="stop after this many seconds (default: on Ctrl-C / SIGTERM)"
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        help="give up when nothing arrives within this many seconds (10)",
    )
    p.set_defaults(func=_cmd_record, out_is_file=True)  # --out is the .mcap, not a folder


def _add_plot(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``hil plot``: a recording's paper-style figure or 3D scene."""
    p = sub.add_parser("plot", help="paper-style figure of a recording (MCAP or CSV)")
    p.add_argument("file", metavar="FILE", help="MCAP recording or log.csv")
    p.add_argument("--out", metavar="PNG", help="figure to write (default: FILE with .png)")
    p.add_argument("--title", help="figure title (default: platform and law)")
    p.add_argument(
        "--scene",
        action="store_true",
        help="draw the recording's 3D scene (the geometry Foxglove shows) instead, MCAP only",
    )
    p.add_argument("--at", type=float, help="with --scene: controller time drawn [s] (the last)")
    p.set_defaults(func=_cmd_plot, out_is_file=True)  # --out is the .png, not a folder


def _add_command(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``hil command`` and its operations: signed commands to a daemon."""
    p = sub.add_parser(
        "command", help="send a signed command to a daemon (needs telemetry.commands_enabled)"
    )
    ops = p.add_subparsers(dest="op", required=True, parser_class=type(p))
    st = ops.add_parser("set-targets", help="new arm and/or yaw targets")
    st.add_argument("--qr-des", help="arm targets q1,..,q7 [rad]; pi/4 style allowed")
    st.add_argument("--gamma-des", help="yaw target [rad]")
    stop = ops.add_parser("stop", help="stop actuating (ESTOP on the bus) until resume")
    resume = ops.add_parser("resume", help="clear an operator stop")
    forbid = ops.add_parser(
        "forbid-arm-swing", help="keep the arm on its targets (no arm-assisted swing damping)"
    )
    allow = ops.add_parser("allow-arm-swing", help="allow arm-assisted swing damping again")
    for q in (st, stop, resume, forbid, allow):
        _add_zenoh(q)
        q.add_argument(
            "--secret-file",
            metavar="FILE",
            help=f"file holding the shared secret (default: ${SECRET_ENV})",
        )
        q.add_argument(
            "--timeout", type=float, default=3.0, help="how long to wait for the answer (3 s)"
        )
        q.set_defaults(func=_cmd_command)


def _add_zenoh(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint of the daemon or a router (default {DEFAULT_ENDPOINT}); repeatable",
    )
    p.add_argument(
        "--id",
        default=DEFAULT_PLATFORM,
        metavar="PLATFORM",
        help=f"platform id (default {DEFAULT_PLATFORM})",
    )
    p.add_argument(
        "--mode",
        choices=("peer", "client"),
        default="peer",
        help="zenoh mode of this tool (peer; client for a router)",
    )


# ---- shared helpers ------------------------------------------------------------------------


def _positive(value: float | None, name: str) -> None:
    if value is not None and not (value > 0 and value < float("inf")):
        raise UsageError(f"{name} must be a positive number of seconds, got {value}")


def _open(args: argparse.Namespace) -> tuple[zenoh.Session, str]:
    """Check the zenoh arguments and open the tool's session; (session, endpoints)."""
    from hil.telemetry.errors import TelemetryError
    from hil.telemetry.keys import check_platform_id
    from hil.telemetry.session import check_endpoint, open_session, tool_settings

    connect = args.connect or [DEFAULT_ENDPOINT]
    try:
        for ep in connect:
            check_endpoint(ep, "--connect")
        check_platform_id(args.id)
        settings = tool_settings(connect, args.mode, platform_id=args.id)
    except TelemetryError as exc:
        raise UsageError(str(exc)) from None
    return open_session(settings), ", ".join(connect)


def _zcall(fn: Any) -> None:
    from hil.telemetry.session import zcall

    zcall(fn)


def _close(session: zenoh.Session) -> None:
    _zcall(session.close)


def _recorder_class(args: argparse.Namespace, plain: Any) -> Any:
    """`plain` (`McapRecorder`) with ``--no-scene``, else `SceneRecorder`: the same with the
    3D scene's channels."""
    if getattr(args, "no_scene", False):
        return plain
    from hil.operator.foxglove_bridge import SceneRecorder

    return SceneRecorder


def _fail(message: str) -> int:
    print(f"hil: error: {message}", file=sys.stderr)
    return 1


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT or SIGTERM while inside the block (handlers restored after)."""
    stop = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _no_data(what: str, platform: str, source: str, timeout: float) -> str:
    return (
        f"no {what} from platform {platform!r} via {source} within {timeout:g} s "
        "(is the daemon running with [telemetry] enabled, and the platform id right?)"
    )


# ---- hil telemetry ---------------------------------------------------------------------------


def _cmd_telemetry(args: argparse.Namespace) -> int:
    from hil.operator.client import query, subscribe
    from hil.operator.live import LiveView, event_line
    from hil.telemetry.errors import SchemaError
    from hil.telemetry.keys import Keys
    from hil.telemetry.messages import STATE, TIMING, Lifecycle, Status
    from hil.telemetry.schema import decode_any

    _positive(args.timeout, "--timeout")
    _positive(args.duration, "--duration")
    session, source = _open(args)
    keys = Keys(args.id)
    view = LiveView(args.id, source, all_counters=args.counters)
    inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    tty = sys.stdout.isatty() and not args.once
    invalid = 0
    try:
        with _stop_on_signals() as stop:
            sub = subscribe(session, keys, lambda key, data, t_ns: inbox.put(data))
            start = time.monotonic()
            status = query(session, keys.status, Status, timeout_s=min(1.0, args.timeout))
            if status is not None:
                view.update(status, time.monotonic())
            next_draw = start
            first_state: float | None = None
            while not stop.is_set():
                now = time.monotonic()
                try:
                    data = inbox.get(timeout=0.05)
                except queue.Empty:
                    data = None
                if data is not None:
                    try:
                        msg = decode_any(data)
                    except SchemaError as exc:
                        invalid += 1
                        if invalid == 1:
                            print(
                                f"hil telemetry: skipping an invalid payload: {exc}",
                                file=sys.stderr,
                            )
                        continue
                    view.update(msg, now)
                    if not tty and not args.once and isinstance(msg, Lifecycle):
                        print(f"event  {event_line(msg)}", flush=True)
                if args.once and STATE in view.latest and first_state is None:
                    first_state = now
                if args.once and (
                    (STATE in view.latest and TIMING in view.latest)
                    or (first_state is not None and now - first_state > _ONCE_WAIT_S)
                    or (view.any and now - start > args.timeout)
                ):
                    print("\n".join(view.render(now)))
                    return 0
                if not view.any and now - start > args.timeout:
                    return _fail(_no_data("telemetry", args.id, source, args.timeout))
                if args.duration is not None and now - start >= args.duration:
                    break
                if view.any and now >= next_draw:
                    if tty:
                        sys.stdout.write("\x1b[H\x1b[2J" + "\n".join(view.render(now)) + "\n")
                        sys.stdout.flush()
                        next_draw = now + 0.25
                    else:
                        print(view.summary(now), flush=True)
                        next_draw = now + 1.0
            _zcall(sub.undeclare)
    finally:
        _close(session)
    return 0


# ---- hil record ------------------------------------------------------------------------------


class _Counter:
    """The progress line of ``hil record``: in place on a terminal, a line every 5 s otherwise."""

    def __init__(self) -> None:
        self._tty = sys.stderr.isatty()
        self._next = 0.0

    def __call__(self, elapsed: float, counts: dict[str, int], final: bool = False) -> None:
        now = time.monotonic()
        if not final and now < self._next:
            return
        self._next = now + (0.5 if self._tty else 5.0)
        text = f"record: {elapsed:6.1f} s, " + ", ".join(
            f"{n} {name.split('.')[-1]}" for name, n in counts.items()
        )
        if self._tty:
            sys.stderr.write("\r" + text + ("\n" if final else ""))
        else:
            sys.stderr.write(text + "\n")
        sys.stderr.flush()


def _cmd_record(args: argparse.Namespace) -> int:
    from hil.operator.recording import export_csv, is_mcap

    if args.recover is not None:
        return _recover(args)
    if args.export is not None:
        if args.out is not None:
            raise UsageError("--export converts an existing recording: give --csv, not --out")
        if args.csv is None:
            raise UsageError("--export needs --csv FILE")
        if not is_mcap(args.export):
            raise UsageError(f"--export {args.export}: not an MCAP file")
        rows = export_csv(_read(args.export), args.csv)
        print(f"wrote {args.csv} ({rows} rows)")
        return 0
    if args.out is None:
        raise UsageError("--out FILE is required (or --export MCAP --csv FILE, or --recover MCAP)")
    _positive(args.duration, "--duration")
    _positive(args.timeout, "--timeout")
    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"--out {out} is a folder; give a file name such as run.mcap")
    status = _record(args, out)
    if status != 0:
        return status
    if args.csv is not None:
        rows = export_csv(_read(out), args.csv)
        print(f"wrote {args.csv} ({rows} rows)")
    return 0


def _read(path: str | Path) -> Any:
    """`read_recording`, saying on stderr when the file was cut short (read up to the cut)."""
    from hil.operator.recording import read_recording

    rec = read_recording(path)
    if rec.damaged:
        n = sum(len(m) for m in rec.messages.values())
        print(
            f"hil record: {path} is incomplete ({rec.damaged}): read the {n} messages before "
            f"that; `hil record --recover {path}` rewrites it as a complete file",
            file=sys.stderr,
        )
    return rec


def _recover(args: argparse.Namespace) -> int:
    from hil.operator.recording import export_csv, is_mcap, recover
    from hil.telemetry.errors import TelemetryError

    if args.export is not None:
        raise UsageError("give either --recover or --export, not both")
    if args.duration is not None:
        raise UsageError("--recover rewrites an existing recording: --duration does not apply")
    src = Path(args.recover)
    if not src.is_file():
        raise UsageError(f"--recover {src}: no such file")
    if not is_mcap(src):
        raise UsageError(f"--recover {src}: not an MCAP file")
    dst = Path(args.out) if args.out is not None else src.with_suffix(".recovered.mcap")
    if dst.is_dir():
        raise UsageError(f"--out {dst} is a folder; give a file name such as fixed.mcap")
    if dst.exists() and dst.samefile(src):
        raise UsageError(f"--out {dst} is the file to recover; give another name")
    try:
        report = recover(src, dst)
    except TelemetryError as exc:
        raise UsageError(str(exc)) from None
    if report.messages == 0:
        dst.unlink(missing_ok=True)
        return _fail(f"{src}: no whole message to recover ({report.reason or 'empty'})")
    how = "the file was complete" if report.complete else report.reason
    topics = ", ".join(f"{n} {t.rsplit('/', 1)[-1]}" for t, n in report.per_topic.items())
    print(
        f"recovered {report.messages} messages ({topics}) over {report.span_s:.3f} s of log "
        f"time, {report.metadata} metadata records, from {report.good_bytes} of "
        f"{report.size} bytes: {how}"
    )
    if report.dropped:
        print(f"left out {report.dropped} messages whose data was damaged (not JSON)")
    print(f"wrote {dst}")
    if args.csv is not None:
        rows = export_csv(_read(dst), args.csv)
        print(f"wrote {args.csv} ({rows} rows)")
    return 0


#: Pauses between two queries for the configuration and the status while they go unanswered
#: (the recorder still connecting, the daemon not up yet) [s]: doubling from the first to the
#: last, then staying there.
_ASK_BACKOFF_S = (0.1, 2.0)
#: Each query waits this long for its answer [s].
_ASK_TIMEOUT_S = 1.0


def _ask_daemon(
    session: zenoh.Session,
    keys: Keys,
    answers: queue.SimpleQueue[Any],
    done: threading.Event,
    finished: threading.Event,
) -> None:
    """Ask for the configuration and the status until both are answered or `done` is set.

    Runs on its own thread (a query waits up to `_ASK_TIMEOUT_S`), so the recorder keeps
    writing what arrives meanwhile; each answer is put in `answers` once, for the recording
    thread to write; `finished` is set when it stops asking (after its last answer is put).
    """
    from hil.operator.client import query
    from hil.telemetry.messages import Config, Status

    wanted: dict[str, type[Any]] = {keys.config: Config, keys.status: Status}
    pause = _ASK_BACKOFF_S[0]
    try:
        while wanted and not done.is_set():
            for key, kind in list(wanted.items()):
                try:
                    answer = query(session, key, kind, timeout_s=_ASK_TIMEOUT_S)
                except Exception:  # the session closing under us: nothing more to ask
                    return
                if answer is not None:
                    answers.put((key, answer, time.time_ns()))
                    del wanted[key]
            if wanted and done.wait(pause):
                return
            pause = min(2 * pause, _ASK_BACKOFF_S[1])
    finally:
        finished.set()


def _write_answers(answers: queue.SimpleQueue[tuple[str, Any, int]], rec: McapRecorder) -> bool:
    """Write the answers that came (configuration as metadata); whether one was the config."""
    from hil.telemetry.messages import Config

    config = False
    while True:
        try:
            key, answer, t_ns = answers.get_nowait()
        except queue.Empty:
            return config
        if isinstance(answer, Config):
            rec.add_config(answer.config)
            config = True
        else:
            rec.write(key, answer, t_ns)


def _write_sample(
    rec: McapRecorder, key: str, data: bytes, t_ns: int, seen_events: set[tuple[int, float]]
) -> Exception | None:
    """Decode and record one sample (a lifecycle event once); the schema error, if any."""
    from hil.telemetry.errors import SchemaError
    from hil.telemetry.schema import decode_any

    try:
        msg = decode_any(data)
    except SchemaError as exc:
        return exc
    if not _seen_before(msg, seen_events):
        rec.write(key, msg, t_ns)
    return None


def _subscribe_events(
    session: zenoh.Session, key: str, inbox: queue.SimpleQueue[tuple[str, bytes, int]]
) -> Any:
    """Subscribe to the lifecycle events with their history (zenoh-ext advanced subscriber).

    The daemon's events publisher keeps its recent events; this subscriber asks every
    publisher it finds for them, also one that comes up later, so events published before
    the recorder was connected (the daemon's first ones) are recorded too. Its samples go to
    `inbox` like the others'.
    """
    import zenoh.ext

    def callback(sample: zenoh.Sample) -> None:
        inbox.put((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

    return zenoh.ext.declare_advanced_subscriber(
        session,
        key,
        callback,
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
    )


def _seen_before(msg: Any, seen: set[tuple[int, float]]) -> bool:
    """Whether lifecycle event `msg` was recorded already (history and live may both bring
    it); notes it. Other messages are never "seen before"."""
    from hil.telemetry.messages import Lifecycle

    if not isinstance(msg, Lifecycle):
        return False
    ident = (msg.seq, msg.wall_time)
    if ident in seen:
        return True
    seen.add(ident)
    return False


def _give_up_config(since_data: float, timeout: float, key: str, asked: threading.Event) -> None:
    """Stop asking for the configuration once `since_data` [s] since the first data passed
    `timeout` [s] (bounded: the daemon is there and does not answer), and say so."""
    if since_data > timeout:
        asked.set()
        print(
            f"hil record: no configuration answer from {key} within "
            f"{timeout:g} s of the first data: recording without hil.config",
            file=sys.stderr,
        )


def _drain_inbox(
    inbox: queue.SimpleQueue[tuple[str, bytes, int]],
    rec: McapRecorder,
    seen_events: set[tuple[int, float]],
) -> int:
    """Write what is still in `inbox` to `rec`; the number of invalid payloads skipped."""
    invalid = 0
    while True:
        try:
            key, data, t_ns = inbox.get_nowait()
        except queue.Empty:
            return invalid
        invalid += _write_sample(rec, key, data, t_ns, seen_events) is not None


def _record(args: argparse.Namespace, out: Path) -> int:
    from hil.operator.client import subscribe
    from hil.operator.recording import McapRecorder
    from hil.telemetry.keys import Keys

    session, source = _open(args)
    keys = Keys(args.id)
    inbox: queue.SimpleQueue[tuple[str, bytes, int]] = queue.SimpleQueue()
    answers: queue.SimpleQueue[tuple[str, Any, int]] = queue.SimpleQueue()
    asked = threading.Event()  # set: stop asking
    answered = threading.Event()  # set by the asker once it is done
    progress = _Counter()
    invalid = 0
    have_config = ready = False
    first_data: float | None = None
    seen_events: set[tuple[int, float]] = set()
    try:
        rec = _recorder_class(args, McapRecorder)(out, args.id, {"connect": source})
        with rec, _stop_on_signals() as stop:
            lifecycle_key = keys.lifecycle

            def sink(key: str, data: bytes, t_ns: int) -> None:
                if key != lifecycle_key:  # the events come with their history, below
                    inbox.put((key, data, t_ns))

            sub = subscribe(session, keys, sink)
            events = _subscribe_events(session, lifecycle_key, inbox)
            asker = threading.Thread(
                target=_ask_daemon, args=(session, keys, answers, asked, answered), daemon=True
            )
            asker.start()
            start = time.monotonic()
            print(f"record: subscribed to {keys.streams} via {source}", file=sys.stderr, flush=True)
            while not stop.is_set():
                now = time.monotonic()
                elapsed = now - start
                if args.duration is not None and elapsed >= args.duration:
                    break
                if sum(rec.counts.values()) == 0 and elapsed > args.timeout:
                    break
                have_config |= _write_answers(answers, rec)
                if not ready and first_data is not None and answered.is_set() and answers.empty():
                    # the readiness line: a sample came through (the daemon routes this
                    # subscription: what it publishes from now on is recorded), and the
                    # status and the configuration are written (or given up)
                    ready = True
                    print(f"record: recording {keys.streams} to {out}", file=sys.stderr, flush=True)
                if not have_config and first_data is not None and not asked.is_set():
                    _give_up_config(now - first_data, args.timeout, keys.config, asked)
                try:
                    key, data, t_ns = inbox.get(timeout=0.05)
                except queue.Empty:
                    rec.tick()
                    progress(elapsed, rec.counts)
                    continue
                if first_data is None:
                    first_data = now
                bad = _write_sample(rec, key, data, t_ns, seen_events)
                if bad is not None:
                    invalid += 1
                    if invalid == 1:
                        print(f"hil record: skipping an invalid payload: {bad}", file=sys.stderr)
                progress(elapsed, rec.counts)
            asked.set()
            _zcall(sub.undeclare)
            _zcall(events.undeclare)
            invalid += _drain_inbox(inbox, rec, seen_events)  # what came before the stop
            _write_answers(answers, rec)
            progress(time.monotonic() - start, rec.counts, final=True)
            asker.join(timeout=_ASK_TIMEOUT_S + 1.0)
    finally:
        _close(session)
    if sum(rec.counts.values()) == 0:
        out.unlink(missing_ok=True)
        return _fail(_no_data("telemetry", args.id, source, args.timeout))
    note = f", {invalid} invalid payloads skipped" if invalid else ""
    print(f"wrote {out} ({sum(rec.counts.values())} messages{note})")
    return 0


# ---- hil plot --------------------------------------------------------------------------------


def _cmd_plot(args: argparse.Namespace) -> int:
    from description.state_log import read_state_log
    from hil.operator.figures import EventMark, TargetHistory, event_marks, plot_run
    from hil.operator.recording import is_mcap
    from hil.telemetry.messages import LIFECYCLE, Lifecycle

    path = Path(args.file)
    if not path.is_file():
        raise UsageError(f"{path}: no such file")
    if args.scene:
        return _plot_scene(args, path)
    targets = None
    history: TargetHistory | None = None
    marks: list[EventMark] = []
    if is_mcap(path):
        rec = _read(path)
        log = rec.state_log()
        targets = rec.targets()
        history = TargetHistory.of(rec.states)
        events = [m for m in rec.messages.get(LIFECYCLE, []) if isinstance(m, Lifecycle)]
        marks = event_marks(sorted(events, key=lambda e: e.t))
        title = args.title or f"{rec.platform or path.stem}: law {rec.law or '?'} (recorded)"
    else:
        try:
            log = read_state_log(path)
        except (ValueError, OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"{path}: not an MCAP recording nor a state log ({exc})") from None
        title = args.title or path.stem
    if len(log) == 0:
        raise UsageError(f"{path}: no state samples to plot")
    out = Path(args.out) if args.out else path.with_suffix(".png")
    plot_run(log, out, title, targets, history, marks)
    print(f"wrote {out} ({len(log)} samples)" + (f", {len(marks)} marks" if marks else ""))
    return 0


def _plot_scene(args: argparse.Namespace, path: Path) -> int:
    from hil.operator.recording import is_mcap
    from hil.operator.scene_figure import render
    from hil.telemetry.errors import TelemetryError

    if not is_mcap(path):
        raise UsageError(f"--scene {path}: not an MCAP recording")
    out = Path(args.out) if args.out else path.with_suffix(".scene.png")
    try:
        t = render(path, out, args.at)
    except TelemetryError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {out} (the scene at t = {t:.2f} s)")
    return 0


# ---- hil command -----------------------------------------------------------------------------


def _secret(args: argparse.Namespace) -> str:
    if args.secret_file is not None:
        try:
            text = Path(args.secret_file).read_text(encoding="utf-8")
        except OSError as exc:
            raise UsageError(f"--secret-file {args.secret_file}: {exc.strerror or exc}") from None
        secret = text.rstrip("\r\n")
    else:
        secret = os.environ.get(SECRET_ENV, "")
    if not secret:
        raise UsageError(f"no command secret: give --secret-file FILE or set {SECRET_ENV}")
    return secret


def _cmd_command(args: argparse.Namespace) -> int:
    from hil.cli_args import parse_angle, parse_list
    from hil.operator.client import CommandClient

    _positive(args.timeout, "--timeout")
    secret = _secret(args)
    qr_des = gamma_des = None
    op = args.op.replace("-", "_")
    if args.op == "set-targets":
        op = "set_targets"
        if args.qr_des is None and args.gamma_des is None:
            raise UsageError("set-targets needs --qr-des and/or --gamma-des")
        if args.qr_des is not None:
            qr_des = [float(v) for v in parse_list(args.qr_des, 7, "--qr-des")]
        if args.gamma_des is not None:
            gamma_des = parse_angle(args.gamma_des, "--gamma-des")
    session, _ = _open(args)
    try:
        outcome = CommandClient(session, args.id, secret, args.timeout).send(op, qr_des, gamma_des)
    finally:
        _close(session)
    note = "" if outcome.authenticated else "  [answer not authenticated: wrong secret?]"
    verdict = "accepted" if outcome.accepted else f"refused ({outcome.code})"
    print(f"{op}: {verdict}: {outcome.reason}{note}")
    return 0 if outcome.accepted else 1
