"""``hil campaign``: N offline runs on perturbed plants, on a local process pool or a Dask cluster.

Each run draws its plant and IMU within the bounds (`hil.desk.campaign_bounds`), runs the offline
closed loop in memory against the configuration's controller model (`hil.desk.simulate`), and is
judged by the settled definition (`hil.desk.analysis.judge`); `hil.desk.campaign_report` writes
the table, the per-run CSV and the figure. Execution is a
`concurrent.futures.ProcessPoolExecutor` (``--workers``, spawned processes; ``--workers 1``
runs in this process) or, with ``--dask tcp://HOST:PORT``, an existing Dask distributed
scheduler (the optional extra ``campaign``). Both give the same rows for the same seed: a run
depends only on (seed, index). This module imports nothing heavy until a campaign runs, so
``hil --help`` stays fast.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import shlex
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from hil.cli_args import MAX_DURATION_S, bounded, range_text
from hil.errors import HilError, UsageError

if TYPE_CHECKING:
    from concurrent.futures import Future, ProcessPoolExecutor

    from hil.config import Config
    from hil.desk.campaign_bounds import CampaignBounds
    from hil.desk.campaign_report import CampaignInfo, CampaignSummary
    from hil.desk.campaign_run import Row
    from hil.desk.simulate import Scenario

ProgressFn = Callable[[float, float], None]

#: Most runs of one campaign: every row is kept for the report (a few kB each).
MAX_RUNS = 100_000
#: Largest seed (the runs draw from ``SeedSequence([seed, index])``).
MAX_SEED = 2**32 - 1
#: Most local worker processes.
MAX_WORKERS = 1024
#: Runs in flight per worker (local pool) or per Dask thread: the runs are submitted as
#: earlier ones finish, so a campaign's memory does not grow with its number of runs.
IN_FLIGHT_PER_WORKER = 4
#: Fewest runs in flight on a Dask cluster (its workers may not have joined yet).
DASK_MIN_IN_FLIGHT = 64


@dataclass(frozen=True)
class CampaignResult:
    """The rows (one per run, by index) and how they were obtained."""

    rows: list[Row]
    engine: str
    wall_time: float


@dataclass(frozen=True)
class _Job:
    """What every run of a campaign shares; run i is ``run_one(*job.args(i))``."""

    cfg: Config
    law: str
    scenario: Scenario
    bounds: CampaignBounds
    runs: int
    seed: int

    def args(self, index: int) -> tuple[Config, str, Scenario, CampaignBounds, int, int]:
        return (self.cfg, self.law, self.scenario, self.bounds, self.seed, index)


def _collect(results: Iterable[Row], runs: int, progress: ProgressFn | None) -> list[Row]:
    """The rows as they come, reporting progress."""
    rows: list[Row] = []
    for row in results:
        rows.append(row)
        if progress is not None:
            progress(len(rows), runs)
    return rows


class Terminated(BaseException):
    """SIGTERM arrived while a campaign ran (raised in the main thread by its handler)."""


def _stream(submit: Callable[[int], Future[Row]], runs: int, window: int) -> Iterator[Row]:
    """The rows of runs 0..`runs`-1, at most `window` of them submitted and not yet done."""
    from concurrent.futures import FIRST_COMPLETED, wait

    pending: set[Future[Row]] = set()
    submitted = 0
    while submitted < runs or pending:
        while submitted < runs and len(pending) < window:
            pending.add(submit(submitted))
            submitted += 1
        done, pending = wait(pending, return_when=FIRST_COMPLETED)
        for f in done:
            yield f.result()


def _pool(job: _Job, workers: int, progress: ProgressFn | None) -> list[Row]:
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from hil.desk.campaign_run import run_one

    if workers == 1:
        return _collect((run_one(*job.args(i)) for i in range(job.runs)), job.runs, progress)
    # spawn: a fresh interpreter per worker, whatever threads this process runs
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"))
    try:
        rows = _stream(
            lambda i: pool.submit(run_one, *job.args(i)), job.runs, IN_FLIGHT_PER_WORKER * workers
        )
        return _collect(rows, job.runs, progress)
    except BaseException:
        # stopped (SIGTERM, Ctrl-C) or failed: the workers are ended now rather than after
        # their current run, so the pool, its queues and semaphores go away with this process
        _end_workers(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _end_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate the pool's worker processes (ours, by their Process objects) and reap them."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=5)


def _dask(job: _Job, address: str, timeout: float, progress: ProgressFn | None) -> list[Row]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise UsageError(
            "--dask needs the optional extra 'campaign': pip install 'pendulum-hil[campaign]'"
        ) from None
    from hil.desk.campaign_run import run_one

    try:
        client = Client(address, timeout=timeout, set_as_default=False)  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError) as exc:
        raise HilError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    with client:

        def window() -> int:
            """Runs to keep in flight: per thread of the workers there now (they may join
            late, so it is asked again as runs finish), and at least `DASK_MIN_IN_FLIGHT`."""
            threads = sum(client.nthreads().values())  # type: ignore[no-untyped-call]
            return max(IN_FLIGHT_PER_WORKER * threads, DASK_MIN_IN_FLIGHT)

        def submit(i: int) -> Any:
            return client.submit(run_one, *job.args(i), pure=False)

        first = [submit(i) for i in range(min(window(), job.runs))]
        submitted = len(first)
        # the client's own loop: as_completed would look for a default client otherwise
        done = as_completed(first, loop=client.loop)  # type: ignore[no-untyped-call]
        rows: list[Row] = []
        limit = len(first)
        for f in done:
            rows.append(_dask_result(f, address))
            if progress is not None:
                progress(len(rows), job.runs)
            if len(rows) % DASK_MIN_IN_FLIGHT == 0:
                limit = window()
            while submitted < job.runs and submitted - len(rows) < limit:
                done.add(submit(submitted))  # type: ignore[no-untyped-call]
                submitted += 1
        return rows


def _dask_result(future: Any, address: str) -> Row:
    """A Dask run's row; a run the cluster could not load or run is one line naming why.

    A scheduler or worker without this project cannot unpickle the runs: Dask says
    "Error during deserialization of the task graph" (the scheduler) or raises the
    ModuleNotFoundError itself (a worker); either is named as such.
    """
    try:
        row: Row = future.result()
    except Exception as exc:
        missing = _missing_module(exc)
        first = (str(exc).splitlines() or [""])[0]
        if missing is not None or "deserializ" in first.lower():
            why = f"No module named {missing!r}" if missing is not None else first[:120]
            raise HilError(
                f"the Dask cluster at {address} cannot load this project's runs ({why}): "
                "its scheduler and workers need pendulum-hil installed, as here "
                "(docs/campaign.md)"
            ) from None
        raise HilError(
            f"a run failed on the Dask cluster at {address}: {type(exc).__name__}: {first[:160]}"
        ) from None
    return row


def _missing_module(exc: BaseException) -> str | None:
    """The module an import failed on, in `exc` or what caused it (None: no import failed)."""
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        seen.add(id(cur))
        if isinstance(cur, ImportError):
            return cur.name or str(cur)
        cur = cur.__cause__ or cur.__context__
    return None


def run_campaign(
    cfg: Config,
    law: str,
    scenario: Scenario,
    bounds: CampaignBounds,
    runs: int,
    seed: int,
    workers: int = 1,
    dask: str | None = None,
    progress: ProgressFn | None = None,
    dask_timeout: float = 10.0,
) -> CampaignResult:
    """Run `runs` perturbed plants (indices 0..runs-1 of campaign `seed`); rows by index.

    `workers` local processes, or the Dask scheduler at address `dask` (connecting for at most
    `dask_timeout` [s]).

    Raises
    ------
    ConfigError
        For an unknown law, impossible targets, or bounds that give an invalid plant.
    HilError
        If the Dask scheduler cannot be reached.
    """
    import numpy as np

    from hil.daemon.factory import build_controller
    from hil.desk.campaign_bounds import check_bounds

    build_controller(cfg, law, np.asarray(scenario.qr_des), scenario.gamma_des)
    check_bounds(cfg, bounds)
    started = time.monotonic()
    job = _Job(cfg, law, scenario, bounds, runs, seed)
    if dask is not None:
        rows = _dask(job, dask, dask_timeout, progress)
        engine = f"Dask scheduler {dask}"
    else:
        rows = _pool(job, workers, progress)
        engine = "this process" if workers == 1 else f"process pool of {workers} workers"
    rows.sort(key=lambda r: int(r["index"]))
    return CampaignResult(rows=rows, engine=engine, wall_time=time.monotonic() - started)


# ---- command line -------------------------------------------------------------------------


def _cmd_campaign(args: argparse.Namespace) -> int:
    from hil.config import load_config
    from hil.desk.campaign_bounds import load_bounds
    from hil.desk.campaign_report import CampaignInfo, write_report
    from hil.desk.run_args import checked_law, initial_tilt
    from hil.desk.simulate import Scenario
    from hil.progress import Progress

    cfg = load_config(args.config)
    law = checked_law(args.law or cfg.controller.law)
    workers = (os.cpu_count() or 1) if args.workers is None else args.workers
    if args.dask is not None and "://" not in args.dask:
        raise UsageError(
            f"--dask wants a scheduler address such as tcp://127.0.0.1:8786, got {args.dask!r}"
        )
    roll, pitch = initial_tilt(args)
    scenario = Scenario(
        duration=args.duration,
        gamma_des=cfg.controller.gamma_des,
        qr_des=tuple(cfg.controller.qr_des),
        initial_roll=roll,
        initial_pitch=pitch,
    )
    bounds = load_bounds(args.bounds)
    with _sigterm_raises():
        try:
            result = run_campaign(
                cfg,
                law,
                scenario,
                bounds,
                runs=args.runs,
                seed=args.seed,
                workers=min(workers, args.runs),
                dask=args.dask,
                progress=Progress(f"campaign {law}", unit="runs"),
            )
        except Terminated:
            print(
                "hil: campaign stopped by SIGTERM: workers ended, nothing written", file=sys.stderr
            )
            return 128 + signal.SIGTERM
    info = CampaignInfo(
        law=law,
        runs=args.runs,
        duration=args.duration,
        seed=args.seed,
        settle_by=min(args.settle_by, args.duration),  # no run settles after its end
        initial_roll=scenario.initial_roll,
        initial_pitch=scenario.initial_pitch,
        engine=result.engine,
        wall_time=result.wall_time,
        bounds=bounds.as_dict(),
        rail_travel=cfg.plant_model.rail_travel,
        command=_command(args, law),
    )
    out = Path(args.out)
    summary = write_report(info, result.rows, out)
    _print_summary(summary, info, out)
    return 0


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    """While inside: SIGTERM raises `Terminated` in the main thread, so that the campaign ends
    its workers and this process exits through its clean-up (the default action would leave
    the pool's semaphores and processes behind)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        del signum, frame
        raise Terminated

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _command(args: argparse.Namespace, law: str) -> str:
    """The command line that reproduces the campaign's rows (engine options left out)."""
    parts = ["hil", "campaign", "--runs", str(args.runs), "--duration", f"{args.duration:g}"]
    parts += ["--seed", str(args.seed), "--law", law]
    for flag, value in (
        ("--initial-roll", args.initial_roll),
        ("--initial-pitch", args.initial_pitch),
        ("--bounds", args.bounds),
        ("--config", args.config),
    ):
        if value is not None and value != "0":
            parts += [flag, str(value)]
    return " ".join(shlex.quote(p) for p in [*parts, "--out", str(args.out)])


def _print_summary(s: CampaignSummary, info: CampaignInfo, out: Path) -> None:
    med, p90, mx = s.settling_time

    def sec(v: float) -> str:
        return "not settled" if math.isinf(v) else f"{v:.1f} s"

    print(
        f"{s.runs} runs, law {info.law}, {info.duration:g} s each, {info.engine}, "
        f"{info.wall_time:.1f} s wall"
    )
    print(
        f"settled within {info.settle_by:g} s: {s.settled_in_time}/{s.runs} "
        f"({100.0 * s.settled_share:.1f} %); unstable {s.unstable}; failed {s.failed}; "
        f"end-stop contacts {s.end_stop}; actuator at its limit {s.at_force_limit}"
    )
    print(
        f"settling time median/p90/max: {sec(med)} / {sec(p90)} / {sec(mx)}; "
        f"peak |q_m| max {s.qm_peak[2]:.3f} m; final tilt p90 {s.final_tilt[1] * 1e3:.2f} mrad, "
        f"final |q_m - q_m*_true| p90 {s.final_qm_err[1] * 1e3:.1f} mm, "
        f"final arm error p90 {s.final_qr_err[1] * 1e3:.2f} mrad"
    )
    print(f"wrote {out / 'campaign.md'}, {out / 'campaign.csv'} and {out / 'campaign.png'}")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``hil campaign``."""
    p = sub.add_parser(
        "campaign",
        help="many offline runs on perturbed plants and IMUs: settled share, settling times",
    )
    p.add_argument(
        "--runs",
        type=bounded(int, 1, MAX_RUNS),
        default=200,
        help=f"number of perturbed plants, 1..{MAX_RUNS} (200)",
    )
    p.add_argument(
        "--duration",
        type=bounded(float, 0.0, MAX_DURATION_S, lo_open=True),
        default=60.0,
        help=f"simulated seconds per run, {range_text(0.0, MAX_DURATION_S, True)} (60)",
    )
    p.add_argument(
        "--seed",
        type=bounded(int, 0, MAX_SEED),
        default=1,
        help=f"campaign seed, 0..{MAX_SEED}; run i draws from (seed, i) (1)",
    )
    p.add_argument("--law", help="the controller's law (default: the config's controller.law)")
    p.add_argument("--initial-roll", default="0", help="initial roll of every run [rad]")
    p.add_argument("--initial-pitch", default="0", help="initial pitch of every run [rad]")
    p.add_argument(
        "--settle-by",
        type=bounded(float, 0.0, MAX_DURATION_S, lo_open=True),
        default=60.0,
        help="settled counts up to this time [s], capped at the duration (60)",
    )
    p.add_argument(
        "--bounds", metavar="FILE", help="TOML with a [campaign] table of ranges (docs/campaign.md)"
    )
    p.add_argument(
        "--workers",
        type=bounded(int, 1, MAX_WORKERS),
        help=f"local worker processes, 1..{MAX_WORKERS} (default: the CPU count; 1: inline)",
    )
    p.add_argument(
        "--dask", metavar="ADDRESS", help="run on this Dask scheduler, e.g. tcp://127.0.0.1:8786"
    )
    p.add_argument("--config", metavar="FILE", help="TOML configuration (see config/example.toml)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.set_defaults(func=_cmd_campaign)
