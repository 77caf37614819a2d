"""`make bench`: what users wait for, measured (medians over repeats) -> results/bench.json.

    python benchmarks/run.py [--out results/bench.json] [--quick]

Uses hsastudy's public API only (it is not part of the package). Rows: the safety filter's back
ends per tick (exact, OSQP warm, cvxpy per tick if installed), the engine without a log, a
logged 120 s trial, the whole synthetic study, power (4 sizes), `hsastudy --version`'s start-up,
analyze cold/cached, status and verify on 192 logs, a bare 1 kHz pacer (the machine's own late
ticks), the live loop at 1 kHz against the fake device (alone, and with the status console, a
Foxglove client, the participant's view), the view's frame rate, layout generation, and
`hsastudy figures`. Non-finite values are written as null.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path

import numpy as np

from hsastudy.engine import cbf, sim
from hsastudy.inputs.pilot import SyntheticPilot, draw_skill
from hsastudy.inputs.recorded import RecordedInput
from hsastudy.logs.mcaplog import TrialLogWriter
from hsastudy.study.layout import generate_layout
from hsastudy.study.protocol import Protocol, default_protocol_path, load
from hsastudy.vocab import FilterStatus

TARGETS = {
    "filter_exact_median_us": ("<=", 50.0),
    "filter_compiled_median_us": ("<=", 5.0),
    "filter_speedup_vs_osqp": (">=", 50.0),
    "filter_exact_unsolved": ("<=", 0),
    "engine_rtf": (">=", 2000.0),
    "logged_trial_rtf": (">=", 500.0),
    "study_metrics_only_one_core_s": ("<=", 10.0),
    "power_4x100_two_cores_min": ("<=", 10.0),
    "cli_startup_s": ("<=", 0.3),
    "study_wall_s": ("<=", 180.0),
    "analyze_cold_s": ("<=", 3.0),
    "analyze_cached_s": ("<=", 0.3),
    "status_192_s": ("<=", 1.0),
    "verify_192_s": ("<=", 3.0),
    "layouts_192_s": ("<=", 5.0),
    "live_1khz_overrun_pct": ("<", 0.1),
    "live_1khz_p99_ms": ("<=", 0.3),
    "view_fps_1280x720": (">=", 60.0),
    "figures_s": ("<=", 5.0),
}


# The section of run() each target row is measured in (for its load); others: the row's name.
SECTION_OF = {
    "filter_exact_median_us": "filter_dt_0.01",
    "filter_compiled_median_us": "filter_dt_0.01",
    "filter_speedup_vs_osqp": "filter_dt_0.01",
    "filter_exact_unsolved": "filter_dt_0.01",
    "engine_rtf": "engine_compiled_loop",
    "logged_trial_rtf": "logged_trial",
    "study_metrics_only_one_core_s": "study_metrics_only",
    "power_4x100_two_cores_min": "power",
    "cli_startup_s": "cli_startup",
    "view_fps_1280x720": "view",
    "figures_s": "figures",
    "live_1khz_overrun_pct": "live_1khz",
    "live_1khz_p99_ms": "live_1khz",
    **{
        k: "study_and_analyze"
        for k in (
            "study_wall_s",
            "analyze_cold_s",
            "analyze_cached_s",
            "status_192_s",
            "verify_192_s",
        )
    },  # fmt: skip
}


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def recorded_filter_problems(p: Protocol, dt: float, n: int, seed: int = 0):
    """(barriers, pos, vel, u_ref) of n ticks from synthetic SA flights (real states/commands)."""
    problems = []
    k = 0
    while len(problems) < n:
        layout = generate_layout(seed + k, p)
        engine = sim.Engine(p, layout, p.condition("SA"), dt_s=dt)
        pilot = SyntheticPilot(p, layout, draw_skill(p, seed + k), seed + k, dt_s=dt)
        while not engine.done and len(problems) < n:
            sample = pilot.next_sample(engine)
            pos, vel = (engine.px, engine.py), (engine.vx, engine.vy)
            tick, _ = engine.step(sample)
            pilot.feel(tick.force_n)
            problems.append((engine.barriers, pos, vel, tick.u_ref))
        k += 1
    return problems


def bench_filter(p: Protocol, dt: float, n: int, cvxpy_n: int) -> dict:
    problems = recorded_filter_problems(p, dt, n)
    exact_filters, osqp_filters = {}, {}
    rows = {}
    ref = []
    times = []
    for B, pos, vel, u in problems:
        if id(B) not in exact_filters:
            exact_filters[id(B)] = cbf.ExactFilter(B, dt)
        f = exact_filters[id(B)]
        t0 = time.perf_counter_ns()
        r = f(pos, vel, u)
        times.append(time.perf_counter_ns() - t0)
        ref.append(r)
    # exactness of the default against the enumeration of every candidate, on a sample
    err = 0.0
    for (B, pos, vel, u), r in list(zip(problems, ref, strict=True))[:: max(1, n // 500)]:
        ax, ay, b, _ = B.constraints(pos, vel)
        e, _ = cbf.enumerate_halfplanes(np.stack([ax, ay], 1), b, np.asarray(u))
        if e is not None and r.status == FilterStatus.SOLVED:
            err = max(err, math.hypot(e[0] - r.u[0], e[1] - r.u[1]))
    rows["exact"] = _timing_row(times, err, sum(r.status != FilterStatus.SOLVED for r in ref))
    # OSQP as users get it: constraints, warm-started solve, the check, and the exact answer
    # where OSQP did not solve (counted as unsolved).
    times, err, unsolved = [], 0.0, 0
    for (B, pos, vel, u), r in zip(problems, ref, strict=True):
        if id(B) not in osqp_filters:
            osqp_filters[id(B)] = cbf.OsqpFilter(B, dt)
        f = osqp_filters[id(B)]
        t0 = time.perf_counter_ns()
        res = f(pos, vel, u)
        times.append(time.perf_counter_ns() - t0)
        if res.status == FilterStatus.SOLVER_FAILED:
            unsolved += 1
        elif res.status == FilterStatus.SOLVED:
            err = max(err, math.hypot(res.u[0] - r.u[0], res.u[1] - r.u[1]))
    rows["osqp_warm"] = _timing_row(times, err, unsolved)
    rows["cvxpy_per_tick"] = _bench_cvxpy(problems[:cvxpy_n], ref[:cvxpy_n])
    rows["compiled"] = _bench_compiled(problems, ref, dt)
    base = rows["exact"]["median_us"]
    for r in rows.values():
        if r.get("median_us"):
            r["ratio_to_exact"] = r["median_us"] / base
    return {"ticks": len(problems), "dt_s": dt, **rows}


def _bench_compiled(problems, ref, dt: float) -> dict:
    """kernel_filter.exact_filter per tick as the compiled engine calls it, timed one call at a time
    from Python (its median includes numba's dispatch, ~1 µs); also the mean inside one
    compiled loop over the same ticks (what fly_synthetic pays)."""
    from hsastudy.engine import kernel_filter

    prepared = {}
    times, err, unsolved = [], 0.0, 0
    states = []
    for (B, pos, vel, u), r in zip(problems, ref, strict=True):
        if id(B) not in prepared:
            prepared[id(B)] = (*kernel_filter.filter_arrays(B, dt), kernel_filter.scratch(B.count))
        trees, walls, fp, scratch = prepared[id(B)]
        args = (float(pos[0]), float(pos[1]), float(vel[0]), float(vel[1]), float(u[0]),
                float(u[1]), trees, walls, fp, *scratch)  # fmt: skip
        kernel_filter.exact_filter(*args)  # (compiled already: this only warms the caches)
        t0 = time.perf_counter_ns()
        u0, u1, _, _, status = kernel_filter.exact_filter(*args)
        times.append(time.perf_counter_ns() - t0)
        unsolved += status != kernel_filter.SOLVED
        if r.status == FilterStatus.SOLVED:
            err = max(err, math.hypot(u0 - r.u[0], u1 - r.u[1]))
        states.append(args[:6])
    row = _timing_row(times, err, unsolved)
    trees, walls, fp, scratch = next(iter(prepared.values()))
    first = [
        st for (B, *_), st in zip(problems, states, strict=True) if id(B) == id(problems[0][0])
    ]
    batch = np.array(first, dtype=float)
    _loop(batch[:10], trees, walls, fp, *scratch)
    t0 = time.perf_counter_ns()
    _loop(batch, trees, walls, fp, *scratch)
    row["in_compiled_loop_us"] = (time.perf_counter_ns() - t0) / 1000 / len(batch)
    return row


def _loop(states, trees, walls, fp, ax, ay, b, h):
    return _compiled_loop()(states, trees, walls, fp, ax, ay, b, h)


@functools.cache
def _compiled_loop():
    from numba import njit

    from hsastudy.engine import kernel_filter

    @njit
    def loop(states, trees, walls, fp, ax, ay, b, h):
        acc = 0.0
        for i in range(states.shape[0]):
            s = states[i]
            u0, u1, _, _, _ = kernel_filter.exact_filter(s[0], s[1], s[2], s[3], s[4], s[5], trees,
                                                         walls, fp, ax, ay, b, h)  # fmt: skip
            acc += u0 + u1
        return acc

    return loop


def _timing_row(ns: list[int], max_err: float, unsolved: int) -> dict:
    us = np.asarray(ns) / 1000.0
    return {
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_error_mps2": float(max_err),
        "unsolved": int(unsolved),
        "n": len(ns),
    }


def _bench_cvxpy(problems, ref) -> dict:
    try:
        import cvxpy as cp
    except ImportError:
        return {"skipped": "cvxpy is not installed (make bench installs it in .venv-bench)"}
    times, err, unsolved = [], 0.0, 0
    with _quiet_stdout():  # cvxpy's OSQP prints "Polishing not needed" from C
        for (B, pos, vel, u), r in zip(problems, ref, strict=True):
            e, t = _cvxpy_tick(cp, B, pos, vel, u, r)
            times.append(t)
            if e is None:
                unsolved += 1
            else:
                err = max(err, e)
    return _timing_row(times, err, unsolved)


def _cvxpy_tick(cp, B, pos, vel, u, r):
    """One tick the way many research codes do it: a new problem every tick. (error, ns)."""
    ax, ay, b, _ = B.constraints(pos, vel)
    A = np.stack([ax, ay], 1)
    t0 = time.perf_counter_ns()
    x = cp.Variable(2)
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(x - np.asarray(u))), [A @ x >= b])
    try:
        prob.solve()
    except cp.error.SolverError:
        pass
    ns = time.perf_counter_ns() - t0
    if x.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
        return None, ns
    return math.hypot(x.value[0] - r.u[0], x.value[1] - r.u[1]), ns


@contextmanager
def _quiet_stdout():
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as devnull:
        os.dup2(devnull.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


def _walk_samples(n: int, dt: float, seed: int = 1):
    rng = np.random.default_rng(seed)
    xz = np.zeros(2)
    out = []
    for _ in range(n):
        xz = np.clip(xz + rng.normal(0, 0.0015, 2), -0.025, 0.025)
        out.append(sim.Sample(float(xz[0]), 0.0, float(xz[1]) - 0.012, 0))
    return out


def bench_engine(p: Protocol, repeats: int, log: bool) -> dict:
    """120 s under SA with a random-walk stylus (never crashes, never finishes early)."""
    layout = generate_layout(3, p)
    dt = p.control.dt_s
    n = round(120.0 / dt)
    samples = _walk_samples(n, dt)
    times = np.arange(n) * dt
    tmp = Path(tempfile.mkdtemp())
    ticks_done = []

    def run():
        engine = sim.Engine(p, layout, p.condition("SA"))
        source = RecordedInput(times, samples, dt, {"script": "random walk"})
        if log:
            header = {"layout": layout.to_dict(), "software_version": "bench"}
            with TrialLogWriter(tmp / "t.mcap", header, dt) as writer:
                sim.fly(engine, source, (writer,))
        else:
            sim.fly(engine, source)
        ticks_done.append(engine.tick_index)

    wall = _median_time(run, repeats)
    shutil.rmtree(tmp)
    k = ticks_done[-1]
    return {"ticks": k, "wall_s": wall, "ticks_per_s": k / wall, "rtf": k * dt / wall}


def bench_compiled_trial(p: Protocol, repeats: int) -> dict:
    """The compiled engine without a log: synthetic trials flown in one compiled loop
    (`simulate.fly_trial`), timed over the flight alone (its layout and route come first)."""
    from hsastudy.engine import kernel_pilot

    ticks, walls = 0, []
    layouts = [generate_layout(s, p) for s in range(4)]
    for _ in range(repeats):
        t_all = 0.0
        n_all = 0
        for k, layout in enumerate(layouts):
            skill = draw_skill(p, k)
            for cond in p.condition_names:
                engine = sim.Engine(p, layout, p.condition(cond))
                pilot = SyntheticPilot(p, layout, skill, k)
                t0 = time.perf_counter()
                _, _, flown = kernel_pilot.fly_synthetic(
                    engine.state, engine.params, engine.trees, engine.walls, engine.targets,
                    engine.insp, pilot.state, pilot.params, pilot.ring, pilot.leg_target,
                    pilot.leg_start, pilot.leg_points, pilot.rng, float(layout.start[0]),
                    float(layout.start[1]), 0.75,
                )  # fmt: skip
                t_all += time.perf_counter() - t0
                n_all += flown
        walls.append(t_all)
        ticks = n_all
    wall = statistics.median(walls)
    return {"ticks": ticks, "wall_s": wall, "us_per_tick": wall / ticks * 1e6,
            "rtf": ticks * p.control.dt_s / wall}  # fmt: skip


def bench_metrics_only_study(p: Protocol, repeats: int) -> dict:
    """A whole synthetic study (12 x 16 trials) without logs, on one core."""
    from hsastudy.batch.simulate import fly_study

    fly_study(p, 1, 1)  # (the kernels loaded)
    wall = _median_time(lambda: fly_study(p, 12, 2021), repeats)
    return {"participants": 12, "trials": 192, "wall_s": wall}


def bench_power(p: Protocol, studies: int = 10, sizes=(8, 12, 16, 24), small: int = 3) -> dict:
    """`hsastudy power` on a local cluster of 2 workers, run twice: `small` and `studies`
    studies per size of the goal's sizes (the goal: 100 each). The 4 x 100 figure is the line
    through the two walls (a fixed part, paid once: the cluster and its workers starting, the
    table and figure at the end; and a part per study of each size), so the fixed part is not
    scaled with the studies; where noise makes the fixed part negative, the larger run's wall
    scaled by its studies (which errs high). `scaled_4x100_min` is that plain scaling.
    `python benchmarks/run.py --power-full` measures the 4 x 100 itself."""
    from hsastudy.batch.power import run_power

    def timed(k: int) -> tuple[float, float]:
        tmp = Path(tempfile.mkdtemp())
        t0, cpu0 = time.perf_counter(), os.times()
        run_power(p, list(sizes), k, tmp, workers=2)
        wall, cpu1 = time.perf_counter() - t0, os.times()
        shutil.rmtree(tmp)
        return wall, (cpu1.children_user + cpu1.children_system) - (
            cpu0.children_user + cpu0.children_system
        )

    goal = 100
    small = min(small, studies - 1)
    small_wall, _ = timed(small) if small > 0 else (0.0, 0.0)
    wall, cpu = timed(studies)
    per_study = (wall - small_wall) / (studies - small)  # s per study of each size
    fixed = small_wall - per_study * small
    if fixed < 0:
        fixed, per_study = 0.0, wall / studies
    return {
        "sizes": list(sizes),
        "studies_per_size": studies,
        "wall_s": wall,
        "small_run": {"studies_per_size": small, "wall_s": small_wall},
        "fixed_s": fixed,
        "per_study_of_each_size_s": per_study,
        "studies_per_min": studies * len(sizes) / wall * 60,
        "studies_per_min_per_core": len(sizes) / per_study * 60 / 2,
        "workers_cpu_s": cpu,
        "estimated_4x100_min": wall / 60 if studies == goal else (fixed + per_study * goal) / 60,
        "scaled_4x100_min": wall / studies * goal / 60,
        "note": "the full 4 x 100"
        if studies == goal
        else f"the line through {small} and {studies} studies per size, at {goal}",
    }


def bench_cli_startup(repeats: int = 7) -> dict:
    """Wall time of `hsastudy --version` (a fresh interpreter each time) against `python -c
    pass`, medians."""
    import subprocess

    exe = Path(sys.executable).with_name("hsastudy")

    def wall(args) -> float:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            subprocess.run(args, capture_output=True, check=True)
            times.append(time.perf_counter() - t0)
        return statistics.median(times)

    version, bare = wall([str(exe), "--version"]), wall([sys.executable, "-c", "pass"])
    return {"version_s": version, "python_pass_s": bare, "ratio": version / bare}


def bench_layouts(p: Protocol, repeats: int) -> float:
    from hsastudy.study.schedule import layout_seed, participant_ids

    seeds = [layout_seed(7, pid, t) for pid in participant_ids(12) for t in range(1, 17)]
    return _median_time(lambda: [generate_layout(s, p) for s in seeds], repeats)


def bench_study_and_analyze(p: Protocol, repeats: int) -> dict:
    """The whole synthetic study flown with logs (12 x 16 trials), then on its 192 logs:
    `analyse` cold (no index) and cached (3 more runs, nothing changed), and `hsastudy status`
    and `hsastudy verify` as a lab runs them (a fresh process each, start-up included;
    medians of 3)."""
    from hsastudy.analysis.analyze import analyse
    from hsastudy.demo import run_synthetic_study

    walls, colds, cached, status, verify = [], [], [], [], []
    exe = str(Path(sys.executable).with_name("hsastudy"))
    for _ in range(repeats):
        tmp = Path(tempfile.mkdtemp())
        t0 = time.perf_counter()
        run_synthetic_study(p, tmp / "participants", 12)
        walls.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        analyse(tmp / "participants", tmp / "out", list(p.condition_names))
        colds.append(time.perf_counter() - t0)
        for _ in range(3):
            t0 = time.perf_counter()
            analyse(tmp / "participants", tmp / "out", list(p.condition_names))
            cached.append(time.perf_counter() - t0)
        for command, times in (("status", status), ("verify", verify)):
            args = [exe, command, "--root", str(tmp / "participants")]
            times.append(_median_time(lambda a=args: _run_quietly(a), 3))
        shutil.rmtree(tmp)
    return {
        "study_wall_s": statistics.median(walls),
        "analyze_cold_s": statistics.median(colds),
        "analyze_cached_s": statistics.median(cached),
        "status_192_s": statistics.median(status),
        "verify_192_s": statistics.median(verify),
        "study_repeats": repeats,
    }


def _run_quietly(args: list[str]) -> None:
    import subprocess

    subprocess.run(args, check=True, capture_output=True)


def bench_figures(p: Protocol, repeats: int) -> dict:
    """`hsastudy figures` as a lab runs it (a fresh process: start-up, reading the analysis,
    the five groups with their panels, the report) on a whole synthetic study analysed once."""
    import subprocess

    from hsastudy.demo import run_demo

    tmp = Path(tempfile.mkdtemp())
    try:
        run_demo(p, tmp, 12)
        command = [str(Path(sys.executable).parent / "hsastudy"), "figures",
                   "--root", str(tmp / "participants"), "--out", str(tmp)]  # fmt: skip
        walls = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            subprocess.run(command, check=True, capture_output=True)
            walls.append(time.perf_counter() - t0)
    finally:
        shutil.rmtree(tmp)
    return {"figures_s": statistics.median(walls), "runs_s": walls}


def _steal_ticks() -> list[int]:
    """Per CPU, the time (USER_HZ ticks, 10 ms) the hypervisor ran something else while this
    virtual machine's CPU wanted to run (/proc/stat's steal): on our 2-core VM the live loop's
    late wake-ups followed it, with nothing of ours in the loop (a bare 1 kHz Deadline loop
    under SCHED_FIFO: 3 late ticks of 15,000 with 3-4 ticks of steal, 39 with 7-8). Empty
    where /proc/stat is missing."""
    try:
        with open("/proc/stat") as f:
            return [int(line.split()[8]) for line in f if line.startswith("cpu") and line[3] != " "]
    except (OSError, IndexError, ValueError):
        return []


def _spin() -> None:
    while True:
        pass


def _free_port() -> int:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _foxglove_client(url: str, seconds: float):
    """The independent TypeScript Foxglove client (tests/interop), counting what it receives;
    None where node or its packages are missing."""
    import subprocess

    interop = Path(__file__).resolve().parent.parent / "tests" / "interop"
    if shutil.which("node") is None:
        return None
    if not (interop / "node_modules" / "@foxglove" / "ws-protocol").exists():
        if shutil.which("npm") is None:
            return None
        subprocess.run(["npm", "ci", "--no-audit", "--no-fund"], cwd=interop,
                       capture_output=True, timeout=300)  # fmt: skip
    return subprocess.Popen(
        ["node", "foxglove_client.cjs", url, str(seconds), "--count"],
        cwd=interop,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )


def bench_live(
    p: Protocol,
    rate_hz: float = 1000.0,
    seconds: float = 30.0,
    console: bool = False,
    foxglove: bool = False,
    view: bool = False,
) -> dict:
    """Overruns and tick latency of the live loop at rate_hz against the fake device (in its own
    process), with another process keeping the second core busy; console: with the operator's
    status panel drawn (into /dev/null) by its process; foxglove: serving the trial to a
    connected Foxglove client (the TypeScript one, subscribed to every topic); view: with the
    participant's window open (its process, SDL's offscreen driver unless a display is set)."""
    import multiprocessing

    from hsastudy.inputs.live import LiveInput
    from hsastudy.inputs.live.fake import run_fake_device

    ctx = multiprocessing.get_context("spawn")
    port = _free_port()
    fake = ctx.Process(
        target=run_fake_device, args=("127.0.0.1", port, rate_hz, seconds + 5.0), daemon=True
    )
    busy = ctx.Process(target=_spin, daemon=True)
    src = LiveInput(f"udp://127.0.0.1:{port}", 1.0 / rate_hz, p.live.device_timeout_s)
    layout = generate_layout(1, p)
    # The trial lasts `seconds`: a time-out that long (the pilot-free stylus never finishes).
    timed = dataclasses.replace(p, trial=dataclasses.replace(p.trial, timeout_s=seconds))
    engine = sim.Engine(timed, layout, p.condition("HSA"), dt_s=1.0 / rate_hz)
    record = {"participant": "P00", "trial": 1, "block": 1, "condition": "HSA", "attempt": 1,
              "layout": layout.to_dict(), "input": src.describe()}  # fmt: skip
    watchers, client, received, window = [], None, None, None
    try:
        if console or view:
            from hsastudy.board import TrialBoard

            board = TrialBoard(src.stats_counters)
            watchers.append(board)
        if console:
            from hsastudy.cli.console import OperatorConsole

            board.readers.append(OperatorConsole(board.board, 1, seconds, devnull=True))
        if view:
            from hsastudy.view.camera import Camera
            from hsastudy.view.window import ParticipantView

            window = ParticipantView(board.board, Camera.from_protocol(p), p.view.fps)
            board.readers.append(window)
            time.sleep(3.0)  # its window open and its kernels loaded before the trial
        if foxglove:
            from hsastudy.logs.livestream import LiveStream

            stream = LiveStream("127.0.0.1", 0)
            watchers.append(stream)
            client = _foxglove_client(stream.url, seconds + 20.0)
            if client is None:
                return {"skipped": "node or tests/interop packages missing: no Foxglove client"}
            deadline = time.perf_counter() + 20.0
            while not stream.has_subscribers("/hsa/tick") and time.perf_counter() < deadline:
                time.sleep(0.05)
        fake.start()
        busy.start()
        steal0 = _steal_ticks()
        deadline = time.perf_counter() + 10.0
        while src.last is None and time.perf_counter() < deadline:  # the device is up
            src.poll()
            time.sleep(0.01)
        src.restart()
        start_ns = time.time_ns()
        sinks = [w.begin(record, engine.dt, start_ns) for w in watchers]
        with src.pacing():
            sim.fly(engine, src, sinks)
        view_fps = window.frames_per_second() if window is not None else None
    finally:
        for proc in (fake, busy):
            if proc.pid is not None:
                proc.terminate()
                proc.join(timeout=2)
        for w in watchers:
            w.close()
        if client is not None:
            client.terminate()
            received = json.loads(client.communicate(timeout=10)[0] or "{}").get("counts")
        src.close()
    out = {"rate_hz": rate_hz, "seconds": seconds, "busy_second_core": True,
           "console": console, "foxglove": foxglove, **src.stats.summary()}  # fmt: skip
    out["steal_ms_per_cpu"] = [10 * (b - a) for a, b in zip(steal0, _steal_ticks(), strict=True)]
    if received is not None:
        out["foxglove_ticks_received"] = received.get("/hsa/tick", 0)
    if view:
        out["view_fps"] = view_fps
    return out


def bench_live_baseline(rate_hz: float = 1000.0, seconds: float = 30.0) -> dict:
    """The machine's own share of late ticks: a bare 1 kHz Deadline loop (no engine, no
    socket, nothing of hsastudy's but the pacer), paced as the live loop is (`realtime`:
    SCHED_FIFO where permitted, GC off, 1 ns timer slack), the other core kept busy. A tick is
    late when it wakes more than a period after its deadline (what makes the live loop
    overrun); with the steal of each CPU over the run."""
    import multiprocessing

    from hsastudy.inputs.deadline import Deadline
    from hsastudy.inputs.live.source import SPIN_S, realtime

    busy = multiprocessing.get_context("spawn").Process(target=_spin, daemon=True)
    busy.start()
    period = 1.0 / rate_hz
    n = round(seconds * rate_hz)
    late = np.empty(n)
    try:
        time.sleep(1.0)  # (the spinner running)
        steal0 = _steal_ticks()
        clock = Deadline(period, SPIN_S)
        with realtime():
            for k in range(n):
                clock.wait()
                late[k] = time.perf_counter() - clock.due
        steal = [10 * (b - a) for a, b in zip(steal0, _steal_ticks(), strict=True)]
    finally:
        busy.terminate()
        busy.join(timeout=2)
    return {"rate_hz": rate_hz, "ticks": n, "late_pct": float(100.0 * (late > period).mean()),
            "p99_late_ms": float(np.percentile(late, 99) * 1e3),
            "max_late_ms": float(late.max() * 1e3), "steal_ms_per_cpu": steal}  # fmt: skip


LIVE_SETUPS = {"neither": {}, "console": {"console": True}, "foxglove": {"foxglove": True},
               "both": {"console": True, "foxglove": True}, "view": {"view": True}}  # fmt: skip


def bench_live_operator(p: Protocol, seconds: float, rounds: int) -> dict:
    """The live 1 kHz loop without and with the operator's side and the participant's view,
    interleaved (neither, console, Foxglove, both, view; `rounds` times) so a noisy machine
    weighs on all alike: medians per setup."""
    runs: dict[str, list[dict]] = {k: [] for k in LIVE_SETUPS}
    for _ in range(rounds):
        for name, kw in LIVE_SETUPS.items():
            runs[name].append(bench_live(p, seconds=seconds, **kw))
    out = {}
    for name, rs in runs.items():
        if any("skipped" in r for r in rs):
            out[name] = {"skipped": rs[0].get("skipped", "")}
            continue
        out[name] = {
            "overrun_pct_median": statistics.median(r["overrun_pct"] for r in rs),
            "p99_tick_ms_median": statistics.median(r["p99_tick_ms"] for r in rs),
            "overrun_pct_runs": [r["overrun_pct"] for r in rs],
            "p99_tick_ms_runs": [r["p99_tick_ms"] for r in rs],
        }
        for key in ("foxglove_ticks_received", "view_fps"):
            if key in rs[0]:
                out[name][key] = [r[key] for r in rs]
    out["seconds"], out["rounds"] = seconds, rounds
    return out


def bench_view(p: Protocol, frames: int = 200) -> dict:
    """Frames per second of the participant's view at the protocol's size (1280 x 720):
    the picture alone (camera.render), and the whole window frame (render, blit, flip) on
    SDL's offscreen driver, along a flight through a layout."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    from hsastudy.view.camera import Camera, render
    from hsastudy.view.camera import warm_up as warm_camera
    from hsastudy.view.window import Window

    camera = Camera.from_protocol(p)
    layout = generate_layout(3, p)
    x0, y0, _ = layout.start
    poses = [(x0 + 0.02 * k, y0 + 0.5 * math.sin(0.05 * k), 0.01 * k) for k in range(frames)]
    warm_camera()
    buf = np.empty((camera.width_px, camera.height_px, 3), np.uint8)
    times = []
    for pose in poses:
        t0 = time.perf_counter()
        render(camera, layout, *pose, (), out=buf)
        times.append(time.perf_counter() - t0)
    window = Window(camera)
    frame_times = []
    try:
        for pose in poses:
            t0 = time.perf_counter()
            window.draw(layout, pose, (), corner="targets 0/4")
            frame_times.append(time.perf_counter() - t0)
    finally:
        window.close()
    render_ms = statistics.median(times) * 1e3
    frame_ms = statistics.median(frame_times) * 1e3
    return {"size": [camera.width_px, camera.height_px], "frames": frames,
            "render_median_ms": render_ms, "render_fps": 1e3 / render_ms,
            "window_frame_median_ms": frame_ms, "window_fps": 1e3 / frame_ms,
            "driver": os.environ["SDL_VIDEODRIVER"]}  # fmt: skip


def versions() -> dict:
    out = {"python": platform.python_version()}
    for name in ("numpy", "scipy", "osqp", "mcap", "pandas", "pingouin", "matplotlib", "cvxpy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def run(quick: bool = False, power_full: bool = False) -> dict:
    p = load(default_protocol_path())
    reps = 1 if quick else 3
    n = 2_000 if quick else 10_000
    results = {
        "machine": {"cores": os.cpu_count(), "platform": platform.platform()},
        "versions": versions(),
    }
    loads: dict[str, float] = {}  # the 1-minute load average as each section began

    def section(name: str, value):
        """Run value() with the load noted (the machine may be shared: read rows with it)."""
        loads[name] = os.getloadavg()[0]
        results[name] = value()

    section("filter_dt_0.01", lambda: bench_filter(p, 0.01, n, 100 if quick else 500))
    section("filter_dt_0.001", lambda: bench_filter(p, 0.001, n, 100 if quick else 500))
    section("engine", lambda: bench_engine(p, reps, log=False))
    section("engine_compiled_loop", lambda: bench_compiled_trial(p, reps))
    section("logged_trial", lambda: bench_engine(p, reps, log=True))
    section("layouts_192_s", lambda: bench_layouts(p, reps))
    section("study_metrics_only", lambda: bench_metrics_only_study(p, reps))
    section(
        "power",
        lambda: bench_power(
            p,
            100 if power_full else 3 if quick else 10,
            small=0 if power_full else 1 if quick else 3,
        ),  # fmt: skip
    )
    section("cli_startup", bench_cli_startup)
    section("study_and_analyze", lambda: bench_study_and_analyze(p, 1))
    results.update(results["study_and_analyze"])
    section("live_baseline", lambda: bench_live_baseline(seconds=10.0 if quick else 30.0))
    section("live_1khz", lambda: bench_live(p, seconds=10.0 if quick else 30.0))
    section("view", lambda: bench_view(p, 50 if quick else 300))
    section("figures", lambda: bench_figures(p, 1 if quick else 3))
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # (the live view's window, offscreen)
    section(
        "live_operator", lambda: bench_live_operator(p, 5.0 if quick else 20.0, 1 if quick else 2)
    )
    results["load_1min"] = {**loads, "end": os.getloadavg()[0]}
    f = results["filter_dt_0.01"]
    headline = {
        "filter_exact_median_us": f["exact"]["median_us"],
        "filter_compiled_median_us": f["compiled"]["median_us"],
        "filter_speedup_vs_osqp": f["osqp_warm"]["median_us"] / f["compiled"]["median_us"],
        "filter_exact_unsolved": f["exact"]["unsolved"] + f["compiled"]["unsolved"],
        "engine_rtf": results["engine_compiled_loop"]["rtf"],
        "logged_trial_rtf": results["logged_trial"]["rtf"],
        "study_metrics_only_one_core_s": results["study_metrics_only"]["wall_s"],
        "power_4x100_two_cores_min": results["power"]["estimated_4x100_min"],
        "cli_startup_s": results["cli_startup"]["version_s"],
        "study_wall_s": results["study_wall_s"],
        "analyze_cold_s": results["analyze_cold_s"],
        "analyze_cached_s": results["analyze_cached_s"],
        "status_192_s": results["status_192_s"],
        "verify_192_s": results["verify_192_s"],
        "layouts_192_s": results["layouts_192_s"],
    }
    headline["view_fps_1280x720"] = results["view"]["window_fps"]
    headline["figures_s"] = results["figures"]["figures_s"]
    live = results["live_1khz"]
    if "overrun_pct" in live:
        headline["live_1khz_overrun_pct"] = live["overrun_pct"]
        headline["live_1khz_p99_ms"] = live["p99_tick_ms"]
    results["targets"] = {
        k: {
            "value": v,
            "target": f"{TARGETS[k][0]} {TARGETS[k][1]}",
            "met": _meets(v, *TARGETS[k]),
            "load_1min": loads[SECTION_OF.get(k, k)],
        }  # fmt: skip
        for k, v in headline.items()
    }
    return results


def _finite(o):
    """The results with every non-finite float as None (JSON has no NaN)."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def _meets(value, op, target) -> bool:
    return {"<=": value <= target, ">=": value >= target, "<": value < target}[op]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/bench.json"))
    ap.add_argument("--quick", action="store_true", help="fewer ticks and repeats")
    ap.add_argument("--power-full", action="store_true", help="power: the full 4 x 100 studies")
    args = ap.parse_args(argv)
    from rich.console import Console
    from rich.table import Table

    results = run(args.quick, args.power_full)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(_finite(results), indent=2, allow_nan=False))
    con = Console()
    for dt in ("0.01", "0.001"):
        f = results[f"filter_dt_{dt}"]
        t = Table(
            "back end",
            "median µs",
            "p99 µs",
            "max error (m/s²)",
            "unsolved",
            "× exact",
            title=f"safety filter, {f['ticks']} recorded ticks, Δt = {dt} s",
        )
        for name in ("exact", "compiled", "osqp_warm", "cvxpy_per_tick"):
            r = f[name]
            if "skipped" in r:
                t.add_row(name, r["skipped"], "", "", "", "")
                continue
            t.add_row(
                name,
                f"{r['median_us']:.1f}",
                f"{r['p99_us']:.1f}",
                f"{r['max_error_mps2']:.2e}",
                f"{r['unsolved']} / {r['n']}",
                f"{r.get('ratio_to_exact', 1):.3g}",
            )
        con.print(t)
    t = Table("what", "value", "target", "met", "load", title="targets (this machine)")
    for k, v in results["targets"].items():
        met = "yes" if v["met"] else "[red]no[/]"
        t.add_row(k, f"{v['value']:.4g}", v["target"], met, f"{v['load_1min']:.1f}")
    con.print(t)
    e, c = results["engine"], results["engine_compiled_loop"]
    con.print(
        f"engine without a log: {c['us_per_tick']:.2f} µs a tick in the compiled loop (pilot "
        f"included), real-time factor {c['rtf']:.0f}; through sim.fly one tick at a time: "
        f"{e['ticks_per_s']:.0f} ticks/s, real-time factor {e['rtf']:.0f} (Δt = 0.01 s)"
    )
    pw = results["power"]
    con.print(
        f"power: {pw['studies_per_min']:.1f} studies/min ({pw['sizes']}, 2 workers); "
        f"4 sizes x 100 studies ≈ {pw['estimated_4x100_min']:.1f} min ({pw['fixed_s']:.0f} s "
        f"fixed + {pw['per_study_of_each_size_s']:.2f} s per study of each size; "
        f"{pw['studies_per_min_per_core']:.1f} studies/min/core)"
    )
    cs = results["cli_startup"]
    con.print(f"hsastudy --version: {cs['version_s']:.3f} s ({cs['ratio']:.1f}x python -c pass)")
    con.print(f"live 1 kHz: {results['live_1khz']}")
    con.print(f"a bare 1 kHz pacer, the same machine: {results['live_baseline']}")
    v = results["view"]
    con.print(
        f"participant view {v['size'][0]}x{v['size'][1]}: picture {v['render_median_ms']:.1f} ms "
        f"({v['render_fps']:.0f} fps), window frame {v['window_frame_median_ms']:.1f} ms "
        f"({v['window_fps']:.0f} fps, SDL {v['driver']})"
    )
    t = Table("live 1 kHz with", "overruns % (median)", "p99 tick ms (median)", "runs",
              title="the operator's side (interleaved)")  # fmt: skip
    for name in LIVE_SETUPS:
        r = results["live_operator"][name]
        if "skipped" in r:
            t.add_row(name, r["skipped"], "", "")
            continue
        pairs = zip(r["overrun_pct_runs"], r["p99_tick_ms_runs"], strict=True)
        runs = ", ".join(f"{a:.3f}/{b:.3f}" for a, b in pairs)
        t.add_row(name, f"{r['overrun_pct_median']:.3f}", f"{r['p99_tick_ms_median']:.3f}", runs)
    con.print(t)
    con.print(f"wrote {args.out} ({os.cpu_count()} cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
