"""absim's bus server: one CAN segment as a hub that python-can's unmodified ``remote`` interface connects to.

    python -m tools.run.bus_server --secret-file PATH [--port N] [--port-file PATH] [--max-buffer BYTES]

It speaks python-can-remote's protocol (``can.binary+json.v1`` and ``can.json.v1`` over a websocket) and is
built on that package's own wire format: ``can_remote.websocket.WebSocket`` frames and unframes every
websocket message, ``get_accept_key`` answers the handshake, ``can_remote.protocol`` gives the binary CAN
frame's layout and ``RemoteProtocolBase`` sends the JSON events. What it does not take from python-can-remote
is the server: no thread per client, no ``can.Message`` per frame, no virtual bus behind it. The websocket on the
hub's buffers and a frame's binary and JSON forms are ``tools.run.hub_websocket``'s; this module is the connections
and the relay.

Design. One thread, one ``selectors`` loop; every socket is non-blocking, the listening one included. A client
connects, upgrades to a websocket (any path), sends its ``bus_request`` and gets a ``bus_response``; from then
on every binary CAN frame it sends is relayed as bytes to every other joined client, in the order it came,
never back to its sender (python-can's virtual bus with ``receive_own_messages=False``). The one field the hub
rewrites is the frame's timestamp: ``time.time()`` when the hub read it, as python-can's virtual bus stamps
(the logger writes these timestamps into the CAN log). A frame is framed once and the same bytes appended to
each recipient's output buffer; the buffers are sent with non-blocking ``send`` at the end of each loop round,
the rest when the socket is writable. A client whose buffer grows past ``--max-buffer`` (4 MiB) reads too
slowly for the segment: it is disconnected and logged, and the others go on. The bus_request's config is
logged and otherwise ignored: the segment is the hub's, not the client's.

JSON clients (those that only offer ``can.json.v1``) work too: their ``message`` events are turned into a
binary frame once, on receipt, and frames for them are turned into one ``message`` event per frame.
``periodic_start``/``periodic_stop`` are refused with an ``error`` event (python-can's RemoteBus raises it as
a ``RemoteError`` from its next ``recv``): a node sends its periodic frames itself.

Security: it admits only a client whose websocket upgrade presents the run's secret (``Authorization: Bearer <hex>``,
the secret read from ``--secret-file``, a 0600 file: ``dbc.node.secret_file``; python-can's ``-i absim`` interface sends
it); any other upgrade gets ``401`` and is logged. It binds 127.0.0.1 only (any other ``--host`` is refused), serves no
files (any request that is not a websocket upgrade gets ``404`` with an empty body, and no path is ever joined to a
folder), refuses an upgrade that carries an ``Origin`` header (a web page in a browser; python-can sends none) with
``403``, bounds a request's header (8 KiB) and a websocket message (64 KiB), and drops a connection that has not sent
its bus_request 10 s after connecting. Connections, departures and refusals are logged to stderr, one line each. SIGTERM
and SIGINT close every client and exit 0.
"""

from __future__ import annotations

import sys

if __name__ == "__main__":
    from dbc.node.lean import node_process

    node_process(())  # before can_remote brings python-can in: the hub never reads or writes .mf4

import argparse
import json
import os
import selectors
import signal
import socket
import struct
import time
from pathlib import Path

from can_remote import DEFAULT_PORT
from can_remote.protocol import BINARY_MESSAGE_TYPE, BINARY_MSG_STRUCT, RemoteProtocolBase
from can_remote.websocket import BINARY, CLOSE, PING, PONG, TEXT, WebSocket, get_accept_key

from dbc.base.errors import ConfigError
from dbc.node import placement, secret_file
from dbc.node.remote_wire import HEADER_SIZE
from tools.run.hub_websocket import (
    MAX_CAN_DATA,
    MAX_MESSAGE,
    Capture,
    HubWebSocket,
    Outbox,
    TooLarge,
    frame_to_json,
    json_to_frame,
)

HOST = "127.0.0.1"
BINARY_PROTOCOL = "can.binary+json.v1"
JSON_PROTOCOL = "can.json.v1"
CHANNEL_INFO = "absim bus server"
MAX_BUFFER = 4 * 1024 * 1024  # a client's unsent bytes before it is disconnected as too slow
MAX_HEADER = 8 * 1024  # an HTTP request's head
RECV_SIZE = 64 * 1024
CLOSE_GRACE_S = 2.0  # how long a closing client has to read our close frame and hang up
HANDSHAKE_S = 10.0  # from connecting to the bus_request: a connection that sits idle holds no slot for ever
STOP_FLUSH_S = 1.0  # on SIGTERM, how long the clients have to take the close frame and hang up

# a client's states
HTTP, UPGRADED, JOINED, CLOSING = "http", "upgraded", "joined", "closing"


def log(line: str) -> None:
    """One line to stderr (``absim run`` sends it to the run folder's bus_server.out)."""
    print(f"bus_server: {line}", file=sys.stderr, flush=True)


class Client:
    """One connection: its socket, its state, its websocket and its output buffer."""

    def __init__(self, cid: int, sock: socket.socket, peer: str) -> None:
        self.id = cid
        self.sock = sock
        self.peer = peer
        self.state = HTTP
        self.head = bytearray()
        self.out = Outbox()
        self.ws: HubWebSocket | None = None
        self.proto: RemoteProtocolBase | None = None
        self.binary = True
        self.events = selectors.EVENT_READ
        self.wr_shut = False  # our side's FIN is sent
        self.peer_eof = False
        self.deadline: float | None = None  # when the client is cut off: handshake not done, or closing
        self.dead = False

    def __str__(self) -> str:
        return f"#{self.id} {self.peer}"


class Hub:
    """The event loop: accepts clients, upgrades them, relays their frames, and drops the ones that break."""

    def __init__(self, listener: socket.socket, secret: str, max_buffer: int = MAX_BUFFER) -> None:
        self.listener = listener
        self.secret = secret  #: what a client's upgrade must present
        self.max_buffer = max_buffer
        self.sel = selectors.DefaultSelector()
        self.sel.register(listener, selectors.EVENT_READ, "listener")
        self.joined: dict[int, Client] = {}  # in join order
        self.clients: dict[int, Client] = {}
        self.dirty: dict[int, Client] = {}  # clients with bytes to send since the last flush
        self.timed: dict[int, Client] = {}  # clients with a deadline (not yet joined, or closing)
        self.next_id = 1
        self.stopping = False
        self.accept_resume: float | None = None  # accepting paused after a failure (e.g. out of descriptors)
        self.capture = Capture()
        self.framer = WebSocket(None, BINARY_PROTOCOL, sock=self.capture)  # type: ignore[arg-type]
        # signals wake the loop through a socket (set_wakeup_fd); the handler itself only sets a flag
        self.wake_r, self.wake_w = socket.socketpair()
        for s in (self.wake_r, self.wake_w):
            s.setblocking(False)
        self.sel.register(self.wake_r, selectors.EVENT_READ, "wakeup")

    # -- the loop ----------------------------------------------------------------------------------------

    def serve(self) -> None:
        """Run until SIGTERM or SIGINT, then close every client."""
        old = signal.set_wakeup_fd(self.wake_w.fileno(), warn_on_full_buffer=False)
        handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            while not self.stopping:
                for key, mask in self.sel.select(self._timeout()):
                    if key.data == "listener":
                        self._accept()
                    elif key.data == "wakeup":
                        self._drain_wakeup()
                    else:
                        c: Client = key.data
                        if not c.dead and mask & selectors.EVENT_READ:
                            self._on_readable(c)
                        if not c.dead and mask & selectors.EVENT_WRITE:
                            self._flush(c)
                self._flush_dirty()
                self._expire()
            self._stop()
        finally:
            signal.set_wakeup_fd(old)
            for s, h in handlers.items():
                signal.signal(s, h)

    def _on_signal(self, signum: int, frame: object) -> None:
        self.stopping = True

    def _drain_wakeup(self) -> None:
        try:
            while self.wake_r.recv(4096):
                pass
        except BlockingIOError:
            pass

    def _timeout(self) -> float | None:
        deadlines = [c.deadline for c in self.timed.values()] if self.timed else []
        if self.accept_resume is not None:
            deadlines.append(self.accept_resume)
        return max(0.0, min(deadlines) - time.monotonic()) if deadlines else None  # type: ignore[type-var]

    def _set_deadline(self, c: Client, seconds: float | None) -> None:
        c.deadline = None if seconds is None else time.monotonic() + seconds
        if seconds is None:
            self.timed.pop(c.id, None)
        else:
            self.timed[c.id] = c

    def _expire(self) -> None:
        now = time.monotonic()
        if self.accept_resume is not None and self.accept_resume <= now:
            self.accept_resume = None
            self.sel.register(self.listener, selectors.EVENT_READ, "listener")
        if not self.timed:
            return
        for c in [c for c in self.timed.values() if c.deadline is not None and c.deadline <= now]:
            if c.state == CLOSING:
                self._drop(c, None if c.ws is None else "did not hang up after the close")
            else:
                self._drop(c, f"no bus_request within {HANDSHAKE_S:.0f} s of connecting")

    def _accept(self) -> None:
        while True:
            try:
                sock, addr = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                # e.g. out of file descriptors: the listener stays readable, so pause accepting for a second
                # rather than spin on it; the joined clients are served meanwhile
                log(f"accept failed, paused for 1 s: {e}")
                self.sel.unregister(self.listener)
                self.accept_resume = time.monotonic() + 1.0
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # one small frame per tick: no Nagle delay
            c = Client(self.next_id, sock, f"{addr[0]}:{addr[1]}")
            self.next_id += 1
            self.clients[c.id] = c
            self.sel.register(sock, selectors.EVENT_READ, c)
            self._set_deadline(c, HANDSHAKE_S)

    def _on_readable(self, c: Client) -> None:
        try:
            data = c.sock.recv(RECV_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self._drop(c, f"connection broken ({e.strerror or e})")
            return
        if not data:
            c.peer_eof = True
            if c.state == CLOSING:
                self._flush(c)  # what is left to send (our close frame), then the socket is closed
            elif c.state == HTTP:
                self._drop(c, None)  # gone before it asked for anything
            else:
                self._drop(c, "disconnected without a close frame")
            return
        if c.state == HTTP:
            self._on_http(c, data)
        elif c.state != CLOSING:  # a closing client's bytes are read and dropped
            assert c.ws is not None
            c.ws.inbuf += data
            self._on_websocket(c)

    # -- the handshake -----------------------------------------------------------------------------------

    def _on_http(self, c: Client, data: bytes) -> None:
        c.head += data
        end = c.head.find(b"\r\n\r\n")
        if end < 0:
            if len(c.head) > MAX_HEADER:
                self._refuse(c, 431, "Request Header Fields Too Large", "request header over 8 KiB")
            return
        if end > MAX_HEADER:
            self._refuse(c, 431, "Request Header Fields Too Large", "request header over 8 KiB")
            return
        rest = c.head[end + 4 :]
        lines = c.head[:end].decode("latin-1").split("\r\n")
        parts = lines[0].split(" ")
        if len(parts) != 3 or not parts[2].startswith("HTTP/"):
            self._refuse(c, 400, "Bad Request", f"not an HTTP request: {ascii(lines[0][:80])}")
            return
        method, target = parts[0], parts[1]
        headers: dict[str, str] = {}
        for line in lines[1:]:
            name, sep, value = line.partition(":")
            if sep:
                headers[name.strip().lower()] = value.strip()
        what = ascii(f"{method[:16]} {target[:80]}")  # escaped: a request's bytes never reach the log raw
        if method != "GET" or headers.get("upgrade", "").lower() != "websocket" or "sec-websocket-key" not in headers:
            self._refuse(c, 404, "Not Found", f"{what}: not a websocket upgrade")
            return
        if "origin" in headers:
            self._refuse(c, 403, "Forbidden", f"{what}: a browser's upgrade (Origin {ascii(headers['origin'][:80])})")
            return
        if not secret_file.matches(self.secret, headers.get("authorization")):
            why = "a wrong secret" if "authorization" in headers else "no secret"
            self._refuse(c, 401, "Unauthorized", f"{what}: {why}: not a client of this run")
            return
        offered = [p.strip() for p in headers.get("sec-websocket-protocol", JSON_PROTOCOL).split(",")]
        protocol = next((p for p in (BINARY_PROTOCOL, JSON_PROTOCOL) if p in offered), None)
        if protocol is None:
            self._refuse(c, 400, "Bad Request", f"{what}: no protocol of python-can-remote's offered ({offered})")
            return
        c.out.sendall(
            (
                "HTTP/1.1 101 Switching Protocols\r\n"
                "Upgrade: websocket\r\n"
                "Connection: Upgrade\r\n"
                f"Sec-WebSocket-Accept: {get_accept_key(headers['sec-websocket-key'])}\r\n"
                f"Sec-WebSocket-Protocol: {protocol}\r\n\r\n"
            ).encode("latin-1")
        )
        self._mark(c)
        c.state, c.head, c.binary = UPGRADED, bytearray(), protocol == BINARY_PROTOCOL
        c.ws = HubWebSocket(protocol, c.out)
        c.proto = RemoteProtocolBase(c.ws)
        if rest:
            c.ws.inbuf += rest
            self._on_websocket(c)

    def _refuse(self, c: Client, status: int, reason: str, why: str) -> None:
        """Answer an HTTP request with ``status`` and an empty body, then hang up."""
        log(f"refused {c}: {why} ({status})")
        c.out.sendall(f"HTTP/1.1 {status} {reason}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n".encode())
        self._begin_close(c)

    # -- websocket messages ------------------------------------------------------------------------------

    def _on_websocket(self, c: Client) -> None:
        ws = c.ws
        assert ws is not None
        while c.state in (UPGRADED, JOINED):
            try:
                frame = ws.next_frame()
            except TooLarge as e:
                log(f"refused from {c}: a websocket message of {e.args[0]} bytes (at most {MAX_MESSAGE}); closing")
                self._close_ws(c, 1009, "message too big")
                break
            if frame is None:
                break
            opcode, data = frame
            if opcode == BINARY:
                self._on_binary(c, data)
            elif opcode == TEXT:
                self._on_text(c, data)
            elif opcode == PING:
                ws.send_frame(PONG, data)
                self._mark(c)
            elif opcode == CLOSE:
                code = struct.unpack_from(">H", data)[0] if len(data) >= 2 else None
                was_joined = c.state == JOINED
                self._close_ws(c, code or 1000, "")  # the close echoed, as RFC 6455 asks
                log(
                    f"{c} left (close {code or 'without a code'})"
                    + (f"; {len(self.joined)} on the bus" if was_joined else "")
                )
            # other opcodes (PONG, continuation) are ignored, as python-can-remote does
        if not c.dead:
            ws.compact()

    def _on_binary(self, c: Client, frame: bytearray) -> None:
        if c.state != JOINED:
            self._protocol_error(c, "a CAN frame before the bus_request")
            return
        if len(frame) < HEADER_SIZE or frame[0] != BINARY_MESSAGE_TYPE or len(frame) > HEADER_SIZE + MAX_CAN_DATA:
            self._send_error(c, f"not a CAN frame ({len(frame)} bytes, type {frame[:1].hex()})")
            return
        # the hub's clock on receipt, as python-can's virtual bus stamps; the rest of the frame is not touched
        _, arb_id, dlc, flags = BINARY_MSG_STRUCT.unpack_from(frame, 1)
        BINARY_MSG_STRUCT.pack_into(frame, 1, time.time(), arb_id, dlc, flags)
        self._relay(c, frame)

    def _on_text(self, c: Client, data: bytearray) -> None:
        try:
            event = json.loads(data.decode("utf-8"))
            kind, payload = event["type"], event.get("payload")
        except (UnicodeDecodeError, ValueError, TypeError, KeyError, AttributeError):
            self._send_error(c, "not a JSON event with a 'type'")
            return
        if c.state == UPGRADED:
            if kind != "bus_request":
                self._protocol_error(c, f"a {kind!r} event before the bus_request")
                return
            assert c.proto is not None
            config = payload.get("config") if isinstance(payload, dict) else None
            c.proto.send("bus_response", {"channel_info": CHANNEL_INFO})
            self._mark(c)
            c.state = JOINED
            self.joined[c.id] = c
            self._set_deadline(c, None)
            log(
                f"{c} joined ({'binary' if c.binary else 'JSON'}; config {config!r} ignored); "
                f"{len(self.joined)} on the bus"
            )
        elif kind == "message":
            try:
                frame = json_to_frame(payload, time.time())
            except ValueError as e:
                self._send_error(c, str(e))
                return
            self._relay(c, frame)
        elif kind in ("periodic_start", "periodic_stop"):
            self._send_error(c, f"{kind}: absim's bus server runs no periodic tasks; send the frames yourself")
        elif kind == "error":
            log(f"{c} reported an error: {str(payload)[:200]}")
        else:
            self._send_error(c, f"unknown event type {kind!r}")

    def _relay(self, src: Client, frame: bytearray) -> None:
        """Append ``frame`` to every other joined client's buffer, framed once per protocol."""
        wire = text = None
        over = []
        for dst in self.joined.values():
            if dst is src:
                continue
            if dst.binary:
                if wire is None:
                    self.framer.send(frame)
                    wire = self.capture.data
                dst.out.buf += wire
            else:
                if text is None:
                    self.framer.send(json.dumps({"type": "message", "payload": frame_to_json(frame)}))
                    text = self.capture.data
                dst.out.buf += text
            self.dirty[dst.id] = dst
            if len(dst.out.buf) > self.max_buffer:
                over.append(dst)
        for dst in over:
            self._drop(dst, f"too slow: over {self.max_buffer} bytes waiting to be sent")

    def _send_error(self, c: Client, text: str) -> None:
        """An ``error`` event to ``c`` (python-can's RemoteBus raises it from its next recv) and a log line."""
        log(f"refused from {c}: {text}")
        assert c.proto is not None
        c.proto.send_error(text)
        self._mark(c)

    def _protocol_error(self, c: Client, text: str) -> None:
        self._send_error(c, text)
        self._close_ws(c, 1002, text[:100])

    # -- output and closing ------------------------------------------------------------------------------

    def _mark(self, c: Client) -> None:
        self.dirty[c.id] = c

    def _flush_dirty(self) -> None:
        dirty, self.dirty = self.dirty, {}
        for c in dirty.values():
            if not c.dead:
                self._flush(c)

    def _flush(self, c: Client) -> None:
        """Send what the kernel takes now; watch for writability only while something is left."""
        buf = c.out.buf
        while buf:
            try:
                n = c.sock.send(buf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:
                self._drop(c, None if c.state == CLOSING else f"connection broken ({e.strerror or e})")
                return
            del buf[:n]
        if not buf and c.out.shut and not c.wr_shut:
            c.wr_shut = True
            try:
                c.sock.shutdown(socket.SHUT_WR)
            except OSError:
                pass
            if c.peer_eof:
                self._drop(c, None)
                return
        # a peer that has hung up would keep the socket readable (EOF) for ever: stop reading it
        want = (0 if c.peer_eof else selectors.EVENT_READ) | (selectors.EVENT_WRITE if buf else 0)
        if not want:  # nothing to read, nothing to send: done
            self._drop(c, None)
        elif want != c.events:
            c.events = want
            self.sel.modify(c.sock, want, c)

    def _close_ws(self, c: Client, code: int, reason: str) -> None:
        """Send a close frame, then hang up once it is out."""
        assert c.ws is not None
        c.ws.close(code, reason)  # the close frame into the outbox; WebSocket.close() marks the outbox shut
        self._begin_close(c)

    def _begin_close(self, c: Client) -> None:
        c.out.shut = True
        c.state = CLOSING
        self._set_deadline(c, CLOSE_GRACE_S)
        self.joined.pop(c.id, None)
        self._mark(c)

    def _drop(self, c: Client, why: str | None) -> None:
        """Close the socket now and forget the client; ``why`` is logged when it is news."""
        if c.dead:
            return
        c.dead = True
        was_joined = self.joined.pop(c.id, None) is not None
        if why:
            log(
                f"{c} {'closed' if c.state == CLOSING else 'dropped'}: {why}"
                + (f"; {len(self.joined)} on the bus" if was_joined else "")
            )
        self.clients.pop(c.id, None)
        self.dirty.pop(c.id, None)
        self.timed.pop(c.id, None)
        try:
            self.sel.unregister(c.sock)
        except (KeyError, ValueError):
            pass
        c.sock.close()

    def _stop(self) -> None:
        """SIGTERM/SIGINT: a close frame to every websocket client, a moment to deliver it, then every socket
        closed."""
        log(f"stopping: closing {len(self.clients)} connection(s)")
        if self.accept_resume is None:
            self.sel.unregister(self.listener)
        for c in list(self.clients.values()):
            if c.ws is not None and not c.ws.closed:
                c.ws.close(1001, "bus server stopping")
            self._begin_close(c)
        deadline = time.monotonic() + STOP_FLUSH_S
        self._flush_dirty()
        # each client is closed once its close frame is out and it has hung up in turn (a python-can client
        # answers our close when it next reads), or at the deadline
        while self.clients and time.monotonic() < deadline:
            for key, mask in self.sel.select(max(0.0, deadline - time.monotonic())):
                if key.data == "wakeup":  # another signal: drained, or the loop would spin on it
                    self._drain_wakeup()
                elif not key.data.dead:
                    if mask & selectors.EVENT_READ:
                        self._on_readable(key.data)
                    if mask & selectors.EVENT_WRITE and not key.data.dead:
                        self._flush(key.data)
        for c in list(self.clients.values()):
            self._drop(c, None)
        self.sel.close()
        self.listener.close()
        self.wake_r.close()
        self.wake_w.close()


def listen(host: str, port: int) -> socket.socket:
    """A non-blocking listening socket on ``host`` (127.0.0.1 only) and ``port`` (0: any free one)."""
    if host != HOST:
        raise ValueError(f"absim's bus server binds {HOST} only, not {host!r}")
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a restart on the same port need not wait
    try:
        sock.bind((HOST, port))
        sock.listen(64)
    except OSError:
        sock.close()
        raise
    sock.setblocking(False)
    return sock


def inherited(fd: int) -> socket.socket:
    """The listening socket the starting process passed as ``fd``, non-blocking; ValueError unless it is a TCP
    socket listening on 127.0.0.1."""
    sock = socket.socket(fileno=fd)
    try:
        host = sock.getsockname()[0]
        listening = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ACCEPTCONN)
    except OSError:
        host, listening = None, 0
    if sock.family != socket.AF_INET or sock.type != socket.SOCK_STREAM or host != HOST or not listening:
        sock.close()
        raise ValueError(f"--listen-fd {fd}: not a TCP socket listening on {HOST}")
    sock.setblocking(False)
    return sock


def write_port_file(path: Path, port: int) -> None:
    """The port, written atomically (a temporary file renamed) once the hub listens."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)  # a link left there goes; O_EXCL | O_NOFOLLOW: never followed
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    with os.fdopen(fd, "w") as f:
        f.write(f"{port}\n")
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m tools.run.bus_server", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--host", default=HOST, help=f"the address to bind: {HOST}, the only one accepted")
    ap.add_argument(
        "--secret-file",
        type=Path,
        required=True,
        metavar="PATH",
        help="the run's bus secret (mode 0600; created with a new secret if it does not exist)",
    )
    ap.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"TCP port (default {DEFAULT_PORT}, python-can-remote's; 0: a free one, see --port-file)",
    )
    ap.add_argument(
        "--listen-fd",
        type=int,
        default=None,
        metavar="FD",
        help="serve on this listening socket, bound to 127.0.0.1 by the process that started the server (absim run: "
        "its nodes connect while the server starts), instead of --host and --port",
    )
    ap.add_argument(
        "--port-file",
        type=Path,
        default=None,
        help="write the port here once listening (atomically), e.g. with --port 0",
    )
    ap.add_argument(
        "--max-buffer",
        type=int,
        default=MAX_BUFFER,
        metavar="BYTES",
        help=f"a client with more unsent bytes than this is disconnected (default {MAX_BUFFER})",
    )
    ap.add_argument(
        "--realtime-priority",
        action="store_true",
        help="run under SCHED_FIFO, as the nodes of a real-time run do: the relay is on every tick's path",
    )
    args = ap.parse_args(argv)
    placement.apply(placement.CHAIN)  # it relays every hand-over of the tick
    try:
        if not args.secret_file.exists():
            secret_file.write_secret(args.secret_file)
        secret = secret_file.read_secret(args.secret_file)
    except (OSError, ConfigError) as e:
        log(f"refused: {e}")
        return 2
    from dbc.node.lifeline import die_with_parent

    die_with_parent()  # SIGTERM, which stops the hub cleanly: no relay outlives absim run
    if args.realtime_priority:
        from dbc.node.clock import keep_cpus_awake, realtime_priority

        log(f"scheduling: {realtime_priority()}, {keep_cpus_awake()}")
    try:
        listener = listen(args.host, args.port) if args.listen_fd is None else inherited(args.listen_fd)
    except ValueError as e:
        log(f"refused: {e}")
        return 2
    except OSError as e:
        log(f"cannot listen on {args.host}:{args.port}: {e.strerror or e}")
        return 1
    port = listener.getsockname()[1]
    if args.port_file is not None:
        write_port_file(args.port_file, port)
    log(f"listening on ws://{HOST}:{port}/ (pid {os.getpid()})")
    Hub(listener, secret, args.max_buffer).serve()
    log("stopped")
    return 0


if __name__ == "__main__":
    from dbc.node.runtime import exit_now

    exit_now(main())  # no teardown: every socket is closed
