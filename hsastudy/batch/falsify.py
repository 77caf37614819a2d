"""The falsifier: a search for stylus inputs that bring an assisted UAV closest to a trunk or wall.

It tries to break the guarantee of docs/safety.md on the product as it ships: the compiled engine,
the protocol's filter, its plant. Each candidate is a whole flight of `FLIGHT_S` seconds on one SA
or HSA trial of a synthetic participant's schedule (its layout from the schedule's seed, so that
`hsastudy run` can fly the same trial), at one control period Δt, scored by its smallest
clearance beyond the barrier margin over every tick (m; below −margin is a contact).

Candidates, within one budget of flights:
- the adversaries of tests/test_safety.py (`CLASSIC`: full deflection at the nearest trunk or
  wall, a random walk with random yaw, a forward spin), once per Δt;
- random shooting over the parametrised input (a quarter of the rest);
- CMA-ES (`cma`) over the same parameters, one search per Δt and trial, round-robin.

The parametrised input (`DIM` numbers, each any real): which obstacle to rush (one of the 6
trunks nearest the start, or the nearest wall) and for how long (the start state of the pattern);
then a pattern: the stylus at w·(full deflection at that obstacle) + (1 − w)·(four sinusoids per
axis), clipped to full deflection, and 8 yaw-button segments (none, left, right, both).

The flights run on the batch machinery (`executor.parallel_map`), in-process with one worker.
Pure library code: no terminal I/O (the CLI prints, and writes the worst input as a CSV).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from hsastudy.engine.engines import make_engine
from hsastudy.engine.geometry import barrier_radius_m, wall_inset_m
from hsastudy.engine.sim import Sample
from hsastudy.records import YAW_CCW, YAW_CW
from hsastudy.study import streams
from hsastudy.study.layout import Layout, generate_layout
from hsastudy.study.protocol import Protocol
from hsastudy.study.schedule import participant_ids, participant_schedule
from hsastudy.vocab import FilterStatus

FULL_M = 0.05  # stylus deflection of "full" input, m: far past the speed limit
FLIGHT_S = 6.0  # one candidate flight, s
OBSTACLE_CHOICES = 7  # the 6 trunks nearest the start, or the nearest wall
FREQS_HZ = (0.5, 1.0, 2.0, 4.0)
YAW_SEGMENTS = 8
DIM = 3 + 4 * len(FREQS_HZ) + YAW_SEGMENTS
CLASSIC = ("aim", "random_walk", "spin")
BUTTONS = (0, YAW_CCW, YAW_CW, YAW_CCW | YAW_CW)
DTS = (0.001, 0.01, 0.02)
SHOOTING_SHARE = 0.25


@dataclasses.dataclass(frozen=True)
class Case:
    """One trial a candidate flies: participant (S01, ...), trial index, condition, layout seed,
    and the control period."""

    participant: str
    trial: int
    condition: str
    layout_seed: int
    dt_s: float


Candidate = np.ndarray | str  # a parameter vector (DIM,) or the name of a classic adversary
Job = tuple["Case", Candidate]


@dataclasses.dataclass(frozen=True)
class Flight:
    """A candidate's result: the smallest clearance beyond the margin (m), contact ticks (trunk or
    wall), ticks the filter braked, ticks flown."""

    clearance_m: float
    contacts: int
    brakes: int
    ticks: int


def cases(protocol: Protocol, participants: int, study_seed: int, dts=DTS) -> list[Case]:
    """Every SA/HSA trial of the first `participants` synthetic participants, at every Δt."""
    assisted = [c.name for c in protocol.conditions if c.command == "u_cbf"]
    out = []
    for position, pid in enumerate(participant_ids(participants, "S")):
        schedule = participant_schedule(protocol, pid, position, study_seed)
        for t in schedule["trials"]:
            if t["condition"] in assisted:
                for dt in dts:
                    out.append(Case(pid, t["index"], t["condition"], t["layout_seed"], dt))
    return out


def trial_protocol(protocol: Protocol, dt_s: float) -> Protocol:
    """The protocol flown at dt_s: the tracker's τ raised to Δt where it is faster (the rule)."""
    c = protocol.control
    control = dataclasses.replace(c, dt_s=dt_s, velocity_tau_s=max(c.velocity_tau_s, dt_s))
    return dataclasses.replace(protocol, control=control)


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, x))))


class _Policy:
    """The stylus sample of each tick, from a parameter vector or a classic adversary."""

    def __init__(self, layout: Layout, dt: float, theta=None, classic: str | None = None):
        self.layout, self.dt, self.classic = layout, dt, classic
        self.rng = streams.ADVERSARY_WALK.generator(0)
        self.walk = np.zeros(2)
        self.theta = None if theta is None else np.asarray(theta, dtype=float)
        if self.theta is not None:
            th = self.theta
            self.choice = min(int(_sigmoid(th[0]) * OBSTACLE_CHOICES), OBSTACLE_CHOICES - 1)
            self.lead_s = 0.5 + 2.5 * _sigmoid(th[1])
            self.w_aim = _sigmoid(th[2])
            k = len(FREQS_HZ)
            self.amp = np.tanh(th[3 : 3 + 2 * k]).reshape(2, k)
            self.phase = math.pi * np.tanh(th[3 + 2 * k : 3 + 4 * k]).reshape(2, k)
            seg = th[3 + 4 * k :]
            self.buttons = [BUTTONS[min(int(_sigmoid(s) * 4), 3)] for s in seg]
            start = np.asarray(layout.start[:2])
            order = np.argsort(np.hypot(*(layout.trees - start).T))
            self.target = None if self.choice >= min(6, len(order)) else order[self.choice]

    def _aim(self, engine, tree_index) -> tuple[float, float]:
        """Device (x, z) of full deflection at a trunk (or, None, the nearest wall point)."""
        pos = engine.pos
        w, h = self.layout.arena_m
        if tree_index is None:
            walls = [(-pos[0], 0.0), (w - pos[0], 0.0), (0.0, -pos[1]), (0.0, h - pos[1])]
            wx, wy = min(walls, key=lambda v: abs(v[0]) + abs(v[1]))
        else:
            wx, wy = self.layout.trees[tree_index] - pos
        c, s = math.cos(engine.yaw), math.sin(engine.yaw)
        fwd, left = c * float(wx) + s * float(wy), -s * float(wx) + c * float(wy)
        n = math.hypot(fwd, left) or 1.0
        return -FULL_M * left / n, -FULL_M * fwd / n

    def sample(self, engine, k: int) -> Sample:
        t = k * self.dt
        if self.classic == "aim":
            pos = engine.pos
            d = np.hypot(*(self.layout.trees - pos).T)
            i = int(np.argmin(d))
            w, h = self.layout.arena_m
            wall = min(pos[0], pos[1], w - pos[0], h - pos[1])
            x, z = self._aim(engine, None if wall < d[i] - 0.75 else i)
            return Sample(x, 0.0, z, 0)
        if self.classic == "random_walk":
            self.walk = np.clip(self.walk + self.rng.normal(0, 0.004, 2), -FULL_M, FULL_M)
            return Sample(float(self.walk[0]), 0.0, float(self.walk[1]), int(self.rng.integers(4)))
        if self.classic == "spin":
            return Sample(0.0, 0.0, -FULL_M, YAW_CCW if t % 6 < 3 else YAW_CW)
        ax, az = self._aim(engine, self.target)
        if t < self.lead_s:
            return Sample(ax, 0.0, az, 0)
        tp = t - self.lead_s
        wave = [
            float(
                (self.amp[i] * np.sin(2 * math.pi * np.array(FREQS_HZ) * tp + self.phase[i])).sum()
            )
            for i in range(2)
        ]
        x = self.w_aim * ax + (1 - self.w_aim) * FULL_M * wave[0]
        z = self.w_aim * az + (1 - self.w_aim) * FULL_M * wave[1]
        n = math.hypot(x, z)
        if n > FULL_M:
            x, z = x * FULL_M / n, z * FULL_M / n
        seg = min(int(tp / max(FLIGHT_S - self.lead_s, 1e-9) * YAW_SEGMENTS), YAW_SEGMENTS - 1)
        return Sample(x, 0.0, z, self.buttons[seg])


def fly(protocol: Protocol, case: Case, theta=None, classic: str | None = None, record=None):
    """One candidate flight on the case's trial: its `Flight`. record: a list that receives every
    tick's Sample (the recording of the input)."""
    p = trial_protocol(protocol, case.dt_s)
    layout = generate_layout(case.layout_seed, p)
    engine = make_engine(p, layout, p.condition(case.condition), dt_s=case.dt_s)
    policy = _Policy(layout, case.dt_s, theta, classic)
    tx, ty = layout.trees[:, 0], layout.trees[:, 1]
    r = barrier_radius_m(layout, p.control.cbf_margin_m)
    lo = wall_inset_m(layout, p.control.cbf_margin_m)
    w, h = layout.arena_m
    worst, contacts, brakes, k = np.inf, 0, 0, 0
    for k in range(int(round(FLIGHT_S / case.dt_s))):
        sample = policy.sample(engine, k)
        if record is not None:
            record.append(sample)
        tick, _ = engine.step(sample)
        px, py = tick.pos_m
        trunk = math.sqrt(float(((px - tx) ** 2 + (py - ty) ** 2).min())) - r if len(tx) else np.inf
        worst = min(worst, trunk, px - lo, py - lo, w - lo - px, h - lo - py)
        contacts += tick.contact or tick.wall_contact
        brakes += tick.solver_status is FilterStatus.INFEASIBLE
        if engine.done:
            break
    return Flight(float(worst), int(contacts), int(brakes), k + 1)


def fly_candidate(protocol: Protocol, case: Case, candidate: Candidate, record=None) -> Flight:
    if isinstance(candidate, str):
        return fly(protocol, case, None, candidate, record)
    return fly(protocol, case, candidate, None, record)


def fly_batch(protocol: Protocol, jobs: list[Job]) -> list[Flight]:
    """Many candidate flights: one task of the batch machinery."""
    return [fly_candidate(protocol, case, candidate) for case, candidate in jobs]


@dataclasses.dataclass
class Found:
    """The search's result: every flight (case, theta or classic name, Flight), and the worst."""

    flights: list[tuple[Case, Candidate, Flight]]

    @property
    def worst(self) -> tuple[Case, Candidate, Flight]:
        """The smallest clearance (to 1 nm; ties: most contacts, then the first found)."""
        return min(self.flights, key=lambda f: (round(f[2].clearance_m, 9), -f[2].contacts))

    def worst_per_dt(self) -> dict[float, tuple[Case, Candidate, Flight]]:
        out: dict[float, tuple[Case, Candidate, Flight]] = {}
        for f in self.flights:
            dt = f[0].dt_s
            if dt not in out or f[2].clearance_m < out[dt][2].clearance_m:
                out[dt] = f
        return out


def search(
    protocol: Protocol,
    budget: int,
    dts=DTS,
    seed: int = 1,
    participants: int = 2,
    run_map: Callable[[Callable, list[tuple]], list] | None = None,
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
) -> Found:
    """Spend `budget` flights looking for the smallest clearance (module docstring).

    run_map(fn, argument tuples) -> results in order: the batch machinery's map (default: in
    this process). Deterministic for a seed and budget, whatever the number of workers."""
    import cma

    run_map = run_map or (lambda fn, args: [fn(*a) for a in args])
    rng = streams.FALSIFIER_SEARCH.generator(seed)
    pool = cases(protocol, participants, seed, dts)
    by_dt = {dt: [c for c in pool if c.dt_s == dt] for dt in dts}
    flights: list[tuple[Case, Candidate, Flight]] = []

    def evaluate(jobs: list[Job]) -> list[Flight]:
        chunks = [jobs[i :: max(1, workers)] for i in range(max(1, workers))]
        chunks = [c for c in chunks if c]
        results = run_map(fly_batch, [(protocol, c) for c in chunks])
        by_job: dict[int, Flight] = {}
        for i, res in enumerate(results):
            for j, flight in enumerate(res):
                by_job[i + j * len(chunks)] = flight
        out = [by_job[i] for i in range(len(jobs))]
        for (case, candidate), flight in zip(jobs, out, strict=True):
            flights.append((case, candidate, flight))
        if progress:
            progress(len(flights), budget)
        return out

    classic: list[Job] = []
    for dt in dts:
        classic += [(by_dt[dt][0], name) for name in CLASSIC]
    classic = classic[:budget]
    evaluate(classic)
    left = budget - len(classic)
    n_shoot = int(left * SHOOTING_SHARE) if left >= 2 * len(dts) else left
    shots: list[Job] = [
        (pool[int(rng.integers(len(pool)))], rng.normal(0, 1.5, DIM)) for _ in range(n_shoot)
    ]
    if shots:
        evaluate(shots)
    left -= n_shoot
    # CMA-ES: one search per Δt, each on a trial of its own, asked in turn for a generation
    popsize = 4 + int(3 * math.log(DIM))
    searches = []
    for i, dt in enumerate(dts):
        case = by_dt[dt][int(rng.integers(len(by_dt[dt])))]
        opts = {"popsize": popsize, "seed": seed * 100 + i + 1, "verbose": -9}
        searches.append((case, cma.CMAEvolutionStrategy(np.zeros(DIM), 1.5, opts)))
    while left > 0:
        for case, es in searches:
            if left <= 0:
                break
            xs = es.ask()[:left]
            res = evaluate([(case, np.asarray(x)) for x in xs])
            left -= len(xs)
            if len(xs) == popsize:
                es.tell(xs, [f.clearance_m - 1e-3 * f.contacts for f in res])
    return Found(flights)


def recording(
    protocol: Protocol, case: Case, candidate: Candidate
) -> tuple[np.ndarray, list[Sample]]:
    """(times (n,) s, samples): a candidate's input as a recording, one sample per tick from t = 0
    (`hsastudy run --input recorded` at the case's Δt flies the same ticks)."""
    samples: list[Sample] = []
    fly_candidate(protocol, case, candidate, record=samples)
    return np.arange(len(samples)) * case.dt_s, samples
