"""The input fuzzers of tests/test_fuzz_inputs.py, run for many more examples than the suite runs.

    .venv/bin/python benchmarks/fuzz_inputs.py --examples 2000 [--targets scenario,log.blf,...]
        [--seed N] [--write FILE | --no-write]

Each target (the scenario loader, the signal map, the codec's parser, and every log format through the whole
replay) gets ``--examples`` inputs from the same strategies (random bytes, generated TOML documents, mutated
real files) and the same checks the tests make. It prints, per target, the examples run, the failures found
and the time, and for a failure hypothesis's smallest failing input and the error; it exits 1 if any target
failed. ``--examples`` is per target; .mf4 costs about a second an example (asammdf), so it gets a tenth.
The table goes to docs/figures/fuzz.md (this benchmark's; ``--write FILE`` elsewhere, ``--no-write`` nowhere), with
the date, the machine, its load and the command.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("RERUN_ANALYTICS", "0")

import figure_file  # noqa: E402
import hypothesis  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import tests.test_fuzz_inputs as fz  # noqa: E402


def targets() -> dict[str, tuple[st.SearchStrategy, object, float]]:
    """name -> (strategy, check, share of --examples)."""
    out = {
        "scenario": (fz.scenario_inputs, fz.check_scenario, 1.0),
        "signal_map": (fz.signal_map_inputs, fz.check_signal_map, 1.0),
        "codec": (fz.frames_in, fz.check_codec, 1.0),
    }
    for suffix in fz.LOG_FORMATS:
        out[f"log{suffix}"] = (
            fz.log_inputs(suffix),
            lambda raw, s=suffix: fz.check_log(raw, s),
            0.1 if ".mf4" in suffix else 1.0,
        )
    return out


def run_target(strategy, check, examples: int, seed: int | None) -> tuple[int, str | None]:
    """Run ``check`` on ``examples`` inputs; (inputs run, the failure's text or None)."""
    count = 0

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
        report_multiple_bugs=False,
    )
    @given(strategy)
    def fuzz(value):
        nonlocal count
        count += 1
        check(value)

    if seed is not None:
        fuzz = hypothesis.seed(seed)(fuzz)
    try:
        fuzz()
    except Exception as e:  # noqa: BLE001 - every failure is reported, the next target still runs
        text = "".join(traceback.format_exception(e)[-12:])
        return count, "\n".join(line if len(line) <= 400 else line[:400] + " ..." for line in text.splitlines())
    return count, None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=1000, help="inputs per target (default: 1000)")
    ap.add_argument("--targets", default=None, help="comma-separated targets (default: all)")
    ap.add_argument("--seed", type=int, default=None, help="a fixed seed, to repeat a run")
    figure_file.add_write_argument(ap, "fuzz.md")
    args = ap.parse_args()
    load_at_start = figure_file.load()
    logging.disable(logging.WARNING)  # python-can's readers log every line they skip; the checks judge them
    every = targets()
    chosen = args.targets.split(",") if args.targets else list(every)
    if unknown := [t for t in chosen if t not in every]:
        ap.error(f"no target {', '.join(unknown)}; known: {', '.join(every)}")
    total = failed = 0
    rows = []
    print(f"{'target':<14} {'examples':>9} {'failures':>9} {'s':>7} {'ms/example':>11}")
    for name in chosen:
        strategy, check, share = every[name]
        n = max(1, round(args.examples * share))
        t0 = time.perf_counter()
        ran, failure = run_target(strategy, check, n, args.seed)
        dt = time.perf_counter() - t0
        total += ran
        failed += failure is not None
        print(
            f"{name:<14} {ran:>9} {int(failure is not None):>9} {dt:>7.1f} {1e3 * dt / max(ran, 1):>11.1f}", flush=True
        )
        rows.append(f"| {name} | {ran} | {int(failure is not None)} | {dt:.1f} | {1e3 * dt / max(ran, 1):.1f} |")
        if failure:
            print(failure, file=sys.stderr)
    line = f"{total} examples over {len(chosen)} targets, {failed} target(s) with a failure"
    print(line)
    figure_file.write(
        args.write,
        figure_file.header("Input fuzzing", __file__, ("hypothesis",), load_at_start),
        ["| target | examples | failures | s | ms per example |", "|---|---|---|---|---|", *rows, "", f"{line}."],
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
