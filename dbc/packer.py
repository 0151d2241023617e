"""cantools' encode and decode of one message, compiled once to straight-line Python: the codec's packer.

As cantools compiles a message's layout once (bitstruct formats), ``Packer`` compiles it once more, into
straight-line Python that ORs each signal's raw value into one integer of the whole payload (``int.to_bytes``)
and cuts it out again (``int.from_bytes``), with cantools' own rounding, scaling and types. It gives the bytes
of ``Message.encode`` and the values of ``Message.decode(decode_choices=False)`` (the tests hold it to both);
whatever it does not handle the same way (a value cantools treats otherwise than as a number, a raw value that
does not fit its field) it leaves to cantools, so that its result, or its error, is cantools' own. What this
saves per frame: ``benchmarks/bench_codec.py`` (docs/figures/codec.md).

``Source`` is the one way absim compiles a function from generated lines: the codec's compiled common case of
encode, the decoders of ``dbc.parser`` and the SecOC sealer are built with it too.
"""

from __future__ import annotations

import functools
import math
import struct
import types
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

from cantools.database.can import Message, Signal
from cantools.database.conversion import (
    BaseConversion,
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
    NamedSignalConversion,
)

from dbc.base.errors import DbcError

NUMBER = (int, float)  #: the values cantools' encode scales as numbers (bool, IntEnum and numpy floats among them)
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


class Source:
    """Python source of one compiled function, and the namespace its constants live in."""

    def __init__(self, length: int) -> None:
        self.length = length  #: [byte] of the frame
        self.lines: list[str] = []
        self.namespace: dict[str, Any] = {
            "_Fallback": _Fallback,
            "NUMBER": NUMBER,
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
        exec(_code(source, f"<absim packer {name}>"), self.namespace)  # noqa: S102 - our own source
        return self.namespace[head.split()[1].split("(")[0]], source


@functools.cache
def _code(source: str, filename: str) -> types.CodeType:
    """``source`` compiled once per process: every Codec compiles the same few sources (a node's several codecs, a
    test's many), and a code object, immutable, runs in each namespace it is given."""
    return compile(source, filename, "exec")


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
        pack = Source(self.length)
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

        unpack = Source(self.length)
        out = [self._by_name[name] for name in (s.name for s in self.fields) if name in payload]
        used = {f.word for f in out} | ({self._by_name[tick].word} if tick else set())
        unpack.read_words(used)
        items = ", ".join(f"{f.name!r}: {unpack.to_physical(f, unpack.extract(f))}" for f in out)
        tick_expr = unpack.extract(self._by_name[tick]) if tick else "None"
        unpack.lines.append(f"    return {{{items}}}, {tick_expr}")
        unpack_fn, _ = unpack.build("def unpack(data):", self.message.name)

        peek_fn = None
        if tick is not None:
            peek = Source(self.length)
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
        src = Source(self.length)
        words = {f.word for f in self.fields}
        src.lines += [f"    {word} = 0" for word in sorted(words)]
        for f in self.fields:
            src.lines.append(f"    v = values[{f.name!r}]")
            src.lines.append("    if not isinstance(v, NUMBER): raise _Fallback")  # strings, NamedSignalValue...
            src.insert(f, src.to_raw(f, "v"), checked=True)
        src.finish_pack(words)
        return src.build("def encode(values):", self.message.name)

    def _compile_decode(self) -> tuple[Callable[..., dict[str, float]], str]:
        src = Source(self.length)
        src.read_words({f.word for f in self.fields})
        items = ", ".join(f"{f.name!r}: {src.to_physical(f, src.extract(f))}" for f in self.fields)
        src.lines.append(f"    return {{{items}}}")
        return src.build("def decode(data):", self.message.name)
