"""Where an ``absim run``'s wall clock goes besides the stop itself: summary.json's ``startup_stages_s`` and
``end_stages_s``, from the command's own marks (``dbc.node.startup.Stages``), the nodes' reports (their
``startup``), the recorders' markers and the moments the ready files were written (their mtimes).

``startup_stages_s``:

- ``at``: when each of the command's milestones came, counted from the command's process start [s]: its
  imports done (``imported``), the run planned and its folder ready (``planned``), the bus server listening
  (``bus_server_up``), each node ready (``<node>_ready``), each recorder ready (``<node>_recorder_ready``: its
  SDK imported, its files open; it gets ready beside its node, which never waits for it), the first tick.
- ``ecu``, ``sim``: each node's stages, each from the end of the one before [s]: ``imports`` (from the process's
  start: the interpreter and the imports), ``setup`` (the scenario, its faults, the keys), ``codec`` (the DBC; the
  ECU's firmware), ``kernels`` (the app, its numba kernels loaded from the cache), ``app`` (the rest of the
  app), ``bus``, ``recorder`` (its process started), the simulator's ``others`` (waiting for the other nodes),
  ``ready``.

``end_stages_s``, each from the end of the one before [s]: ``sim_ended`` (from the last tick: its recorder
closed, its process gone), ``<nodes>_stopped`` (each group of ``tools.run.processes.STOP_ORDER``, SIGTERM to
its end), ``recorders_closed`` (the recorders' files finished), ``summary``, ``rrd_merge`` (the run's part of
the recording and ``rerun rrd optimize``), ``plot``, ``total``; and ``recorders_finished_at``, when each
recorder had finished its files, from the last tick.
"""

from __future__ import annotations

import json
from pathlib import Path

from dbc.node.startup import Stages

NODES = ("bus_server", "logger", "ecu", "sim")
#: the ready file of each node: what ``absim run`` waits for
READY_FILES = {"bus_server": ".bus_server.port", "logger": ".logger.ready", "ecu": ".ecu.ready", "sim": ".sim.ready"}
#: the command's marks of its start-up; every later one is the end's
START = ("imports", "planned")


def _read(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _mtime(path: Path) -> float | None:
    try:
        return path.stat().st_mtime
    except OSError:
        return None


def node_stages(doc: dict) -> dict[str, float]:
    """A node's ``startup`` (``dbc.node.startup.Stages.doc``) as each stage's duration [s], in order."""
    out, before = {}, doc.get("start_unix")
    for key, t in doc.items():
        if key.endswith("_unix") and key != "start_unix" and before is not None:
            out[key[: -len("_unix")]] = round(t - before, 4)
            before = t
    return out


def startup(out: Path, command: Stages) -> dict:
    """``startup_stages_s`` of the run in ``out``; ``command``: the command's own stages (``imports``,
    ``planned``)."""
    t0 = command.start_unix
    at = {("imported" if name == "imports" else name): t - t0 for name, t in command.marks if name in START}
    for node in NODES:
        if (t := _mtime(out / READY_FILES[node])) is not None:
            at[f"{node}_up" if node == "bus_server" else f"{node}_ready"] = t - t0
    for node in ("ecu", "sim"):
        if (t := _read(out / f".{node}.recorded").get("ready_unix")) is not None:
            at[f"{node}_recorder_ready"] = t - t0
    sim = _read(out / "sim.json")
    if (t := sim.get("start_unix")) is not None:
        at["first_tick"] = t - t0
    doc: dict = {"at": {k: round(v, 4) for k, v in sorted(at.items(), key=lambda kv: kv[1])}}
    for node in ("ecu", "sim"):
        if stages := node_stages(_read(out / f"{node}.json").get("startup", {})):
            doc[node] = stages
    return doc


def end(out: Path, command: Stages) -> dict:
    """``end_stages_s`` of the run in ``out``, from its last tick; ``command``: the command's stages, those after
    ``START`` the end's."""
    sim = _read(out / "sim.json")
    if sim.get("start_unix") is None or sim.get("wall_s") is None:
        return {}
    before = last = sim["start_unix"] + sim["wall_s"]
    doc = {}
    for name, t in command.marks:
        if name not in START:
            doc[name] = round(t - before, 4)
            before = t
    doc["total"] = round(before - last, 4)
    finished = {n: t - last for n in ("sim", "ecu") if (t := _read(out / f".{n}.recorded").get("finished_unix"))}
    if finished:  # beside the stages: when each recorder had its files finished, from the last tick
        doc["recorders_finished_at"] = {n: round(t, 4) for n, t in finished.items()}
    return doc
