"""Packer and parser of absim's CAN frames: counters, CRCs and timeouts for every message, done once, here.

As opendbc's CANPacker and CANParser do, the codec is built once from the DBC and the declarations of
``dbc.messages`` and compiles a per-message slot. Callers deal in physical values only:

* ``encode`` checks the values against the DBC range, fills the lockstep tick and the alive counter
  (+1 mod 16 per message) and seals the finished frame with its E2E profile 2 CRC.
* ``decode`` takes the receive time in integer nanoseconds (it never reads a clock) and rejects, counts
  and never returns a frame with an unknown id, a wrong length, a bad CRC, or an alive counter other
  than the previous one + 1 mod 16. The first frame of a message, and the first after it went stale, is
  accepted whatever its counter. Rejections never raise.
* A message is valid from its first accepted frame (power-up) and stays valid until no frame was accepted
  for ``timeout_cycles`` cycle times; after such a timeout it is valid again once ``debounce``
  consecutive frames were accepted (recovery is debounced, start-up is not: a node that has never heard
  a message has no stale value to distrust, and the lockstep start must not lose its first ticks). Sporadic rejected frames are tolerated until then:
  they are never used, and a sender whose every frame is rejected (stuck counter, corruption) times out.

Setup mistakes raise: DbcError for a DBC that does not load or does not match the declarations and for
an unknown message name, ConfigError for a value that ``encode`` cannot send; both name message and signal.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from typing import cast

import can
import cantools
from cantools.database.can import Database, Message
from cantools.errors import Error as CantoolsError

from dbc import e2e
from dbc.errors import ConfigError, DbcError, DecodeError
from dbc.messages import MESSAGES, MessageSpec

_NS_PER_MS = 1_000_000


def load_file(path: str | os.PathLike[str] | None = None) -> Database:
    """Load a DBC with cantools in strict mode: ``path``, or the packaged ``dbc/absim.dbc`` if None."""
    if path is None:
        with resources.as_file(resources.files("dbc") / "absim.dbc") as packaged:
            return load_file(packaged)
    try:
        db = cantools.database.load_file(path, database_format="dbc", strict=True)
    except (OSError, ValueError, CantoolsError) as exc:
        raise DbcError(f"cannot load DBC {os.fspath(path)}: {exc}") from exc
    if not isinstance(db, Database):
        raise DbcError(f"{os.fspath(path)} is not a CAN database")
    return db


@dataclass(frozen=True, slots=True)
class Decoded:
    """One accepted frame."""

    name: str  #: message name
    signals: dict[str, float]  #: physical values in the DBC's units, without CRC, counter and tick
    tick: int | None  #: the lockstep tick modulo ``TICK_MODULUS``, or None for a message without one
    t_ns: int  #: receive time [ns] as passed to ``decode``


@dataclass(frozen=True, slots=True)
class RxCounts:
    """Receive-side counts since the codec was built."""

    accepted: int = 0  #: frames accepted and returned
    crc: int = 0  #: frames rejected for a bad E2E CRC
    counter: int = 0  #: frames rejected for a repeated or skipped alive counter
    length: int = 0  #: frames rejected for a DLC or data length other than the DBC's
    unknown_id: int = 0  #: frames whose id the DBC does not define (codec-wide totals only)
    timeouts: int = 0  #: times a message went stale


@dataclass(frozen=True, slots=True)
class _Range:
    name: str
    minimum: float
    maximum: float


@dataclass(slots=True, eq=False)
class _Slot:
    """One message, compiled once: what encode and decode look up, and its transmit and receive state."""

    message: Message
    spec: MessageSpec
    payload: tuple[_Range, ...]  #: the signals callers pass, in DBC order
    payload_names: frozenset[str]
    protocol: tuple[str, ...]  #: the signals the codec fills: CRC, counter, tick
    tick_modulus: int
    timeout_ns: int
    tx_counter: int = 0
    last_ns: int | None = None  #: time of the last accepted frame; None if never or stale since
    rx_counter: int | None = None
    streak: int = 0  #: consecutive accepted frames
    valid: bool = False
    recovering: bool = False  #: timed out at least once: validity needs ``debounce`` frames
    accepted: int = 0
    crc_errors: int = 0
    counter_errors: int = 0
    length_errors: int = 0
    timeouts: int = 0

    def counts(self) -> RxCounts:
        return RxCounts(self.accepted, self.crc_errors, self.counter_errors, self.length_errors, 0, self.timeouts)


class Codec:
    """Packer and parser for one node; each instance keeps its own counters and receive state."""

    def __init__(
        self,
        db: Database,
        *,
        debounce: int = 3,
        timeout_cycles: Mapping[str, int] | None = None,
        raise_unknown: bool = False,
        tick_s: float = 0.0,
    ) -> None:
        """Compile ``db`` against ``dbc.messages.MESSAGES``.

        tick_s: the node's tick [s]. A message cannot go out faster than once a tick, so its period is its
        DBC cycle time or the tick, whichever is longer; timeouts count in such periods.

        debounce: consecutive accepted frames that make a message valid again after a timeout.
        timeout_cycles: per-message overrides of the declared timeout, in cycle times.
        raise_unknown: raise DecodeError for a frame id the DBC does not define instead of counting it
        (for replaying a log, where it means the wrong DBC); every other rejection only counts.
        """
        if not isinstance(debounce, int) or debounce < 1:
            raise ConfigError(f"debounce must be an integer of at least 1 frame, got {debounce!r}")
        overrides = dict(timeout_cycles or {})
        if unknown := overrides.keys() - MESSAGES.keys():
            raise ConfigError(f"timeout_cycles names no such message: {', '.join(sorted(unknown))}")
        names = {m.name for m in db.messages}
        if names != MESSAGES.keys():
            raise DbcError(
                f"DBC messages do not match dbc.messages.MESSAGES: missing {sorted(MESSAGES.keys() - names)}, "
                f"undeclared {sorted(names - MESSAGES.keys())}"
            )
        self._db = db
        self._debounce = debounce
        self._raise_unknown = raise_unknown
        self._unknown = 0
        self._totals = [0, 0, 0, 0, 0]  #: accepted, crc, counter, length, timeouts over all messages
        self._tick_ms = tick_s * 1e3
        self._by_name = {m.name: _compile(m, MESSAGES[m.name], overrides.get(m.name), self._tick_ms) for m in db.messages}
        self._by_id = {slot.message.frame_id: slot for slot in self._by_name.values()}
        if len(self._by_id) != len(self._by_name):
            raise DbcError("two messages of the DBC share a frame id")

    @classmethod
    def from_file(
        cls,
        path: str | os.PathLike[str] | None = None,
        *,
        debounce: int = 3,
        timeout_cycles: Mapping[str, int] | None = None,
        raise_unknown: bool = False,
        tick_s: float = 0.0,
    ) -> Codec:
        """Build from the DBC at ``path``, or the packaged ``dbc/absim.dbc`` if None."""
        return cls(load_file(path), debounce=debounce, timeout_cycles=timeout_cycles, raise_unknown=raise_unknown,
                   tick_s=tick_s)

    def every(self, name: str) -> int:
        """Send message ``name`` every this many ticks: its DBC cycle time in ticks (at least one)."""
        if self._tick_ms <= 0:
            raise ConfigError("Codec.every needs the node's tick: build the codec with tick_s=")
        return max(1, round(self._slot(name).message.cycle_time / self._tick_ms))

    @property
    def db(self) -> Database:
        """The cantools database the codec was compiled from."""
        return self._db

    def encode(
        self, name: str, signals: Mapping[str, float], *, tick: int | None = None, saturate: bool = False
    ) -> can.Message:
        """Pack one frame of message ``name`` from physical values in the DBC's units.

        signals: every payload signal of the message, none of CRC, counter and tick.
        tick: the lockstep tick (any int >= 0, sent modulo ``TICK_MODULUS``), required for messages with one.
        saturate: clip finite values into the DBC range instead of raising (telemetry and counts).
        Raises DbcError for an unknown message and ConfigError for a missing, unknown or bad value.
        """
        slot = self._slot(name)
        if signals.keys() != slot.payload_names:
            _raise_signal_set(slot, signals)
        values: dict[str, float] = {}
        for sig in slot.payload:
            value = signals[sig.name]
            try:
                finite = math.isfinite(value)
            except TypeError:
                raise ConfigError(f"{name}.{sig.name}: expected a number, got {value!r}") from None
            if not finite:
                raise ConfigError(f"{name}.{sig.name}: {value} is not a finite value")
            if not sig.minimum <= value <= sig.maximum:
                if not saturate:
                    raise ConfigError(f"{name}.{sig.name}: {value} is outside [{sig.minimum}, {sig.maximum}]")
                value = min(max(value, sig.minimum), sig.maximum)
            values[sig.name] = value
        spec = slot.spec
        if spec.tick is not None:
            if not isinstance(tick, int) or tick < 0:
                raise ConfigError(f"{name}: needs tick=, an integer >= 0, got {tick!r}")
            values[spec.tick] = tick % slot.tick_modulus
        elif tick is not None:
            raise ConfigError(f"{name}: has no tick signal, got tick={tick!r}")
        if spec.e2e is not None:
            values[spec.e2e.counter] = slot.tx_counter
            values[spec.e2e.crc] = 0
        # values are complete and in range (checked above, naming the signal); skip cantools' second pass
        data = bytearray(slot.message.encode(values, strict=False))
        if spec.e2e is not None:
            data[0] = e2e.crc(data, spec.e2e.data_ids)
            slot.tx_counter = (slot.tx_counter + 1) % e2e.COUNTER_MODULUS
        return can.Message(arbitration_id=slot.message.frame_id, data=data, is_extended_id=False, dlc=len(data))

    def decode(self, msg: can.Message, t_ns: int) -> Decoded | None:
        """Check and unpack a received frame at receive time ``t_ns`` [ns]; None if it is rejected."""
        slot = None if msg.is_extended_id else self._by_id.get(msg.arbitration_id)
        if slot is None:
            if self._raise_unknown:
                kind = "extended" if msg.is_extended_id else "standard"
                raise DecodeError(f"{kind} frame id 0x{msg.arbitration_id:X} is not in the DBC")
            self._unknown += 1
            return None
        self._expire(slot, t_ns)
        data = msg.data
        length = slot.message.length
        if msg.dlc != length or len(data) != length:
            slot.length_errors += 1
            self._totals[3] += 1
            slot.streak = 0
            return None
        protection = slot.spec.e2e
        if protection is not None:
            if data[0] != e2e.crc(data, protection.data_ids):
                slot.crc_errors += 1
                self._totals[1] += 1
                slot.streak = 0
                return None
            counter = e2e.counter(data)
            expected = slot.rx_counter
            slot.rx_counter = counter  # an authentic frame resynchronises, even when rejected
            if expected is not None and counter != (expected + 1) % e2e.COUNTER_MODULUS:
                slot.counter_errors += 1
                self._totals[2] += 1
                slot.streak = 0
                return None
        # without choices every value is a number
        values = cast(dict[str, float], slot.message.decode(bytes(data), decode_choices=False))
        tick = None if slot.spec.tick is None else int(values[slot.spec.tick])
        for protocol_signal in slot.protocol:
            del values[protocol_signal]
        slot.last_ns = t_ns
        slot.accepted += 1
        self._totals[0] += 1
        slot.streak += 1
        if slot.streak >= (self._debounce if slot.recovering else 1):
            slot.valid = True
        return Decoded(slot.message.name, values, tick, t_ns)

    def quantize(self, name: str, signals: Mapping[str, float]) -> dict[str, float]:
        """The values a receiver decodes for ``signals`` of message ``name``: the DBC's scaling and rounding,
        without touching counters or receive state (for reference runs that must match the bus bit for bit)."""
        slot = self._slot(name)
        values = {sig.name: max(0, sig.minimum or 0) for sig in slot.message.signals}  # fillers for the rest
        values.update(signals)
        decoded = slot.message.decode(slot.message.encode(values, strict=False), decode_choices=False)
        return {k: float(v) for k, v in decoded.items() if k in signals}

    def peek_tick(self, msg: can.Message) -> int | None:
        """The raw lockstep tick a frame carries, unchecked (None for a frame without one). A lockstep node
        reads it to know the time of a batch before it decodes the batch at that time."""
        slot = None if msg.is_extended_id else self._by_id.get(msg.arbitration_id)
        if slot is None or slot.spec.tick is None or len(msg.data) != slot.message.length:
            return None
        return int(slot.message.decode(bytes(msg.data), decode_choices=False)[slot.spec.tick])

    def ids_sent_by(self, node: str) -> frozenset[int]:
        """Frame ids of the messages whose DBC sender is ``node`` (a node drops their echoes)."""
        return frozenset(m.frame_id for m in self._db.messages if node in m.senders)

    def is_valid(self, name: str, t_ns: int) -> bool:
        """Whether message ``name`` is debounced and fresh at ``t_ns`` [ns]."""
        slot = self._slot(name)
        return slot.valid and slot.last_ns is not None and t_ns - slot.last_ns <= slot.timeout_ns

    def check_timeouts(self, t_ns: int) -> tuple[str, ...]:
        """Mark messages stale that had no accepted frame within their timeout at ``t_ns`` [ns].

        Returns the names that went stale in this call, each once per timeout (for fault latching).
        """
        return tuple(name for name, slot in self._by_name.items() if self._expire(slot, t_ns))

    def counts(self, name: str | None = None) -> RxCounts:
        """Receive counts of message ``name``, or the codec-wide totals (with unknown ids) if None."""
        if name is not None:
            return self._slot(name).counts()
        accepted, crc, counter, length, timeouts = self._totals  # kept as they happen: this runs every tick
        return RxCounts(accepted, crc, counter, length, self._unknown, timeouts)

    def _slot(self, name: str) -> _Slot:
        try:
            return self._by_name[name]
        except KeyError:
            raise DbcError(f"no message {name!r} in the DBC") from None

    def _expire(self, slot: _Slot, t_ns: int) -> bool:
        if slot.last_ns is None or t_ns - slot.last_ns <= slot.timeout_ns:
            return False
        # stale: the sender may have restarted, so the next authentic frame is taken as the first
        slot.last_ns = None
        slot.rx_counter = None
        slot.streak = 0
        slot.valid = False
        slot.recovering = True
        slot.timeouts += 1
        self._totals[4] += 1
        return True


def _compile(message: Message, spec: MessageSpec, timeout_cycles: int | None, tick_ms: float = 0.0) -> _Slot:
    """Check one DBC message against its declaration and build its slot; DbcError names what is wrong."""
    if message.is_extended_frame or message.is_fd or message.is_multiplexed() or message.is_container:
        raise DbcError(f"{message.name}: the codec handles classic CAN frames with 11-bit ids, no multiplexing")
    if message.cycle_time is None:
        raise DbcError(f"{message.name}: no GenMsgCycleTime attribute")
    cycles = spec.timeout_cycles if timeout_cycles is None else timeout_cycles
    if not isinstance(cycles, int) or cycles < 1:
        raise ConfigError(f"{message.name}: timeout_cycles must be an integer of at least 1, got {cycles!r}")
    protocol: list[str] = []
    if spec.e2e is not None:
        e2e.check_layout(message, spec.e2e)
        protocol += [spec.e2e.crc, spec.e2e.counter]
    tick_modulus = 0
    if spec.tick is not None:
        try:
            tick_signal = message.get_signal_by_name(spec.tick)
        except KeyError:
            raise DbcError(f"{message.name}: declared tick signal {spec.tick} is not in the DBC") from None
        if tick_signal.is_signed or (tick_signal.scale, tick_signal.offset) != (1, 0):
            raise DbcError(f"{message.name}.{spec.tick}: a tick is an unsigned raw count (factor 1, offset 0)")
        tick_modulus = 1 << tick_signal.length
        protocol.append(spec.tick)
    payload = []
    for sig in message.signals:
        if sig.name in protocol:
            continue
        if sig.minimum is None or sig.maximum is None:
            raise DbcError(f"{message.name}.{sig.name}: no [min|max] range in the DBC")
        payload.append(_Range(sig.name, sig.minimum, sig.maximum))
    return _Slot(
        message=message,
        spec=spec,
        payload=tuple(payload),
        payload_names=frozenset(r.name for r in payload),
        protocol=tuple(protocol),
        tick_modulus=tick_modulus,
        timeout_ns=round(cycles * max(message.cycle_time, tick_ms) * _NS_PER_MS),
    )


def _raise_signal_set(slot: _Slot, signals: Mapping[str, float]) -> None:
    """Raise ConfigError naming what is wrong with the set of signals passed to encode."""
    name = slot.message.name
    given = signals.keys()
    if filled := given & set(slot.protocol):
        raise ConfigError(f"{name}: {', '.join(sorted(filled))} filled by the codec; do not pass them")
    if unknown := given - slot.payload_names:
        raise ConfigError(f"{name}: no signal {', '.join(sorted(unknown))} in this message")
    raise ConfigError(f"{name}: missing signal {', '.join(sorted(slot.payload_names - given))}")
