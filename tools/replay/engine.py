"""Replay a recorded CAN log through the ECU's observer (and, in shadow, its controller), chunk by chunk.

For each chunk of frames (``tools.replay.logfile.Frames``): pick the wheel-speed and brake-pressure frames, drop
those with the wrong length (and, on the absim DBC, those failing the E2E check), decode them in bulk
(``dbc.bulk``), put each wheel-speed sample on the time base, drop samples that go back in time, flag gaps,
hold the newest brake pressure in file order as the input over each interval, and run the compiled observer
(``tools.replay.kernel``) carrying its state on from the chunk before. Nothing of the log is kept in memory
but the chunk.

Decisions (README, "Replay"):
- Time base. On the absim DBC the samples are placed by their Tick signal (tick x the ECU tick), as the ECU
  itself does: a lockstep run's frames carry wall-clock timestamps that have nothing to do with simulated
  time. Any other DBC uses the frames' timestamps. ``time_base`` overrides either.
- The observer's input over the interval that ends at a sample is the newest brake-pressure frame before
  that sample in the file: in an absim log that is the command the ECU sent after the sample before.
- A silence of wheel speed longer than ``max_gap`` powers the observer up again from the wheel speed, as
  the ECU does; shorter gaps are integrated through (implicit Euler is stable at any step) and reported
  when longer than three cycle times.
- The shadow is the chosen firmware's whole ECU tick (``ecu.firmware.ecu_tick``, compiled with the firmware
  bound into it) per sample, on the sample's wheel speed and dt, with the logged brake pressure as the command
  in force: on a foreign log the measured brake pressure also stands in for the driver's demand, which caps
  the command. The paper's firmware runs its own observer in it, without fused multiply-adds, as the ECU.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from cantools.database.can import Database

from dbc import bulk
from dbc.base.errors import ConfigError, LogError
from dbc.messages import MESSAGES, TICK_MODULUS
from ecu.firmware import EO_MODE, EO_PB_CMD, EO_PB_CONTROL, ES_PB_CMD, ES_STARTED, FirmwareKernel, ecu_tick
from ecu.firmwares.observer_smc import ObserverSmc
from ecu.interface import I_DRIVER_PB, I_DT, I_OMEGA, I_TICK, Firmware
from ecu.supervisor import SupervisorLimits
from tools.replay.kernel import COLUMNS, run_observer
from tools.replay.logfile import EXTENDED, Frames, LogFile, Problems, can_id_of
from tools.replay.signalmap import Channel, SignalMap

TIME_BASES = ("auto", "tick", "stamps")
#: the longest wheel-speed silence ``max_gap`` may integrate through [s]: 1e5 observer substeps at the default
#: max_substep, milliseconds; a longer one (an infinite max_gap and a log with hours between frames) would
#: take the observer hours of substeps
MAX_GAP_S = 10.0
#: per-sample columns of a replay, in the table's order
SAMPLE_COLUMNS = ("t", "log_time", "loc", "omega_meas", "pb", *COLUMNS)
#: the shadow's columns beside the firmware's signals that the observer's columns do not already hold
SHADOW_TAIL = ("pb_control", "pb_shadow", "mode_shadow")


def shadow_columns(fw: Firmware) -> tuple[str, ...]:
    """The columns the shadow of firmware ``fw`` adds to a replay."""
    return (*(s for s in fw.SIGNALS if s not in COLUMNS), *SHADOW_TAIL)


def shadow_loop(st, es, inp, dt, omega, restart, driver, u, p_ecu, p, sig, eo, sig_rows, tail) -> None:
    """The ECU's tick per sample (``ecu_tick``, the firmware bound into it): dt [s], wheel speed omega [rad/s],
    restart (power up again), the driver's demand [Pa] and the logged pressure u [Pa] in force over the interval
    before each sample. The firmware's signals go into ``sig_rows`` (signal, sample), its command, the command
    sent and the mode into ``tail`` (3, sample)."""
    n_sig = sig.shape[0]
    for k in range(omega.shape[0]):
        if restart[k]:
            es[ES_STARTED] = 0.0
        inp[I_TICK], inp[I_DT], inp[I_OMEGA], inp[I_DRIVER_PB] = k, dt[k], omega[k], driver[k]
        es[ES_PB_CMD] = u[k]
        ecu_tick(st, es, inp, True, True, True, p_ecu, p, sig, eo)
        for i in range(n_sig):
            sig_rows[i, k] = sig[i]
        tail[0, k], tail[1, k], tail[2, k] = eo[EO_PB_CONTROL], eo[EO_PB_CMD], eo[EO_MODE]


#: the ECU's logged status (absim DBC) next to the replayed estimate at the same sample
STATUS_SIGNALS = {
    "VehicleSpeedEst": "v_hat",
    "RoadConditionEst": "theta_hat",
    "TargetSlip": "s_hat",
    "SlipEst": "slip_hat",
    "SlidingSurface": "sigma",
}


@dataclass(frozen=True)
class ReplayOptions:
    time_base: str = "auto"  #: auto, tick or stamps (module docstring)
    channel: str | None = None  #: replay only frames logged on this channel (as the log names it)
    max_gap: float = 0.2  #: a wheel-speed silence longer than this [s] restarts the observer
    shadow: bool = False  #: also run the controller on the estimates
    limits: SupervisorLimits = field(default_factory=SupervisorLimits)

    def __post_init__(self) -> None:
        if self.time_base not in TIME_BASES:
            raise ConfigError(f"time base must be one of {', '.join(TIME_BASES)}, got {self.time_base!r}")
        if not 0 < self.max_gap <= MAX_GAP_S:
            raise ConfigError(f"max gap must be positive and at most {MAX_GAP_S:g} s, got {self.max_gap}")


@dataclass
class _Stream:
    """What carries over between chunks for one message."""

    channel: Channel
    counter: int = -1  #: last alive counter (E2E messages)
    tick: int = -1  #: last unwrapped tick


class _Prepared(NamedTuple):
    """A chunk decoded into wheel-speed samples, waiting for the observer."""

    frames: Frames
    w_rows: np.ndarray  #: the rows of the samples' frames
    omega: np.ndarray  #: wheel speed [rad/s]
    u: np.ndarray  #: brake pressure held over the interval before each sample [Pa]
    dt: np.ndarray  #: [s]
    restart: np.ndarray
    ticks: np.ndarray  #: unwrapped ticks (-1 on the stamps time base)
    stamps: np.ndarray  #: the frames' timestamps [s]
    t_rel: np.ndarray  #: time on the timeline [s]


@dataclass
class StatusComparison:
    """The ECU's logged EcuStatus against the replayed estimate at the same sample, signal by signal."""

    frames: int = 0
    max_abs: dict[str, float] = field(default_factory=dict)
    resolution: dict[str, float] = field(default_factory=dict)

    def add(self, name: str, diff: np.ndarray) -> None:
        if diff.size:
            self.max_abs[name] = max(self.max_abs.get(name, 0.0), float(np.nanmax(np.abs(diff))))


class Replay:
    """One log's replay. ``feed`` each chunk of frames in order; it returns that chunk's samples as columns
    (``SAMPLE_COLUMNS``, plus ``shadow_columns`` in shadow mode) and, on the absim DBC, the logged status.
    ``fw`` is the paper's firmware, whose observer it replays; ``shadow`` the firmware the shadow runs (by
    default ``fw``)."""

    def __init__(
        self,
        fw: ObserverSmc,
        smap: SignalMap,
        log: LogFile,
        problems: Problems,
        opts: ReplayOptions,
        db: Database,
        absim: bool,
        shadow: Firmware | None = None,
    ) -> None:
        self.fw, self.smap, self.log, self.problems, self.opts = fw, smap, log, problems, opts
        self.shadow_fw = shadow if shadow is not None else fw
        if opts.shadow:
            if self.shadow_fw.TRUTH:
                raise ConfigError(
                    f"firmware {self.shadow_fw.name} reads the plant's true state, which a log does not "
                    f"carry: it cannot shadow a replay"
                )
            self._shadow_kernel = FirmwareKernel(self.shadow_fw)
            self._shadow_run = self._shadow_kernel.of(shadow_loop)
            self._shadow_state = self._shadow_kernel.new_state()
        self.absim = absim
        check_time_base(opts.time_base, absim)
        self.use_tick = absim and opts.time_base != "stamps"
        if self.use_tick and "Tick" not in [sig.name for sig in smap.wheel.message.signals]:
            raise ConfigError(
                f"{smap.origin}: {smap.wheel.message.name} has no Tick signal to time the samples by; "
                f"use --time-base stamps"
            )
        self.tick_s = fw.calibration.controller.tick  #: the ECU tick that a Tick step stands for [s]
        self.wheel = _Stream(smap.wheel)
        self.brake = _Stream(smap.brake)
        cycle = smap.wheel.message.cycle_time
        #: nominal wheel-speed period [s]: a tick on the tick time base, else the DBC's cycle, else from the log
        self.period = self.tick_s if self.use_tick else (cycle / 1000.0 if cycle else None)
        self.t0: float | None = None  #: the first sample's log timestamp [s]: sim_time counts from here
        self.t_first: float | None = None  #: the first sample's time on the timeline [s]
        self.last_time = -math.inf  #: time of the last sample on the time base [s]
        self.last_frame_stamp = -math.inf  #: the latest frame timestamp so far [s]
        self.last_brake_time = math.nan  #: time of the last brake-pressure frame on the time base [s]
        self.last_stamp = math.nan  #: timestamp of the last sample, for dt on the stamps time base [s]
        self.last_tick = -1  #: tick of the last sample, for dt on the tick time base
        self._channels_of: dict[int, set[int]] = {}  #: the channels each id has come on
        self.u = 0.0  #: brake pressure in force [Pa]
        self.u_seen = False
        self.driver = 0.0  #: absim's DriverBrakeDemand, for the shadow supervisor [Pa]
        self.state: np.ndarray | None = None  #: the observer's (``replay_kernel.STATE``)
        self.started = False  #: a sample has been prepared: the observer powers up at the first
        self.last_row: dict[str, float] | None = None  #: the last sample, for status frames that follow it
        self.samples = 0
        self.restarts = 0
        self.status = StatusComparison()
        if absim:
            self._status_msg = db.get_message_by_name("EcuStatus")
            self._driver_msg = db.get_message_by_name("DriverBrakeDemand")
            for sig, col in STATUS_SIGNALS.items():
                self.status.resolution[col] = float(self._status_msg.get_signal_by_name(sig).scale)

    def columns(self) -> tuple[str, ...]:
        """The columns ``feed`` returns, in the table's order."""
        return (
            *SAMPLE_COLUMNS[:3],
            *(("tick",) if self.use_tick else ()),
            *SAMPLE_COLUMNS[3:],
            *(shadow_columns(self.shadow_fw) if self.opts.shadow else ()),
        )

    # -- frames -> samples ------------------------------------------------------------------------------

    def _on_channel(self, frames: Frames, can_id: int) -> np.ndarray:
        """Rows of one id on the chosen channel; without a choice the id must come from one channel only."""
        match = frames.can_id == can_id
        names = self.log.channels
        if self.opts.channel is not None:
            chosen = [i for i, c in enumerate(names) if str(c) == self.opts.channel]
            return np.flatnonzero(match & np.isin(frames.channel, chosen))
        on = self._channels_of.setdefault(can_id, set())  # over the whole log, not only this chunk
        on.update(np.unique(frames.channel[match]).tolist())
        if len(on) > 1:
            raise LogError(
                f"{self.log.path}: 0x{can_id & ~EXTENDED:X} comes on channels "
                f"{', '.join(str(names[i]) for i in sorted(on))}; choose one with --log-channel"
            )
        return np.flatnonzero(match)

    def _select(self, frames: Frames, stream: _Stream) -> tuple[np.ndarray, np.ndarray]:
        """Rows of one message that can be used, and their payloads; the others are reported and skipped."""
        ch = stream.channel
        rows = self._on_channel(frames, ch.can_id)
        if not rows.size:
            return rows, frames.data[:0, : ch.message.length]
        length = ch.message.length
        bad = frames.length[rows] != length
        for r in rows[bad]:
            self.problems.add(
                "length",
                self.log.where(int(frames.loc[r])),
                f"{ch.message.name} (0x{ch.message.frame_id:X}) has {int(frames.length[r])} bytes, "
                f"the DBC says {length}; skipped",
            )
        rows = rows[~bad]
        data = frames.data[rows, :length]
        spec = MESSAGES.get(ch.message.name) if self.absim else None
        if spec is not None and spec.e2e is not None and rows.size:
            ok = bulk.e2e_crc(data, spec.e2e.data_ids) == data[:, 0]
            counter = (data[:, 1] & 0x0F).astype(np.int64)
            # a counter equal to the one of the last good frame before it is a stale frame
            good = counter[ok]
            repeated = np.zeros(rows.size, bool)
            repeated[ok] = good == np.concatenate(([stream.counter], good[:-1]))
            for r in rows[~ok]:
                self.problems.add("e2e", self.log.where(int(frames.loc[r])), f"{ch.message.name}: bad CRC; skipped")
            for r in rows[repeated]:
                self.problems.add(
                    "e2e",
                    self.log.where(int(frames.loc[r])),
                    f"{ch.message.name}: alive counter repeats (a stale frame); skipped",
                )
            keep = ok & ~repeated
            if keep.any():
                stream.counter = int(counter[keep][-1])
            rows, data = rows[keep], data[keep]
        return rows, data

    def _ticks(self, data: np.ndarray, stream: _Stream) -> np.ndarray:
        """The Tick signal unwrapped past its 16 bits, carried on from the chunk before."""
        raw = bulk.raw_signal(data, stream.channel.message.get_signal_by_name("Tick")).astype(np.int64)
        if not raw.size:
            return raw
        start = raw[0] if stream.tick < 0 else stream.tick
        step = (raw - np.concatenate(([start % TICK_MODULUS], raw[:-1]))) % TICK_MODULUS
        step = np.where(step >= TICK_MODULUS // 2, step - TICK_MODULUS, step)  # back in time, not 65535 ahead
        ticks = start + np.cumsum(step)
        stream.tick = int(ticks[-1])
        return ticks

    def feed(self, frames: Frames) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None]:
        """One chunk's samples (``columns()``) and, on the absim DBC, its logged status beside them."""
        prep = self._prepare(frames)
        return self._finish(prep, self._observe(prep))

    def stream(self, chunks: Iterable[Frames]) -> Iterator[tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None]]:
        """``feed`` over every chunk, with the compiled observer of one chunk (which runs without the GIL)
        computing on a second thread while the next chunk is decoded."""
        with ThreadPoolExecutor(1, thread_name_prefix="observer") as pool:
            held: tuple[_Prepared, Future] | None = None
            for frames in chunks:
                prep = self._prepare(frames)
                if held is not None:
                    values = held[1].result()  # the observer's state is carried: one chunk after the other
                    nxt = (prep, pool.submit(self._observe, prep))
                    yield self._finish(held[0], values)
                    held = nxt
                else:
                    held = (prep, pool.submit(self._observe, prep))
            if held is not None:
                yield self._finish(held[0], held[1].result())

    def _prepare(self, frames: Frames) -> _Prepared:
        """Decode a chunk into wheel-speed samples with their input, dt and restarts (no observer yet)."""
        if self.use_tick:
            self._stamps_forward(frames)
        w_rows, w_data = self._select(frames, self.wheel)
        b_rows, b_data = self._select(frames, self.brake)
        omega = bulk.decode_signal(w_data, self.smap.wheel.signal) * self.smap.wheel.scale
        pb = bulk.decode_signal(b_data, self.smap.brake.signal) * self.smap.brake.scale
        self._brake_gaps(frames, b_rows, b_data)
        stamps = frames.t[w_rows]
        if self.use_tick:
            ticks = self._ticks(w_data, self.wheel)
            times = ticks * self.tick_s
        else:
            ticks = np.full(w_rows.size, -1, np.int64)
            times = stamps
        keep = self._forward(times, frames.loc[w_rows])
        w_rows, omega, stamps, times, ticks = w_rows[keep], omega[keep], stamps[keep], times[keep], ticks[keep]
        n = w_rows.size
        if self.t0 is None and n:
            self.t0 = float(stamps[0])
        # the brake pressure in force at each sample: the newest brake frame before it in the file
        before = np.searchsorted(b_rows, w_rows) - 1
        u = np.where(before >= 0, pb[np.maximum(before, 0)], self.u) if pb.size else np.full(n, self.u)
        if not self.u_seen and n and (before < 0).any():
            first = int(np.argmax(before >= 0)) if (before >= 0).any() else n
            if first > 1:  # the very first sample powers up with dt = 0: it needs no input
                self.problems.add(
                    "gap",
                    self.log.where(int(frames.loc[w_rows[0]])),
                    f"no {self.smap.brake} before the first {first} wheel-speed sample(s): 0 Pa assumed",
                )
        if pb.size:
            self.u = float(pb[-1])
            self.u_seen = True
        dt, restart = self._steps(times, ticks, frames.loc[w_rows])
        self.restarts += int(restart.sum())
        t_rel = (ticks * self.tick_s) if self.use_tick else (stamps - (self.t0 if self.t0 is not None else 0.0))
        return _Prepared(frames, w_rows, omega, u, dt, restart, ticks, stamps, t_rel)

    def _observe(self, prep: _Prepared) -> np.ndarray:
        """The compiled observer over the chunk's samples, carrying its state on (``run_observer``)."""
        if not prep.w_rows.size:  # no sample, no step: the first sample must still power the observer up
            return np.zeros((len(COLUMNS), 0))
        values, self.state = run_observer(prep.dt, prep.omega, prep.u, prep.restart, self.fw.design, self.state)
        return values

    def _finish(
        self, prep: _Prepared, values: np.ndarray
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None]:
        frames, w_rows, n = prep.frames, prep.w_rows, prep.w_rows.size
        out = {
            "t": prep.t_rel,
            "log_time": prep.stamps,
            "loc": frames.loc[w_rows].astype(np.float64),
            "omega_meas": prep.omega,
            "pb": prep.u,
        }
        out.update({name: values[i] for i, name in enumerate(COLUMNS)})
        if self.use_tick:
            out["tick"] = prep.ticks
        if self.opts.shadow:
            out.update(self._shadow(out, prep))
        status = self._compare(frames, w_rows, out) if self.absim else None
        if n:
            self.last_row = {k: float(v[-1]) for k, v in out.items()}
            if self.t_first is None:
                self.t_first = float(out["t"][0])
        self.samples += n
        return out, status

    def _brake_gaps(self, frames: Frames, rows: np.ndarray, data: np.ndarray) -> None:
        """A silence of the brake pressure is reported: the observer holds the last pressure through it."""
        msg = self.smap.brake.message
        if self.use_tick:
            if "Tick" not in [sig.name for sig in msg.signals]:
                return
            times, period = self._ticks(data, self.brake) * self.tick_s, self.tick_s
        else:
            times, period = frames.t[rows], (msg.cycle_time / 1000.0 if msg.cycle_time else None)
            if period is None and times.size > 1:
                period = float(np.median(np.diff(times)))
        if not times.size or period is None:
            return
        dt = times - np.concatenate(([self.last_brake_time], times[:-1]))
        for i in np.flatnonzero(dt > 3.0 * period):  # nan before the first frame: never a gap
            self.problems.add(
                "gap",
                self.log.where(int(frames.loc[rows[i]])),
                f"{msg.name}: {dt[i]:.4g} s since the frame before (cycle {period:.4g} s); the pressure "
                f"before it was held meanwhile",
            )
        self.last_brake_time = float(times[-1])

    def _stamps_forward(self, frames: Frames) -> None:
        """On the tick time base the timestamps time nothing, but one that goes back is still reported."""
        if not len(frames):
            return
        running = np.maximum.accumulate(np.concatenate(([self.last_frame_stamp], frames.t)))[:-1]
        for i in np.flatnonzero(frames.t < running):
            self.problems.add(
                "backwards",
                self.log.where(int(frames.loc[i])),
                f"timestamp {frames.t[i]:.6f} is before {running[i]:.6f}, the latest before it "
                f"(the samples are timed by their Tick)",
            )
        self.last_frame_stamp = max(self.last_frame_stamp, float(frames.t.max()))

    def _forward(self, times: np.ndarray, locs: np.ndarray) -> np.ndarray:
        """Samples after every sample before them; the others are reported and dropped."""
        if not times.size:
            return np.ones(0, bool)
        running = np.maximum.accumulate(np.concatenate(([self.last_time], times)))[:-1]
        keep = times > running
        for i in np.flatnonzero(~keep):
            self.problems.add(
                "backwards",
                self.log.where(int(locs[i])),
                f"{self.smap.wheel.message.name} at {_time_text(times[i], self.use_tick)} is not after "
                f"{_time_text(running[i], self.use_tick)}, the latest before it; skipped",
            )
        if keep.any():
            self.last_time = float(times[keep][-1])
        return keep

    def _steps(self, times: np.ndarray, ticks: np.ndarray, locs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """dt [s] before each sample and where the observer powers up (the first sample, long gaps)."""
        n = times.size
        if self.use_tick:
            prev = np.concatenate(([self.last_tick], ticks[:-1]))
            dt = (ticks - prev) * self.tick_s  # whole ticks, as the ECU computes its dt
            self.last_tick = int(ticks[-1]) if n else self.last_tick
        else:
            prev = np.concatenate(([self.last_stamp], times[:-1]))
            dt = times - prev
            self.last_stamp = float(times[-1]) if n else self.last_stamp
        restart = np.zeros(n, bool)
        if n and not self.started:
            restart[0] = True
            dt[0] = 0.0
            self.started = True
        if self.period is None and n > 1:
            self.period = float(np.median(np.diff(times)))
        if self.period is not None and n:
            long = ~restart & (dt > 3.0 * self.period)
            for i in np.flatnonzero(long):
                again = dt[i] > self.opts.max_gap
                self.problems.add(
                    "gap",
                    self.log.where(int(locs[i])),
                    f"{self.smap.wheel.message.name}: {dt[i]:.4g} s since the sample before "
                    f"(cycle {self.period:.4g} s)" + ("; the observer starts again" if again else ""),
                )
                restart[i] = again
        return dt, restart

    def _driver(self, frames: Frames, w_rows: np.ndarray) -> np.ndarray:
        """The newest driver demand [Pa] at each sample (absim), for the shadow supervisor."""
        m = self._driver_msg
        rows = self._on_channel(frames, can_id_of(m.frame_id, m.is_extended_frame))
        rows = rows[frames.length[rows] == m.length]
        if not rows.size:
            return np.full(w_rows.size, self.driver)
        values = bulk.decode_signal(frames.data[rows, : m.length], m.get_signal_by_name("DriverPressure"))
        before = np.searchsorted(rows, w_rows) - 1
        driver = np.where(before >= 0, values[np.maximum(before, 0)], self.driver)
        self.driver = float(values[-1])
        return driver

    def _shadow(self, out: dict[str, np.ndarray], prep: _Prepared) -> dict[str, np.ndarray]:
        frames, w_rows = prep.frames, prep.w_rows
        n = w_rows.size
        if self.absim:
            driver = self._driver(frames, w_rows)
        else:
            driver = out["pb"]  # a foreign log: the measured pressure is the most the modulator may apply
        fk, fw = self._shadow_kernel, self.shadow_fw
        st, es, inp, sig, eo = self._shadow_state
        sig_rows, tail = np.empty((max(len(fw.SIGNALS), 1), n)), np.empty((3, n))
        if n:
            f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
            self._shadow_run(
                st,
                es,
                inp,
                f64(prep.dt),
                f64(prep.omega),
                np.ascontiguousarray(prep.restart, dtype=np.bool_),
                f64(driver),
                f64(prep.u),
                fk.p_ecu,
                fk.p,
                sig,
                eo,
                sig_rows,
                tail,
            )
        cols = {name: sig_rows[i] for i, name in enumerate(fw.SIGNALS) if name not in COLUMNS}
        cols.update(pb_control=tail[0], pb_shadow=tail[1], mode_shadow=tail[2])
        return cols

    def _compare(self, frames: Frames, w_rows: np.ndarray, out: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
        """EcuStatus frames, each beside the replayed estimate at the wheel-speed sample it follows in the file
        (the ECU sends its status right after the tick that sample ran)."""
        m = self._status_msg
        rows = self._on_channel(frames, can_id_of(m.frame_id, m.is_extended_frame))
        rows = rows[frames.length[rows] == m.length]
        at = np.searchsorted(w_rows, rows) - 1  # -1: the sample is the last one of an earlier chunk
        if self.last_row is None:
            rows, at = rows[at >= 0], at[at >= 0]  # status before any sample: nothing to compare with
        if not rows.size:
            return None
        logged = bulk.decode_message(frames.data[rows, : m.length], m, STATUS_SIGNALS)

        def at_sample(col: str) -> np.ndarray:
            here = out[col][np.maximum(at, 0)] if out[col].size else np.zeros(at.size)
            return np.where(at >= 0, here, self.last_row[col] if self.last_row is not None else math.nan)

        res = {"t": at_sample("t"), "log_time": frames.t[rows]}
        for sig, col in STATUS_SIGNALS.items():
            res[f"logged_{col}"] = logged[sig]
            if col in out:
                res[f"replayed_{col}"] = at_sample(col)
                self.status.add(col, res[f"replayed_{col}"] - logged[sig])
        self.status.frames += rows.size
        return res


def check_time_base(time_base: str, absim: bool) -> None:
    """ConfigError for a time base the DBC cannot give."""
    if time_base == "tick" and not absim:
        raise ConfigError("--time-base tick needs the absim DBC, whose frames carry a Tick signal")


def _time_text(t: float, tick: bool) -> str:
    return f"t = {t:.6f} s (by tick)" if tick else f"timestamp {t:.6f}"
