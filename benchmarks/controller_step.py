"""Prints how long one controller update takes (dynamics + law + PFL), per law and per form.

.venv/bin/python benchmarks/controller_step.py [--steps N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from controller.laws import LAW_NAMES
from hil.config import Config
from hil.factory import build_controller


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=5000)
    args = parser.parse_args()
    cfg = Config()
    rng = np.random.default_rng(0)
    states = [(rng.uniform(-0.1, 0.1, 12), rng.normal(scale=0.1, size=12)) for _ in range(64)]
    print(f"controller update, {args.steps} calls each (median / p99 per call, microseconds)")
    for law in LAW_NAMES:
        for com_form in (False, True):
            ctrl = build_controller(cfg, law=law)
            ctrl.use_com_form = com_form
            times = np.empty(args.steps)
            for i in range(args.steps):
                q, v = states[i % len(states)]
                t0 = time.perf_counter()
                ctrl.update(i * 0.005, 0.005, q, v)
                times[i] = time.perf_counter() - t0
            form = "qbar form" if com_form else "q form   "
            print(
                f"  {law:9s} {form}: {np.median(times) * 1e6:7.1f} / "
                f"{np.percentile(times, 99) * 1e6:7.1f} us"
            )


if __name__ == "__main__":
    main()
