"""Packer and parser of absim's CAN frames: counters, CRCs and timeouts for every message, done once, here.

As opendbc's CANPacker and CANParser do, the codec is built once from the DBC and the declarations of
``dbc.messages`` and compiles a per-message slot. Callers deal in physical values only:

* ``encode`` checks the values against the DBC range, fills the lockstep tick and the alive counter
  (+1 mod 16 per message) and seals the finished frame with its E2E profile 2 CRC.
* ``encode`` then authenticates a secured message (``dbc.secoc``: its freshness value and truncated
  AES-CMAC behind the PDU) when the codec has keys.
* ``decode`` takes the receive time in integer nanoseconds (it never reads a clock) and rejects, counts
  and never returns a frame with an unknown id, a wrong length, a bad MAC or stale freshness (secured
  messages, checked first, so that a forgery cannot disturb the E2E state), a bad CRC, or an alive counter
  other than the previous one + 1 mod 16. Rejections for authentication also count in a sliding window:
  ``auth_alarm`` says when they reach a threshold (the nodes' ``AUTH_FAILURES`` diagnostic). The first frame of a
  message, and the first after it went stale, is accepted whatever its counter. Rejections never raise.
* A message is valid from its first accepted frame (power-up) and stays valid until no frame was accepted
  for ``timeout_cycles`` cycle times; after such a timeout it is valid again once ``debounce``
  consecutive frames were accepted (recovery is debounced, start-up is not: a node that has never heard
  a message has no stale value to distrust, and the lockstep start must not lose its first ticks).
  Sporadic rejected frames are tolerated until then: they are never used, and a sender whose every
  frame is rejected (stuck counter, corruption) times out.

Setup mistakes raise: DbcError for a DBC that does not load or does not match the declarations and for
an unknown message name, ConfigError for a value that ``encode`` cannot send; both name message and signal.

Per frame the codec does not go through cantools: as cantools compiles a message's layout once (bitstruct
formats), ``Packer`` compiles it once more, into straight-line Python that ORs each signal's raw value into
one integer of the whole payload (``int.to_bytes``) and cuts it out again (``int.from_bytes``), with
cantools' own rounding, scaling and types. It gives the bytes of ``Message.encode`` and the values of
``Message.decode(decode_choices=False)`` (the tests hold it to both) at a fraction of their cost; whatever
it does not handle the same way (a value cantools treats otherwise than as a number, a raw value that does
not fit its field) it leaves to cantools, so that its result, or its error, is cantools' own.
"""

from __future__ import annotations

import functools
import math
import os
import struct
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Any, cast

import can
import cantools
from cantools.database.can import Database, Message, Signal
from cantools.database.conversion import (
    BaseConversion,
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
    NamedSignalConversion,
)
from cantools.errors import Error as CantoolsError

from dbc import e2e, secoc
from dbc.base.errors import ConfigError, DbcError, DecodeError
from dbc.messages import E2E, MESSAGES, MessageSpec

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
    auth: int = 0  #: secured frames rejected for a MAC that does not verify
    freshness: int = 0  #: secured frames rejected for a freshness value not above the last accepted one


_new = object.__new__
_set_name, _set_signals, _set_tick, _set_t_ns = (
    cast(Any, Decoded.__dict__[field]).__set__ for field in ("name", "signals", "tick", "t_ns")
)


def _decoded(name: str, signals: dict[str, float], tick: int | None, t_ns: int) -> Decoded:
    """``Decoded(name, signals, tick, t_ns)`` at half the cost, one per accepted frame: a frozen dataclass's
    ``__init__`` sets each field through ``object.__setattr__``; the slots' own descriptors set them directly."""
    decoded = _new(Decoded)
    _set_name(decoded, name)
    _set_signals(decoded, signals)
    _set_tick(decoded, tick)
    _set_t_ns(decoded, t_ns)
    return decoded


@dataclass(frozen=True, slots=True)
class _Range:
    name: str
    minimum: float
    maximum: float


#: what ``encode`` takes per payload signal: name, the bounds of its one-test path (an empty range where the
#: DBC's is not finite, so that isfinite decides) and the DBC range
_Bounds = tuple[str, float, float, _Range]


@dataclass(slots=True, eq=False)
class _Auth:
    """A secured message's SecOC layout (from the DBC's SecOC* attributes) and its freshness state."""

    data_id: int  #: SecOC Data ID, 16 bits
    pdu: int  #: [byte] the authentic PDU before the trailer
    fresh_bits: int  #: full freshness value
    tx_bits: int  #: freshness bits sent
    mac_bytes: int  #: truncated MAC sent
    cmac: secoc.Cmac | None = None  #: None: the codec has no keys; frames go out with a zero trailer, unchecked
    tx_fresh: int = 0  #: freshness of the next frame sent
    rx_fresh: int = -1  #: freshness of the last frame accepted (-1: none yet)
    # derived once from the layout, read per frame. The MAC covers what cantools.autosar.secoc covers: the Data ID,
    # the PDU and the full freshness value, big-endian
    prefix: bytes = b""  #: the Data ID, big-endian
    fresh_bytes: int = 0  #: [byte] of the full freshness value
    tx_bytes: int = 0  #: [byte] of the freshness bits sent
    mac_at: int = 0  #: [byte] where the truncated MAC starts
    #: fills the SecOC trailer of a frame whose PDU is complete (``_sealer``); None without keys
    seal: Callable[[bytearray], None] | None = None

    def __post_init__(self) -> None:
        self.prefix = self.data_id.to_bytes(2, "big")
        self.fresh_bytes = self.fresh_bits // 8
        self.tx_bytes = self.tx_bits // 8
        self.mac_at = self.pdu + self.tx_bytes
        if self.cmac is not None:
            self.seal = _sealer(self)


@dataclass(slots=True, eq=False)
class _Slot:
    """One message, compiled once: what encode and decode look up, and its transmit and receive state."""

    message: Message
    spec: MessageSpec
    # read per frame, so kept here: cantools' Message has them as properties, dearer to read
    name: str
    frame_id: int
    length: int  #: [byte]
    e2e: E2E | None
    auth: _Auth | None  #: SecOC, for a secured message
    payload: tuple[_Range, ...]  #: the signals callers pass, in DBC order
    payload_names: frozenset[str]
    protocol: tuple[str, ...]  #: the signals the codec fills: CRC, counter, tick
    tick_modulus: int
    timeout_ns: int
    packer: Packer
    bounds: tuple[_Bounds, ...]  #: ``payload`` as ``encode`` walks it
    #: ``Packer.compile_frame``'s functions: the payload values (list, DBC order), counter and raw tick to the
    #: frame's bytes with CRC 0; a frame to its payload values and raw tick; a frame to its raw tick
    pack: Callable[[list[float], int, int], bytes]
    unpack: Callable[[bytes | bytearray], tuple[dict[str, float], int | None]]
    peek: Callable[[bytes | bytearray], int] | None
    #: ``encode``'s common case compiled (``_fast_encoder``): the finished frame, or None where ``encode``'s own
    #: path must decide (a value not a plain int or float in range, a missing or unknown signal, a bad tick)
    fast: Callable[[Mapping[str, float], int | None], can.Message | None] | None = None
    #: ``decode``'s common case compiled (``_fast_decoder``): the accepted frame, or None, before touching any
    #: state, where ``decode``'s own path must decide (any rejection, a first frame, a timeout)
    fast_decode: Callable[[can.Message, int], Decoded | None] | None = None
    tx_counter: int = 0
    frozen: bool = False  #: fault injection (``dbc.node.faults``): the alive counter does not advance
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
    auth_errors: int = 0
    freshness_errors: int = 0

    def counts(self) -> RxCounts:
        return RxCounts(
            self.accepted,
            self.crc_errors,
            self.counter_errors,
            self.length_errors,
            0,
            self.timeouts,
            self.auth_errors,
            self.freshness_errors,
        )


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
        keys: secoc.Keys | None = None,
        auth_threshold: int = 5,
        auth_window_s: float = 1.0,
    ) -> None:
        """Compile ``db`` against ``dbc.messages.MESSAGES``.

        keys: the SecOC keys of the secured messages. None: frames of secured messages go out with a zero
        trailer and their trailers are not checked (offline decoding and the codec's own tests; every node
        on a bus runs with keys).
        auth_threshold, auth_window_s: ``auth_alarm`` is raised while at least this many authentication
        rejections (bad MAC or stale freshness) fell within the last ``auth_window_s`` seconds.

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
        if not isinstance(auth_threshold, int) or auth_threshold < 1 or not auth_window_s > 0:
            raise ConfigError(
                f"auth_threshold must be an integer >= 1 and auth_window_s > 0, got "
                f"{auth_threshold!r}, {auth_window_s!r}"
            )
        #: accepted, crc, counter, length, timeouts, auth, freshness over all messages
        self._totals = [0, 0, 0, 0, 0, 0, 0]
        self._tick_ms = tick_s * 1e3
        self._by_name = {
            m.name: _compile(m, MESSAGES[m.name], overrides.get(m.name), self._tick_ms, keys) for m in db.messages
        }
        self.authenticated = keys is not None  #: whether secured messages are signed and checked
        self._auth_threshold = auth_threshold
        self._auth_window_ns = round(auth_window_s * 1e9)
        self._auth_times: list[int] = []  #: receive times [ns] of the recent authentication rejections
        self.auth_raised = False  #: AUTH_FAILURES as ``auth_event`` last reported it
        self._by_id = {slot.message.frame_id: slot for slot in self._by_name.values()}
        for slot in self._by_name.values():
            slot.fast_decode = _fast_decoder(slot, self)
        #: [ns] no message can time out at or before this time: a lower bound of every fresh message's last
        #: accepted frame + its timeout, so that ``check_timeouts`` looks at the messages only when one may have
        self._no_timeout_until: float = math.inf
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
        keys: secoc.Keys | None = None,
    ) -> Codec:
        """Build from the DBC at ``path``, or the packaged ``dbc/absim.dbc`` if None."""
        return cls(
            load_file(path),
            debounce=debounce,
            timeout_cycles=timeout_cycles,
            raise_unknown=raise_unknown,
            tick_s=tick_s,
            keys=keys,
        )

    def secured(self) -> tuple[str, ...]:
        """Names of the messages SecOC authenticates."""
        return tuple(name for name, slot in self._by_name.items() if slot.auth is not None)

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
        slot = self._by_name.get(name) or self._slot(name)  # ``_slot``'s error, without its call per frame
        if (frame := slot.fast(signals, tick)) is not None:
            return frame
        if signals.keys() != slot.payload_names:
            _raise_signal_set(slot, signals)
        values: list[float] = []
        plain = True  # every value an int or a float: the compiled packer's case
        for signal, low, high, sig in slot.bounds:
            value = signals[signal]
            if isinstance(value, _NUMBER) and low <= value <= high:  # in range, hence finite: one test
                values.append(value)
                continue
            value = _checked(name, sig, value, saturate)
            plain = plain and isinstance(value, _NUMBER)
            values.append(value)
        spec = slot.spec
        if spec.tick is not None:
            if not isinstance(tick, int) or tick < 0:
                raise ConfigError(f"{name}: needs tick=, an integer >= 0, got {tick!r}")
            tick %= slot.tick_modulus
        elif tick is not None:
            raise ConfigError(f"{name}: has no tick signal, got tick={tick!r}")
        counter = slot.tx_counter
        data = None
        if plain:
            try:
                data = bytearray(slot.pack(values, counter, cast(int, tick)))
            except Exception:  # noqa: BLE001 - a value cantools packs otherwise, or refuses: cantools decides
                data = None  # outside this handler, so that cantools' error is not chained to ours
        if data is None:
            data = bytearray(slot.message.encode(_cantools_values(slot, values, counter, tick), strict=False))
        protection = slot.e2e
        if protection is not None:
            data[0] = e2e.crc(data, protection.data_ids)
            if not slot.frozen:
                slot.tx_counter = (counter + 1) % e2e.COUNTER_MODULUS
        auth = slot.auth
        if auth is None:
            # positional: python-can's keyword parsing costs a third of the constructor
            # (timestamp, arbitration_id, is_extended_id, is_remote_frame, is_error_frame, channel, dlc, data)
            return can.Message(0.0, slot.frame_id, False, False, False, None, slot.length, data)
        if auth.cmac is not None:
            auth.seal(data)
        # (..., dlc, data, is_fd): CAN FD without bit-rate switch
        return can.Message(0.0, slot.frame_id, False, False, False, None, slot.length, data, True)

    def freeze_counter(self, name: str, frozen: bool) -> None:
        """Fault injection (``dbc.node.faults`` freeze-counter): while ``frozen``, frames of ``name`` go out with the
        alive counter of the last one, sealed (CRC, MAC) as usual."""
        self._slot(name).frozen = frozen

    def auth_rejections(self) -> int:
        """Frames rejected so far for authentication (bad MAC or stale freshness), codec-wide."""
        return self._totals[5] + self._totals[6]

    def authenticate(self, msg: can.Message) -> can.Message:
        """``msg`` with a SecOC trailer of this codec's own (its next freshness value and MAC) if it is a frame of
        a secured message, as a frame of the DBC's length (a PDU recorded without a trailer is extended); any
        other frame as it is. For a tester that plays recorded frames to a node checking them (``--to-bus``)."""
        slot = None if msg.is_extended_id else self._by_id.get(msg.arbitration_id)
        auth = slot.auth if slot is not None else None
        if auth is None or auth.cmac is None or len(msg.data) < auth.pdu:
            return msg
        data = bytearray(msg.data[: auth.pdu]).ljust(slot.length, b"\0")
        auth.seal(data)
        return can.Message(0.0, slot.frame_id, False, False, False, None, slot.length, data, True)

    def decode(self, msg: can.Message, t_ns: int) -> Decoded | None:
        """Check and unpack a received frame at receive time ``t_ns`` [ns]; None if it is rejected."""
        slot = None if msg.is_extended_id else self._by_id.get(msg.arbitration_id)
        if slot is None:
            if self._raise_unknown:
                kind = "extended" if msg.is_extended_id else "standard"
                raise DecodeError(f"{kind} frame id 0x{msg.arbitration_id:X} is not in the DBC")
            self._unknown += 1
            return None
        if (decoded := slot.fast_decode(msg, t_ns)) is not None:
            return decoded
        data = msg.data
        length = slot.length
        if msg.dlc != length or len(data) != length:
            slot.length_errors += 1
            self._totals[3] += 1
            slot.streak = 0
            return None
        auth = slot.auth
        # authenticity before the timeout: a frame that is not authentic leaves the receive state as it was (a
        # lockstep node takes its time from the frames; a forged one must not time the message out)
        if auth is not None and auth.cmac is not None and not self._authentic(slot, auth, data, t_ns):
            slot.streak = 0
            return None
        if slot.last_ns is not None and t_ns - slot.last_ns > slot.timeout_ns:
            self._expire(slot, t_ns)
        protection = slot.e2e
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
        values, tick = slot.unpack(data)  # cantools' decode_choices=False values, without the protocol signals
        slot.last_ns = t_ns
        if t_ns + slot.timeout_ns < self._no_timeout_until:
            self._no_timeout_until = t_ns + slot.timeout_ns
        slot.accepted += 1
        self._totals[0] += 1
        slot.streak += 1
        if slot.streak >= (self._debounce if slot.recovering else 1):
            slot.valid = True
        return _decoded(slot.name, values, tick, t_ns)

    def _authentic(self, slot: _Slot, auth: _Auth, data: bytes | bytearray, t_ns: int) -> bool:
        """SecOC: the frame's freshness lies above the last accepted one and its MAC verifies; counts the kind
        of rejection otherwise."""
        pdu, mac_at = auth.pdu, auth.mac_at
        low = int.from_bytes(data[pdu:mac_at], "big")
        if secoc.lies_behind(auth.rx_fresh, low, auth.tx_bits):
            slot.freshness_errors += 1
            self._totals[6] += 1
        else:
            mac = data[mac_at:]
            fresh = secoc.rebuild_freshness(auth.rx_fresh, low, auth.tx_bits)
            covered = auth.prefix + data[:pdu]  # the Data ID and the PDU; the freshness follows
            # before its first frame a receiver does not know the high bits (it may have joined late): it tries
            # the first JOIN_WRAPS of them
            for _ in range(1 if auth.rx_fresh >= 0 else secoc.JOIN_WRAPS):
                if auth.cmac(covered + fresh.to_bytes(auth.fresh_bytes, "big"))[: auth.mac_bytes] == mac:
                    auth.rx_fresh = fresh
                    return True
                fresh += 1 << auth.tx_bits
            slot.auth_errors += 1
            self._totals[5] += 1
        times = self._auth_times
        times.append(t_ns)
        if len(times) > 4 * self._auth_threshold:  # keep the window's tail, bounded
            del times[: -self._auth_threshold]
        return False

    def auth_alarm(self, t_ns: int) -> bool:
        """Whether at least ``auth_threshold`` authentication rejections fell within the window ending at
        ``t_ns`` [ns]."""
        times = self._auth_times
        n = self._auth_threshold
        return len(times) >= n and times[-n] > t_ns - self._auth_window_ns

    def auth_event(self, t_ns: int) -> tuple[str, str] | None:
        """(level, text) of the node's event when ``auth_alarm`` at ``t_ns`` [ns] differs from the last call's
        (AUTH_FAILURES raised or cleared; ``auth_raised`` follows), else None. Each node calls it once a tick."""
        if self.auth_alarm(t_ns) == self.auth_raised:
            return None
        self.auth_raised = not self.auth_raised
        if not self.auth_raised:
            return "INFO", "AUTH_FAILURES cleared"
        _, _, _, _, _, _, auth, freshness = self.totals()
        return "ERROR", (
            f"fault AUTH_FAILURES: frames failing authentication ({auth} bad MAC, {freshness} stale "
            "freshness so far), ignored"
        )

    def quantize(self, name: str, signals: Mapping[str, float]) -> dict[str, float]:
        """The values a receiver decodes for ``signals`` of message ``name``: the DBC's scaling and rounding,
        without touching counters or receive state (for reference runs that must match the bus bit for bit)."""
        slot = self._slot(name)
        values = {sig.name: max(0, sig.minimum or 0) for sig in slot.message.signals}  # fillers for the rest
        values.update(signals)
        decoded = slot.packer.decode(slot.packer.encode(values))  # cantools' encode and decode, compiled
        return {k: float(v) for k, v in decoded.items() if k in signals}

    def peek_tick(self, msg: can.Message) -> int | None:
        """The raw lockstep tick a frame carries, unchecked (None for a frame without one). A lockstep node
        reads it to know the time of a batch before it decodes the batch at that time."""
        slot = None if msg.is_extended_id else self._by_id.get(msg.arbitration_id)
        if slot is None or slot.peek is None or len(msg.data) != slot.length:
            return None
        return slot.peek(msg.data)

    def ids_sent_by(self, node: str) -> frozenset[int]:
        """Frame ids of the messages whose DBC sender is ``node`` (a node drops their echoes)."""
        return frozenset(m.frame_id for m in self._db.messages if node in m.senders)

    def is_valid(self, name: str, t_ns: int) -> bool:
        """Whether message ``name`` is debounced and fresh at ``t_ns`` [ns]."""
        slot = self._by_name.get(name) or self._slot(name)  # ``_slot``'s error, without its call per frame
        return slot.valid and slot.last_ns is not None and t_ns - slot.last_ns <= slot.timeout_ns

    def check_timeouts(self, t_ns: int) -> tuple[str, ...]:
        """Mark messages stale that had no accepted frame within their timeout at ``t_ns`` [ns].

        Returns the names that went stale in this call, each once per timeout (for fault latching).
        """
        if t_ns <= self._no_timeout_until:  # every tick: most find that nothing can have timed out yet
            return ()
        stale: list[str] = []
        bound = math.inf  # the new bound, in the same pass: the earliest timeout of the messages still fresh
        for name, slot in self._by_name.items():
            if self._expire(slot, t_ns):
                stale.append(name)
            elif slot.last_ns is not None and slot.last_ns + slot.timeout_ns < bound:
                bound = slot.last_ns + slot.timeout_ns
        self._no_timeout_until = bound
        return tuple(stale)

    def counts(self, name: str | None = None) -> RxCounts:
        """Receive counts of message ``name``, or the codec-wide totals (with unknown ids) if None."""
        if name is not None:
            return self._slot(name).counts()
        # kept as they happen: this runs every tick
        accepted, crc, counter, length, timeouts, auth, freshness = self._totals
        return RxCounts(accepted, crc, counter, length, self._unknown, timeouts, auth, freshness)

    def totals(self) -> tuple[int, int, int, int, int, int, int, int]:
        """The codec-wide totals of ``counts()`` as a plain tuple, in RxCounts' field order (accepted, crc,
        counter, length, unknown_id, timeouts, auth, freshness): for a node that compares them every tick."""
        accepted, crc, counter, length, timeouts, auth, freshness = self._totals
        return accepted, crc, counter, length, self._unknown, timeouts, auth, freshness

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


def _compile(
    message: Message,
    spec: MessageSpec,
    timeout_cycles: int | None,
    tick_ms: float = 0.0,
    keys: secoc.Keys | None = None,
) -> _Slot:
    """Check one DBC message against its declaration and build its slot; DbcError names what is wrong."""
    if message.is_extended_frame or message.is_multiplexed() or message.is_container:
        raise DbcError(f"{message.name}: the codec handles frames with 11-bit ids, no multiplexing")
    if message.is_fd != spec.secoc:
        raise DbcError(
            f"{message.name}: a secured message is a CAN FD frame and the others classic CAN frames (VFrameFormat)"
        )
    if message.cycle_time is None:
        raise DbcError(f"{message.name}: no GenMsgCycleTime attribute")
    cycles = spec.timeout_cycles if timeout_cycles is None else timeout_cycles
    if not isinstance(cycles, int) or cycles < 1:
        raise ConfigError(f"{message.name}: timeout_cycles must be an integer of at least 1, got {cycles!r}")
    protocol: list[str] = []
    if spec.e2e is not None:
        e2e.check_layout(message, spec.e2e)
        protocol += [spec.e2e.crc, spec.e2e.counter]
    auth = None
    if spec.secoc:
        auth = _secoc_layout(message, keys)
        protocol += list(_SECOC_SIGNALS)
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
    packer = Packer(message)
    raw, zero = {}, []  # the protocol signals: raw integers the codec fills, and the CRC, filled in last
    if spec.tick is not None:
        raw[spec.tick] = "tick"
    if spec.e2e is not None:
        raw[spec.e2e.counter] = "counter"
        zero.append(spec.e2e.crc)
    if auth is not None:
        zero += _SECOC_SIGNALS
    # a range whose every value fits its field needs no overflow test per frame; encode checks the range
    unsure = [r.name for r in payload if not packer.fits(r.name, r.minimum, r.maximum)]
    pack, unpack, peek = packer.compile_frame(
        [r.name for r in payload], raw=raw, zero=zero, tick=spec.tick, checked=unsure
    )
    finite = [math.isfinite(r.minimum) and math.isfinite(r.maximum) for r in payload]
    slot = _Slot(
        message=message,
        spec=spec,
        name=message.name,
        frame_id=message.frame_id,
        length=message.length,
        e2e=spec.e2e,
        auth=auth,
        payload=tuple(payload),
        payload_names=frozenset(r.name for r in payload),
        protocol=tuple(protocol),
        tick_modulus=tick_modulus,
        timeout_ns=round(cycles * max(message.cycle_time, tick_ms) * _NS_PER_MS),
        packer=packer,
        bounds=tuple((r.name, r.minimum, r.maximum, r) if ok else (r.name, 1, 0, r) for r, ok in zip(payload, finite)),
        pack=pack,
        unpack=unpack,
        peek=peek,
    )
    slot.fast = _fast_encoder(slot)
    return slot


def _fast_encoder(slot: _Slot) -> Callable[[Mapping[str, float], int | None], can.Message | None]:
    """``encode`` of ``slot``'s message for its every-frame case, as straight-line Python: every payload signal
    given, each a plain int or float within a finite DBC range, and a good tick. It does what ``encode`` does
    then (pack, CRC, counter, SecOC seal, the frame), without its loop over the signals; for anything else it
    returns None before touching any state, and ``encode``'s own path decides, or raises, as before."""
    names = [b[0] for b in slot.bounds]
    vs = [f"v{i}" for i in range(len(names))]
    src = _Source(slot.length)
    src.namespace.update(slot=slot, pack=slot.pack, crc=e2e.crc, Message=can.Message, KeyError=KeyError)
    lines = [f"    if len(signals) != {len(names)}: return None"]
    if names:
        lines += ["    try:", *(f"        {v} = signals[{n!r}]" for v, n in zip(vs, names)), "    except KeyError:"]
        lines.append("        return None")
        tests = [
            f"(type({v}) is float or type({v}) is int) and {src.constant(low)} <= {v} <= {src.constant(high)}"
            for v, (_, low, high, _) in zip(vs, slot.bounds)
        ]
        lines.append(f"    if not ({' and '.join(tests)}): return None")
    if slot.spec.tick is not None:
        lines += ["    if type(tick) is not int or tick < 0: return None", f"    tick %= {slot.tick_modulus}"]
    else:
        lines.append("    if tick is not None: return None")
    lines += [
        "    counter = slot.tx_counter",
        "    try:",
        f"        data = bytearray(pack([{', '.join(vs)}], counter, tick))",
        "    except Exception:",  # cantools decides, on encode's own path
        "        return None",
    ]
    if slot.e2e is not None:
        lines.append(f"    data[0] = crc(data, {src.constant(slot.e2e.data_ids)})")
        lines.append(f"    if not slot.frozen: slot.tx_counter = (counter + 1) % {e2e.COUNTER_MODULUS}")
    fd = slot.auth is not None
    if fd and slot.auth.cmac is not None:
        src.namespace["seal"] = slot.auth.seal
        lines.append("    seal(data)")
    # positional, as encode builds it: (timestamp, arbitration_id, is_extended_id, is_remote_frame,
    # is_error_frame, channel, dlc, data[, is_fd])
    tail = ", True" if fd else ""
    lines.append(f"    return Message(0.0, {slot.frame_id}, False, False, False, None, {slot.length}, data{tail})")
    src.lines = lines
    fast, _ = src.build("def fast(signals, tick):", f"{slot.name} fast encode")
    return fast


def _fast_decoder(slot: _Slot, codec: Codec) -> Callable[[can.Message, int], Decoded | None]:
    """``decode`` of ``slot``'s message for its every-frame case, as straight-line Python with the layout's
    constants: a frame of the right length whose freshness lies ahead of the last accepted one (not the first)
    and whose MAC verifies, of a fresh message, with a good CRC and the next alive counter. It does what
    ``decode`` does then (the receive state, the counts, the frame); for anything else it returns None before
    touching any state, and ``decode``'s own path decides and counts, as before."""
    src = _Source(slot.length)
    auth, protection = slot.auth, slot.e2e
    src.namespace.update(slot=slot, codec=codec, totals=codec._totals, unpack=slot.unpack, crc=e2e.crc)
    src.namespace.update(decoded=_decoded, auth=auth)
    n, timeout = slot.length, slot.timeout_ns
    lines = ["    data = msg.data", f"    if msg.dlc != {n} or len(data) != {n}: return None"]
    if auth is not None and auth.cmac is not None:
        modulus = 1 << auth.tx_bits
        src.namespace["new_mac"] = auth.cmac.new
        lines += [
            "    last = auth.rx_fresh",
            "    if last < 0: return None",  # the first frame: which wrap it is in, decode's path tries
            f"    step = (int.from_bytes(data[{auth.pdu}:{auth.mac_at}], 'big') - last) % {modulus}",
            # secoc.lies_behind's test; past it, last + step is secoc.rebuild_freshness's value
            f"    if step == 0 or step > {modulus // 2}: return None",
            "    fresh = last + step",
            "    mac = new_mac()",
            f"    full = fresh.to_bytes({auth.fresh_bytes}, 'big')",
            f"    mac.update({src.constant(auth.prefix)} + data[:{auth.pdu}] + full)",
            f"    if mac.finalize()[:{auth.mac_bytes}] != data[{auth.mac_at}:]: return None",
        ]
    lines += ["    last_ns = slot.last_ns", f"    if last_ns is not None and t_ns - last_ns > {timeout}: return None"]
    if protection is not None:
        lines += [
            f"    if data[0] != crc(data, {src.constant(protection.data_ids)}): return None",
            "    counter = data[1] & 0x0F",  # e2e.counter
            "    expected = slot.rx_counter",
            f"    if expected is not None and counter != (expected + 1) % {e2e.COUNTER_MODULUS}: return None",
        ]
    # accepted: the state decode leaves
    if auth is not None and auth.cmac is not None:
        lines.append("    auth.rx_fresh = fresh")
    if protection is not None:
        lines.append("    slot.rx_counter = counter")
    lines += [
        "    values, tick = unpack(data)",
        "    slot.last_ns = t_ns",
        f"    if t_ns + {timeout} < codec._no_timeout_until: codec._no_timeout_until = t_ns + {timeout}",
        "    slot.accepted += 1",
        "    totals[0] += 1",
        "    streak = slot.streak = slot.streak + 1",
        f"    if streak >= ({codec._debounce} if slot.recovering else 1): slot.valid = True",
        f"    return decoded({slot.name!r}, values, tick, t_ns)",
    ]
    src.lines = lines
    fast, _ = src.build("def fast_decode(msg, t_ns):", f"{slot.name} fast decode")
    return fast


#: the trailer's signals as the DBC names them: the freshness value's low bits, then the truncated MAC
_SECOC_SIGNALS = ("SecOCFreshness", "SecOCMac")
_SECOC_ATTRIBUTES = (
    "SecOCDataId",
    "SecOCPayloadLength",
    "SecOCFreshnessBits",
    "SecOCFreshnessTxBits",
    "SecOCAuthTxBits",
)


def _secoc_layout(message: Message, keys: secoc.Keys | None) -> _Auth:
    """A secured message's SecOC layout from its DBC attributes, checked against its trailer signals. It is
    also attached to the message as cantools' ``autosar.secoc`` properties (cantools reads them only from
    ARXML), so that ``cantools.autosar.secoc`` works on the codec's messages."""
    from cantools.database.can.formats.arxml.message_specifics import AutosarMessageSpecifics
    from cantools.database.can.formats.arxml.secoc_properties import AutosarSecOCProperties

    attrs = message.dbc.attributes if message.dbc is not None else {}
    missing = [a for a in _SECOC_ATTRIBUTES if a not in attrs]
    if missing:
        raise DbcError(f"{message.name}: a secured message needs the attributes {', '.join(missing)}")
    data_id, pdu, fresh_bits, tx_bits, auth_bits = (int(attrs[a].value) for a in _SECOC_ATTRIBUTES)
    if (
        pdu != e2e.PDU_BYTES
        or fresh_bits not in (32, 64)
        or tx_bits not in (8, 16, 24, 32)
        or auth_bits % 8
        or not 24 <= auth_bits <= 128
        or pdu + (tx_bits + auth_bits) // 8 != message.length
    ):
        raise DbcError(
            f"{message.name}: SecOC layout (PDU {pdu} bytes, freshness {fresh_bits}/{tx_bits} bits, MAC "
            f"{auth_bits} bits) does not fill its {message.length}-byte frame with byte-aligned fields"
        )
    expected = {"SecOCFreshness": (8 * pdu + 7, tx_bits), "SecOCMac": (8 * (pdu + tx_bits // 8) + 7, auth_bits)}
    for name, (start, length) in expected.items():
        try:
            sig = message.get_signal_by_name(name)
        except KeyError:
            raise DbcError(f"{message.name}: a secured message needs a signal {name}") from None
        if (sig.start, sig.length, sig.byte_order, sig.is_signed) != (start, length, "big_endian", False):
            raise DbcError(f"{message.name}.{name}: SecOC puts it big-endian at {start}|{length}")
    specifics = message.autosar or AutosarMessageSpecifics()
    specifics._secoc = AutosarSecOCProperties(  # noqa: SLF001 - no public setter; ARXML's loader sets it so
        auth_algorithm_name="AES-128-CMAC",
        freshness_algorithm_name="absim frame count",
        payload_length=pdu,
        data_id=data_id,
        auth_tx_bit_length=auth_bits,
        freshness_bit_length=fresh_bits,
        freshness_tx_bit_length=tx_bits,
    )
    message.autosar = specifics
    cmac = secoc.Cmac(keys.key(message.name)) if keys is not None else None
    return _Auth(data_id=data_id, pdu=pdu, fresh_bits=fresh_bits, tx_bits=tx_bits, mac_bytes=auth_bits // 8, cmac=cmac)


def _sealer(auth: _Auth) -> Callable[[bytearray], None]:
    """The function that fills the SecOC trailer of a frame of ``auth``'s message whose PDU is complete: the next
    freshness value's low bits and the MAC, as straight-line Python with the layout's constants."""
    src = _Source(auth.pdu + auth.tx_bytes + auth.mac_bytes)
    src.namespace.update(auth=auth, new_mac=auth.cmac.new)
    pdu, mac_at = auth.pdu, auth.mac_at
    src.lines = [
        "    fresh = auth.tx_fresh",
        "    auth.tx_fresh = fresh + 1",
        f"    full = fresh.to_bytes({auth.fresh_bytes}, 'big')",
        f"    data[{pdu}:{mac_at}] = full[-{auth.tx_bytes}:]",  # the low bits sent
        "    mac = new_mac()",
        f"    mac.update({src.constant(auth.prefix)} + data[:{pdu}] + full)",
        f"    data[{mac_at}:] = mac.finalize()[:{auth.mac_bytes}]",
    ]
    seal, _ = src.build("def seal(data):", f"SecOC {auth.data_id:#06x} seal")
    return seal


def _raise_signal_set(slot: _Slot, signals: Mapping[str, float]) -> None:
    """Raise ConfigError naming what is wrong with the set of signals passed to encode."""
    name = slot.message.name
    given = signals.keys()
    if filled := given & set(slot.protocol):
        raise ConfigError(f"{name}: {', '.join(sorted(filled))} filled by the codec; do not pass them")
    if unknown := given - slot.payload_names:
        raise ConfigError(f"{name}: no signal {', '.join(sorted(unknown))} in this message")
    raise ConfigError(f"{name}: missing signal {', '.join(sorted(slot.payload_names - given))}")


def _checked(message: str, sig: _Range, value: float, saturate: bool) -> float:
    """A value ``encode`` sends for signal ``sig``, or ConfigError naming message and signal."""
    try:
        finite = math.isfinite(value)
    except TypeError:
        raise ConfigError(f"{message}.{sig.name}: expected a number, got {value!r}") from None
    if not finite:
        raise ConfigError(f"{message}.{sig.name}: {value} is not a finite value")
    if not sig.minimum <= value <= sig.maximum:
        if not saturate:
            raise ConfigError(f"{message}.{sig.name}: {value} is outside [{sig.minimum}, {sig.maximum}]")
        value = min(max(value, sig.minimum), sig.maximum)
    return value


def _cantools_values(slot: _Slot, values: Sequence[float], counter: int, tick: int | None) -> dict[str, float]:
    """What cantools' encode takes for one frame: the payload, the raw tick, the counter, a CRC of 0 and a zero
    SecOC trailer."""
    named = {r.name: value for r, value in zip(slot.payload, values)}
    if slot.spec.tick is not None:
        named[slot.spec.tick] = cast(int, tick)
    if slot.e2e is not None:
        named[slot.e2e.counter] = counter
        named[slot.e2e.crc] = 0
    if slot.auth is not None:
        named.update(dict.fromkeys(_SECOC_SIGNALS, 0))  # sealed afterwards
    return named


# --- the per-message packer ----------------------------------------------------------------------------------

_NUMBER = (int, float)  #: the values cantools' encode scales as numbers (bool, IntEnum and numpy floats among them)
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
#: a payload's bytes as one integer: Intel signals are cut from the little-endian, Motorola from the big-endian one
_WORDS = {"little_endian": "le", "big_endian": "be"}


class _Fallback(Exception):
    """Raised by compiled code for a value that cantools' encode treats otherwise: cantools must decide."""


def _f32_bits(value: float) -> int:
    """IEEE single bits of ``value``, as bitstruct packs them: a C cast, too large a value becomes +-inf."""
    value = float(value)  # an int too large for a double raises OverflowError, as in bitstruct
    try:
        return int.from_bytes(_F32.pack(value), "little")
    except OverflowError:  # struct refuses what the cast rounds to infinity
        return int.from_bytes(_F32.pack(math.copysign(math.inf, value)), "little")


def _f64_bits(value: float) -> int:
    """IEEE double bits of ``value``."""
    return int.from_bytes(_F64.pack(value), "little")


def _f32_value(bits: int) -> float:
    """The float of IEEE single bits, widened to a double as bitstruct does."""
    return cast(float, _F32.unpack(bits.to_bytes(4, "little"))[0])


def _f64_value(bits: int) -> float:
    """The float of IEEE double bits."""
    return cast(float, _F64.unpack(bits.to_bytes(8, "little"))[0])


@dataclass(frozen=True, slots=True)
class _Field:
    """One signal of a message, compiled: where its raw value sits and how it relates to the physical value."""

    name: str
    word: str  #: ``le`` (Intel) or ``be`` (Motorola): the payload read as an integer of that byte order
    shift: int  #: [bit] the raw value's LSB in that integer
    length: int  #: [bit]
    signed: bool
    is_float: bool  #: an IEEE float of ``length`` bits
    conversion: BaseConversion  #: cantools' conversion without choices (what ``decode_choices=False`` uses)

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def raw_bounds(self) -> tuple[int, int]:
        """The raw integers the field holds, as bitstruct accepts them."""
        if self.signed:
            return -(1 << (self.length - 1)), (1 << (self.length - 1)) - 1
        return 0, self.mask


def _field(message: Message, signal: Signal) -> _Field:
    """Compile one signal; DbcError for what the packer cannot do exactly as cantools does."""
    bits = 8 * message.length
    if signal.byte_order == "little_endian":
        shift = signal.start
    else:
        # cantools' Motorola start is the MSB in sawtooth numbering: its network bit number, as in dbc.bulk
        msb = 8 * (signal.start // 8) + 7 - signal.start % 8
        shift = bits - msb - signal.length
    if signal.length < 1 or shift < 0 or shift + signal.length > bits:
        raise DbcError(f"{message.name}.{signal.name}: does not fit the {message.length}-byte frame")
    if signal.is_float and signal.length not in (32, 64):
        raise DbcError(
            f"{message.name}.{signal.name}: a float signal of {signal.length} bits; IEEE floats have 32 or 64"
        )
    conversion = signal.conversion
    if isinstance(conversion, NamedSignalConversion):
        # without choices cantools uses the conversion that the factory builds for its scale and offset
        conversion = BaseConversion.factory(conversion.scale, conversion.offset, None, conversion.is_float)
    return _Field(
        signal.name, _WORDS[signal.byte_order], shift, signal.length, signal.is_signed, signal.is_float, conversion
    )


class _Source:
    """Python source of one compiled function, and the namespace its constants live in."""

    def __init__(self, length: int) -> None:
        self.length = length  #: [byte] of the frame
        self.lines: list[str] = []
        self.namespace: dict[str, Any] = {
            "_Fallback": _Fallback,
            "_NUMBER": _NUMBER,
            "_f32_bits": _f32_bits,
            "_f64_bits": _f64_bits,
            "_f32_value": _f32_value,
            "_f64_value": _f64_value,
        }

    def constant(self, value: object) -> str:
        """``value`` as an expression: a literal for ints and finite floats (exact: repr round-trips), else a name."""
        if type(value) is int or (type(value) is float and math.isfinite(value)):
            return f"({value!r})"
        name = f"_k{len(self.namespace)}"
        self.namespace[name] = value
        return name

    def to_raw(self, f: _Field, value: str) -> str:
        """Expression of the raw value of physical ``value``: ``conversion.numeric_scaled_to_raw``, inlined."""
        c = f.conversion
        if type(c) is IdentityConversion:
            return value if f.is_float else f"round({value})"
        if type(c) is LinearConversion:
            # x - (+0) is x for every float and int: the subtraction can go, a -0.0 offset's cannot
            if not (c.offset == 0 and math.copysign(1.0, c.offset) > 0):
                value = f"({value} - {self.constant(c.offset)})"
            quotient = f"{value} / {self.constant(c.scale)}"
            return quotient if f.is_float else f"round({quotient})"
        # LinearIntegerConversion avoids a division where it can; its own method is the exact rule
        return f"{self.constant(c.numeric_scaled_to_raw)}({value})"

    def to_physical(self, f: _Field, raw: str) -> str:
        """Expression of the physical value of ``raw``: ``conversion.raw_to_scaled``, inlined."""
        c = f.conversion
        if type(c) is IdentityConversion:
            return raw
        if type(c) in (LinearConversion, LinearIntegerConversion):
            if not (type(c.scale) is int and c.scale == 1):
                raw = f"{raw} * {self.constant(c.scale)}"
            # int raw * positive scale is never -0.0, so adding a zero offset changes nothing; else it may
            if not (c.offset == 0 and not f.is_float and c.scale > 0):
                raw = f"{raw} + {self.constant(c.offset)}"
            return raw
        return f"{self.constant(c.raw_to_scaled)}({raw}, False)"

    def extract(self, f: _Field) -> str:
        """Expression of the field's raw value in ``le`` or ``be``: shift, mask, sign, float bits."""
        expr = f.word
        if f.shift:
            expr = f"({expr} >> {f.shift})"
        if f.shift + f.length < 8 * self.length:
            expr = f"({expr} & {f.mask:#x})"
        if f.is_float:
            return f"_f{f.length}_value({expr})"
        if f.signed:
            sign = 1 << (f.length - 1)
            return f"(({expr} ^ {sign:#x}) - {sign:#x})"
        return expr

    def insert(self, f: _Field, raw: str, *, checked: bool) -> None:
        """Statements that OR the raw value ``raw`` into the field's word; ``checked``: refuse an overflow."""
        if f.is_float:  # bitstruct takes any float: one too large for a single becomes infinite
            bits = f"_f{f.length}_bits({raw})"
        else:
            self.lines.append(f"    r = {raw}")
            if checked:  # bitstruct refuses a raw value its field cannot hold
                low, high = f.raw_bounds
                self.lines.append(f"    if type(r) is not int or not {low} <= r <= {high}: raise _Fallback")
            bits = f"(r & {f.mask:#x})" if f.signed else "r"  # two's complement
        self.lines.append(f"    {f.word} |= {bits} << {f.shift}" if f.shift else f"    {f.word} |= {bits}")

    def finish_pack(self, words: Collection[str]) -> None:
        """The return statement: the words as the frame's bytes."""
        n = self.length
        if words == {"le"}:
            self.lines.append(f"    return le.to_bytes({n}, 'little')")
        elif words == {"be"}:
            self.lines.append(f"    return be.to_bytes({n}, 'big')")
        elif words:
            # the Motorola word's bytes reversed, then ORed into the Intel one
            swapped = f"int.from_bytes(be.to_bytes({n}, 'big'), 'little')"
            self.lines.append(f"    return (le | {swapped}).to_bytes({n}, 'little')")
        else:
            self.lines.append(f"    return bytes({n})")

    def read_words(self, words: Collection[str], data: str = "data") -> None:
        for word in sorted(words):
            order = "little" if word == "le" else "big"
            self.lines.append(f"    {word} = int.from_bytes({data}, '{order}')")

    def build(self, head: str, name: str) -> tuple[Callable[..., Any], str]:
        """Compile the function ``head`` + lines; returns it and its source."""
        source = "\n".join([head, *self.lines]) + "\n"
        exec(compile(source, f"<absim packer {name}>", "exec"), self.namespace)  # noqa: S102 - our own source
        return self.namespace[head.split()[1].split("(")[0]], source


class Packer:
    """cantools' ``encode`` and ``decode`` of one message, compiled to straight-line Python.

    ``encode(values)`` gives the bytes of ``message.encode(values, strict=False)`` and ``decode(data)`` the
    dict of ``message.decode(data, decode_choices=False)``: same raw integers (cantools' rounding, Python's
    ``round``, half to even), same physical values and types (int for integer conversions, float for the
    others, ``raw * scale + offset`` in cantools' order), same key order. Intel and Motorola signals, signed,
    unsigned and IEEE float ones; multiplexed and container messages are refused (DbcError). Where
    cantools would do something else (a value that is not an int or float, a raw value its field cannot
    hold, a frame of another length) the packer hands over to cantools, for its result or its error.
    """

    def __init__(self, message: Message) -> None:
        if message.is_multiplexed() or message.is_container:
            raise DbcError(f"{message.name}: the packer handles plain messages, no multiplexing or containers")
        self.message = message
        self.length = message.length  #: [byte]
        self.fields = tuple(_field(message, s) for s in message.signals)  #: in cantools' (DBC) order
        self._by_name = {f.name: f for f in self.fields}

    @functools.cached_property
    def _encoder(self) -> tuple[Callable[..., bytes], str]:
        return self._compile_encode()  # on first use: the codec itself packs with compile_frame's functions

    @functools.cached_property
    def _decoder(self) -> tuple[Callable[..., dict[str, float]], str]:
        return self._compile_decode()

    @property
    def encode_source(self) -> str:
        """The Python source ``encode`` runs (for reading: what the packer compiled)."""
        return self._encoder[1]

    @property
    def decode_source(self) -> str:
        """The Python source ``decode`` runs."""
        return self._decoder[1]

    def encode(self, values: Mapping[str, float]) -> bytes:
        """The frame of physical ``values`` (every signal of the message), as cantools' non-strict encode."""
        try:
            return cast(bytes, self._encoder[0](values))
        except Exception:  # noqa: BLE001, S110 - cantools' encode decides, and raises what it raises
            pass  # outside this handler, so that cantools' error is not chained to ours
        return self.message.encode(cast(dict[str, float], values), strict=False)

    def decode(self, data: bytes | bytearray) -> dict[str, float]:
        """The physical values of ``data``, as cantools' ``decode(data, decode_choices=False)``."""
        if len(data) != self.length:
            return cast(dict[str, float], self.message.decode(bytes(data), decode_choices=False))
        return cast(dict[str, float], self._decoder[0](data))

    def compile_frame(
        self,
        payload: Sequence[str],
        *,
        raw: Mapping[str, str] | None = None,
        zero: Collection[str] = (),
        tick: str | None = None,
        checked: Collection[str] = (),
    ) -> tuple[Callable[..., bytes], Callable[..., tuple[dict[str, float], int | None]], Callable[..., int] | None]:
        """The codec's functions for one message: ``pack(p, counter, tick)``, ``unpack(data)`` and ``peek(data)``.

        payload: the signals whose physical values ``pack`` takes in the list ``p``, in this order; they
        must be numbers (int or float) and, but for those named in ``checked``, hold values whose raw value
        fits the field (``pack`` raises _Fallback for a checked one that does not).
        raw: the signals ``pack`` fills with a raw integer in range, by argument name (``counter``, ``tick``).
        zero: the signals ``pack`` leaves 0 (the CRC, filled in later).
        tick: the signal ``unpack`` returns apart and ``peek`` reads alone (None: ``peek`` is None).
        ``unpack(data)`` gives (payload values as ``decode``, raw tick or None) for data of the message's length.
        """
        raw = dict(raw or {})
        if set(payload) | raw.keys() | set(zero) != self._by_name.keys():
            raise DbcError(f"{self.message.name}: compile_frame needs every signal once")
        pack = _Source(self.length)
        for f in self.fields:
            if f.name in raw:
                pack.insert(f, raw[f.name], checked=False)
            elif f.name not in zero:
                value = pack.to_raw(f, f"p[{list(payload).index(f.name)}]")
                pack.insert(f, value, checked=f.name in checked)
        words = {f.word for f in self.fields if f.name not in zero}
        pack.lines[:0] = [f"    {word} = 0" for word in sorted(words)]
        pack.finish_pack(words)
        pack_fn, _ = pack.build("def pack(p, counter, tick):", self.message.name)

        unpack = _Source(self.length)
        out = [self._by_name[name] for name in (s.name for s in self.fields) if name in payload]
        used = {f.word for f in out} | ({self._by_name[tick].word} if tick else set())
        unpack.read_words(used)
        items = ", ".join(f"{f.name!r}: {unpack.to_physical(f, unpack.extract(f))}" for f in out)
        tick_expr = unpack.extract(self._by_name[tick]) if tick else "None"
        unpack.lines.append(f"    return {{{items}}}, {tick_expr}")
        unpack_fn, _ = unpack.build("def unpack(data):", self.message.name)

        peek_fn = None
        if tick is not None:
            peek = _Source(self.length)
            f = self._by_name[tick]
            peek.read_words({f.word})
            peek.lines.append(f"    return {peek.extract(f)}")
            peek_fn, _ = peek.build("def peek(data):", self.message.name)
        return pack_fn, unpack_fn, peek_fn

    def fits(self, name: str, minimum: float, maximum: float) -> bool:
        """Whether every value of signal ``name`` in [minimum, maximum] has a raw value its field holds.

        The raw value is monotonic in the physical one, so the two ends tell. Float fields take any value.
        """
        f = self._by_name[name]
        if f.is_float:
            return True
        try:
            ends = [f.conversion.numeric_scaled_to_raw(minimum), f.conversion.numeric_scaled_to_raw(maximum)]
        except (ArithmeticError, TypeError, ValueError):
            return False
        low, high = f.raw_bounds
        return all(type(r) is int and low <= r <= high for r in ends)

    def _compile_encode(self) -> tuple[Callable[..., bytes], str]:
        src = _Source(self.length)
        words = {f.word for f in self.fields}
        src.lines += [f"    {word} = 0" for word in sorted(words)]
        for f in self.fields:
            src.lines.append(f"    v = values[{f.name!r}]")
            src.lines.append("    if not isinstance(v, _NUMBER): raise _Fallback")  # strings, NamedSignalValue...
            src.insert(f, src.to_raw(f, "v"), checked=True)
        src.finish_pack(words)
        return src.build("def encode(values):", self.message.name)

    def _compile_decode(self) -> tuple[Callable[..., dict[str, float]], str]:
        src = _Source(self.length)
        src.read_words({f.word for f in self.fields})
        items = ", ".join(f"{f.name!r}: {src.to_physical(f, src.extract(f))}" for f in self.fields)
        src.lines.append(f"    return {{{items}}}")
        return src.build("def decode(data):", self.message.name)
