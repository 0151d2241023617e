"""The fault memory: the ECU's DTCs with ISO 14229-1's status bits (annex D), counter-based debouncing, aging
over operation cycles and a freeze frame at confirmation, as pure functions of the monitors' results.

Each monitor reports, per sample, failed (True), passed (False) or not tested (None). A DTC's fault detection
counter (FDC, -128..127) steps up by its ``inc`` on a failed sample and down by its ``dec`` on a passed one,
jumping to 0 first when the direction changes; at +127 the test has failed (testFailed, testFailedThisOperation
Cycle, pending, confirmed, testFailedSinceLastClear; the freeze frame is taken when it becomes confirmed), at
-128 it has passed (testFailed cleared). Debouncing is the confirmation: one debounced failure confirms. At the
start of each operation cycle (an ECU start or reset): pending is cleared after a cycle that completed the
test without a failure, the warning indicator after a cycle without a failure, and a confirmed DTC that has
not failed for ``AGING_CYCLES`` cycles is aged out (confirmed and its freeze frame erased).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType

# ISO 14229-1 D.2: the DTC status bits
TEST_FAILED = 0x01
TEST_FAILED_THIS_CYCLE = 0x02
PENDING = 0x04
CONFIRMED = 0x08
NOT_COMPLETED_SINCE_CLEAR = 0x10
FAILED_SINCE_CLEAR = 0x20
NOT_COMPLETED_THIS_CYCLE = 0x40
WARNING_INDICATOR = 0x80
AVAILABILITY_MASK = 0xFF  #: the server supports every bit
CLEARED = NOT_COMPLETED_SINCE_CLEAR | NOT_COMPLETED_THIS_CYCLE  #: a DTC's status after a clear
AGING_CYCLES = 40  #: operation cycles without a failure before a confirmed DTC is forgotten
FDC_MAX, FDC_MIN = 127, -128


def dtc_number(code: str) -> int:
    """The 3-byte DTC of a code as SAE J2012 writes it, ``C0035-31``: letter (P, C, B, U: 2 bits), four hex
    digits (the first 0-3), then the failure type byte."""
    letter, digits, ftb = code[0], code[1:5], code[6:8]
    return ("PCBU".index(letter) << 22) | (int(digits, 16) << 8) | int(ftb, 16)


def dtc_code(number: int) -> str:
    """The inverse of ``dtc_number``."""
    return f"{'PCBU'[number >> 22]}{(number >> 8) & 0x3FFF:04X}-{number & 0xFF:02X}"


@dataclass(frozen=True)
class DtcSpec:
    """One DTC: its code, what it means, its debounce steps per sample and whether it lights the warning lamp."""

    code: str
    meaning: str
    inc: int
    dec: int
    warning: bool = True

    @property
    def number(self) -> int:
        return dtc_number(self.code)


_WHEELS = (("FL", "C0035"), ("FR", "C0040"), ("RL", "C0045"), ("RR", "C0050"))
#: every DTC, by its monitor's name. Debouncing at a sample every 10 ms: 5 failed samples (50 ms) confirm a
#: missing signal, 10 (100 ms) an implausible or stuck one, 3 in a row a tick overrun (a late tick now and then,
#: which a loaded host gives, is no fault of the ECU's).
SPECS: Mapping[str, DtcSpec] = MappingProxyType(
    {
        **{
            f"wheel_{w.lower()}_{kind}": DtcSpec(f"{base}-{ftb}", f"wheel speed sensor {w}: {what}", inc, dec)
            for w, base in _WHEELS
            for kind, ftb, what, inc, dec in (
                ("missing", "31", "no signal (its frame timed out)", 26, 13),
                ("implausible", "29", "signal implausible against the other wheels", 13, 7),
                ("stuck", "26", "signal stuck while the other wheels change", 13, 7),
            )
        },
        "driver_missing": DtcSpec("C1210-31", "driver's brake demand: no signal (DriverBrakeDemand timed out)", 26, 13),
        "auth_failures": DtcSpec("U1100-00", "SecOC: frames failing authentication above the threshold", 43, 5, False),
        "tick_overrun": DtcSpec("U3000-49", "ECU internal: ticks a period or more late for 30 ms", 43, 4, False),
    }
)
BY_NUMBER: Mapping[int, str] = MappingProxyType({s.number: name for name, s in SPECS.items()})


@dataclass(frozen=True)
class DtcRecord:
    """One DTC's entry: status (the bits above), fault detection counter, cycles since it last failed (aging),
    how often it became failed, and its freeze frame (``dids.LIVE``'s bytes when it was confirmed, None)
    with the ECU's time then [s]."""

    status: int = CLEARED
    fdc: int = 0
    aging: int = 0
    occurrences: int = 0
    freeze: tuple[bytes, ...] | None = None
    confirmed_s: float | None = None


@dataclass(frozen=True)
class FaultMemory:
    """The whole fault memory: a record per DTC of ``SPECS`` (by name) and the operation cycles begun."""

    records: Mapping[str, DtcRecord] = field(
        default_factory=lambda: MappingProxyType(dict.fromkeys(SPECS, DtcRecord()))
    )
    cycles: int = 0

    def status(self, name: str) -> int:
        return self.records[name].status


#: the status bits a passed test clears once its counter is down at FDC_MIN
_PASSED_CLEARS = TEST_FAILED | NOT_COMPLETED_SINCE_CLEAR | NOT_COMPLETED_THIS_CYCLE


def _cleared(names) -> Mapping[str, DtcRecord]:
    return MappingProxyType(dict.fromkeys(names, DtcRecord()))


def _with(memory: FaultMemory, changed: dict[str, DtcRecord], **kw) -> FaultMemory:
    return replace(memory, records=MappingProxyType({**memory.records, **changed}), **kw)


def report(memory: FaultMemory, results: Mapping[str, bool | None], freeze, t_s: float) -> FaultMemory:
    """The memory after one sample of the monitors' ``results`` (name: failed, passed or None for not tested).
    ``freeze()`` gives the freeze frame, called only when a DTC becomes confirmed; t_s [s]: the ECU's time."""
    changed: dict[str, DtcRecord] = {}
    for name, failed in results.items():
        if failed is None:
            continue
        rec, spec = memory.records[name], SPECS[name]
        fdc = rec.fdc
        if not failed and fdc == FDC_MIN and not rec.status & _PASSED_CLEARS:
            continue  # passed again: nothing to change (the common case, every sample of a healthy ECU)
        if failed:
            fdc = min(FDC_MAX, max(fdc, 0) + spec.inc)
        else:
            fdc = max(FDC_MIN, min(fdc, 0) - spec.dec)
        status, new = rec.status, {"fdc": fdc}
        if fdc == FDC_MAX:
            if not status & TEST_FAILED:
                new["occurrences"] = rec.occurrences + 1
            if not status & CONFIRMED:
                new["freeze"], new["confirmed_s"] = freeze(), t_s
            status |= TEST_FAILED | TEST_FAILED_THIS_CYCLE | PENDING | CONFIRMED | FAILED_SINCE_CLEAR
            status |= WARNING_INDICATOR if spec.warning else 0
            status &= ~(NOT_COMPLETED_SINCE_CLEAR | NOT_COMPLETED_THIS_CYCLE)
            new["aging"] = 0
        elif fdc == FDC_MIN:
            status &= ~_PASSED_CLEARS
        new["status"] = status
        if any(getattr(rec, k) != v for k, v in new.items()):
            changed[name] = replace(rec, **new)
    return _with(memory, changed) if changed else memory


def new_cycle(memory: FaultMemory) -> FaultMemory:
    """The memory at the start of an operation cycle (ECU start or reset): see the module's docstring."""
    changed = {}
    for name, rec in memory.records.items():
        status, aging, freeze, at = rec.status, rec.aging, rec.freeze, rec.confirmed_s
        if status & TEST_FAILED_THIS_CYCLE:
            aging = 0
        else:
            status &= ~WARNING_INDICATOR
            if not status & NOT_COMPLETED_THIS_CYCLE:
                status &= ~PENDING
            if status & CONFIRMED:
                aging += 1
                if aging >= AGING_CYCLES:
                    status, aging, freeze, at = status & ~CONFIRMED, 0, None, None
        status = (status & ~TEST_FAILED_THIS_CYCLE) | NOT_COMPLETED_THIS_CYCLE
        changed[name] = replace(rec, status=status, aging=aging, freeze=freeze, confirmed_s=at)
    return _with(memory, changed, cycles=memory.cycles + 1)


def clear(memory: FaultMemory, group: int) -> FaultMemory | None:
    """The memory after ClearDiagnosticInformation of ``group`` (0xFFFFFF: all, or one DTC's number); None if
    the group is none of those."""
    if group == 0xFFFFFF:
        names = list(SPECS)
    elif group in BY_NUMBER:
        names = [BY_NUMBER[group]]
    else:
        return None
    return _with(memory, dict.fromkeys(names, DtcRecord()))


def matching(memory: FaultMemory, mask: int) -> list[tuple[int, int]]:
    """(DTC number, status) of every DTC whose status has a bit of ``mask``, in the table's order."""
    return [(SPECS[n].number, r.status) for n, r in memory.records.items() if r.status & mask]


def supported(memory: FaultMemory) -> list[tuple[int, int]]:
    """(DTC number, status) of every DTC the ECU supports."""
    return [(SPECS[n].number, r.status) for n, r in memory.records.items()]
