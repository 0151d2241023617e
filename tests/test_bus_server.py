"""absim's bus server (``python -m tools.run.bus_server``) as a real process, with python-can's unmodified ``remote``
interface as its clients: the relay (every other client, in order, payload intact, the hub's timestamps, never
the sender), clients that leave or break mid-stream, a client too slow to read, JSON clients, the refusals
(files, non-loopback hosts, periodic tasks) and SIGTERM. No timing assertions."""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from can_remote.client import RemoteClientProtocol
from can_remote.protocol import RemoteError, RemoteProtocolBase
from can_remote.websocket import WebSocket, WebsocketClosed

from dbc.node import secret_file

START_TIMEOUT_S = 30.0


class Server:
    """A bus server process on a free port, its stderr in a file."""

    def __init__(self, tmp: Path, *extra: str) -> None:
        self.port_file = tmp / "bus.port"
        self.err_path = tmp / "bus_server.err"
        self.secret_file = secret_file.write_secret(tmp / "bus.secret")
        self.secret = secret_file.read_secret(self.secret_file)
        with open(self.err_path, "w") as err:
            self.proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "tools.run.bus_server",
                    "--port",
                    "0",
                    "--secret-file",
                    str(self.secret_file),
                    "--port-file",
                    str(self.port_file),
                    *extra,
                ],
                stdout=subprocess.DEVNULL,
                stderr=err,
            )
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self.port_file.exists():
            assert self.proc.poll() is None, f"the bus server exited: {self.err()}"
            assert time.monotonic() < deadline, "the bus server did not start"
            time.sleep(0.02)
        self.port = int(self.port_file.read_text())
        self.url = f"ws://127.0.0.1:{self.port}/"

    def err(self) -> str:
        return self.err_path.read_text()

    def wait_log(self, text: str, timeout: float = 30.0) -> str:
        """The log once it contains ``text`` (the server logs asynchronously to the test)."""
        deadline = time.monotonic() + timeout
        while text not in (log := self.err()):
            assert time.monotonic() < deadline, f"{text!r} not in the server's log: {log}"
            time.sleep(0.02)
        return log

    def bus(self) -> can.BusABC:
        return can.Bus(interface="absim", channel=self.url, secret_file=str(self.secret_file))

    @property
    def auth(self) -> dict:
        """The header that admits a raw websocket client of this run."""
        return {"Authorization": f"Bearer {self.secret}"}

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


@pytest.fixture
def server(tmp_path) -> Iterator[Server]:
    s = Server(tmp_path)
    try:
        yield s
    finally:
        s.stop()


def frames(n: int, base: int = 0x100) -> list[can.Message]:
    """n frames of every kind a node may send: standard and extended IDs, 0 to 8 bytes, remote, CAN FD."""
    out = []
    for i in range(n):
        kind = i % 5
        if kind == 3:
            out.append(
                can.Message(arbitration_id=base + i, is_extended_id=False, is_remote_frame=True, dlc=4, timestamp=1.0)
            )
        elif kind == 4:
            out.append(
                can.Message(
                    arbitration_id=0x18DA0000 + i,
                    is_extended_id=True,
                    is_fd=True,
                    bitrate_switch=True,
                    data=bytes((i + k) % 256 for k in range(64)),
                    timestamp=1.0,
                )
            )
        else:
            out.append(
                can.Message(
                    arbitration_id=(base + i) if kind != 2 else 0x1ABC0000 + i,
                    is_extended_id=kind == 2,
                    data=bytes((i * 7 + k) % 256 for k in range(i % 9)),
                    timestamp=1.0,
                )
            )
    return out


def receive(bus: can.BusABC, n: int, timeout: float = 10.0) -> list[can.Message]:
    out = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        m = bus.recv(0.5)
        if m is not None:
            out.append(m)
    return out


def same_frame(got: can.Message, sent: can.Message) -> bool:
    return (
        got.arbitration_id,
        got.is_extended_id,
        got.is_remote_frame,
        got.is_fd,
        got.bitrate_switch,
        got.dlc,
        bytes(got.data),
    ) == (
        sent.arbitration_id,
        sent.is_extended_id,
        sent.is_remote_frame,
        sent.is_fd,
        sent.bitrate_switch,
        sent.dlc,
        bytes(sent.data),
    )


def assert_stream(got: list[can.Message], sent: list[can.Message], t0: float, t1: float) -> None:
    """``got`` is ``sent``, in order, intact, each stamped by the hub between t0 and t1."""
    assert len(got) == len(sent)
    for g, s in zip(got, sent, strict=True):
        assert same_frame(g, s), (g, s)
        assert t0 <= g.timestamp <= t1, (g.timestamp, t0, t1)  # the hub's clock, not the sender's 1.0
    assert [g.timestamp for g in got] == sorted(g.timestamp for g in got)


def shut(*buses: can.BusABC) -> None:
    for b in buses:
        b.shutdown()


def masked(msg: can.Message) -> bytes:
    """``msg`` as python-can-remote's client puts it on the wire (a masked binary websocket frame)."""

    class Capture:
        data = b""

        def sendall(self, data: bytes) -> None:
            Capture.data = bytes(data)

    ws = WebSocket(None, "can.binary+json.v1", sock=Capture())  # type: ignore[arg-type]
    ws.mask = True  # a client's frames are masked
    RemoteProtocolBase(ws).send_msg(msg)
    return Capture.data


def raw_join(port: int, secret: str, rcvbuf: int | None = None) -> socket.socket:
    """A client on a socket of our own (so that its receive buffer can be set before it connects): the
    upgrade, the bus_request, and back once the bus_response is in."""
    s = socket.socket()
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.connect(("127.0.0.1", port))
    s.sendall(
        b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
        b"Sec-WebSocket-Protocol: can.binary+json.v1\r\nAuthorization: Bearer " + secret.encode() + b"\r\n\r\n"
    )

    class Capture:
        data = b""

        def sendall(self, data: bytes) -> None:
            Capture.data = bytes(data)

    ws = WebSocket(None, "can.binary+json.v1", sock=Capture())  # type: ignore[arg-type]
    ws.mask = True
    RemoteProtocolBase(ws).send("bus_request", {"config": {}})
    s.sendall(Capture.data)
    got = b""
    s.settimeout(10)
    while b'"bus_response"' not in got:
        chunk = s.recv(4096)
        assert chunk, f"closed during the handshake: {got!r}"
        got += chunk
    assert got.startswith(b"HTTP/1.1 101 ")
    return s


def http(port: int, request: bytes) -> bytes:
    """The whole answer to a raw request, read until the server hangs up (curl --path-as-is: no path
    normalised on the way)."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(request)
        out = b""
        while chunk := s.recv(65536):
            out += chunk
    return out


# -- relaying ------------------------------------------------------------------------------------------------


def relayed(sender: can.BusABC, receivers: list[can.BusABC], sent: list[can.Message]) -> None:
    """``sent`` from ``sender`` reaches every one of ``receivers`` in order, intact and freshly stamped."""
    t0 = time.time()
    for m in sent:
        sender.send(m)
    got = [receive(r, len(sent)) for r in receivers]
    t1 = time.time()
    for g in got:
        assert_stream(g, sent, t0, t1)


def test_frames_reach_every_other_client_in_order_intact_and_freshly_stamped_never_the_sender(server):
    a, b, c = server.bus(), server.bus(), server.bus()
    try:
        assert "absim bus server" in a.channel_info
        relayed(a, [b, c], frames(60))
        relayed(b, [a, c], frames(15, base=0x200))  # b answers; a and c get it, b does not
        for bus in (a, b, c):  # nothing more: in particular, no one got its own frames back
            assert bus.recv(0.3) is None
    finally:
        shut(a, b, c)
    log = server.wait_log("#3 127.0.0.1")
    assert log.count(" joined ") == 3


def test_frames_sent_in_one_write_arrive_as_if_sent_one_by_one(server):
    """``send_many`` (a node's tick in one write) relays the same frames, in order, as ``send`` one by one."""
    a, b, c = server.bus(), server.bus(), server.bus()
    try:
        sent = frames(40)
        t0 = time.time()
        a.send_many(sent[:1])
        a.send_many(sent[1:25])
        for m in sent[25:]:
            a.send(m)
        got = [receive(r, len(sent)) for r in (b, c)]
        t1 = time.time()
        for g in got:
            assert_stream(g, sent, t0, t1)
        assert a.recv(0.3) is None
    finally:
        shut(a, b, c)


def test_clients_that_leave_or_break_mid_stream_are_removed_and_the_others_go_on(server, tmp_path):
    a, b = server.bus(), server.bus()
    graceful = server.bus()
    # a client in a process of its own that never reads, killed mid-stream: its socket breaks, unread data in it
    victim = subprocess.Popen(
        [
            sys.executable,
            "-c",
            (
                "import can, sys, time\n"
                "bus = can.Bus(interface='absim', channel=sys.argv[1], "
                "secret_file=sys.argv[2])\n"
                "print('ready', flush=True)\ntime.sleep(120)\n"
            ),
            server.url,
            str(server.secret_file),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert victim.stdout is not None and victim.stdout.readline().strip() == "ready"
        server.wait_log("#4 ")
        sent = frames(300)
        t0 = time.time()
        for m in sent[:100]:
            a.send(m)
        victim.kill()
        victim.wait()
        for m in sent[100:200]:
            a.send(m)
        graceful.shutdown()
        for m in sent[200:]:
            a.send(m)
        got = receive(b, 300)
        assert_stream(got, sent, t0, time.time())
        server.wait_log(" left ")
        log = server.wait_log(" dropped: ")
        assert re.search(r"#3 127\.0\.0\.1:\d+ left \(close", log)  # the graceful one: it said goodbye
        assert re.search(r"#4 127\.0\.0\.1:\d+ dropped: (connection broken|disconnected without a close)", log)
        # a newcomer joins the segment as it is now
        late = server.bus()
        try:
            a.send(sent[0])
            assert_stream(receive(late, 1), sent[:1], t0, time.time())
            assert_stream(receive(b, 1), sent[:1], t0, time.time())
        finally:
            late.shutdown()
    finally:
        if victim.poll() is None:
            victim.kill()
            victim.wait()
        shut(a, b)
    assert server.proc.poll() is None


def test_frames_split_over_many_reads_and_pings_are_handled(server):
    """A frame that comes a few bytes at a time is relayed once whole; a ping is answered with a pong."""
    raw = raw_join(server.port, server.secret)
    raw.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    b = server.bus()
    try:
        sent = frames(5)
        wire = b"".join(masked(m) for m in sent)
        t0 = time.time()
        for k in range(0, len(wire), 3):
            raw.sendall(wire[k : k + 3])
            time.sleep(0.001)  # separate segments, so that the hub reads partial frames
        assert_stream(receive(b, 5), sent, t0, time.time())
        mask = b"\x01\x02\x03\x04"
        raw.sendall(bytes((0x89, 0x80 | 4)) + mask + bytes(c ^ m for c, m in zip(b"ping", mask, strict=True)))
        answer = b""
        while len(answer) < 6:
            answer += raw.recv(64)
        assert answer[:6] == bytes((0x8A, 4)) + b"ping"
    finally:
        raw.close()
        b.shutdown()


def test_the_hubs_reader_unframes_what_python_can_remotes_client_frames_however_the_bytes_arrive():
    """The hub's fast path for a client's masked binary frame gives python-can-remote's own payloads, for every
    length it takes (and the longer ones its read_frame takes), whole or cut anywhere."""
    import random

    from can_remote.websocket import BINARY

    from tools.run.hub_websocket import HubWebSocket, Outbox

    class Capture:
        data = bytearray()

        def sendall(self, data):
            self.data += data

    rng = random.Random(7)
    client = WebSocket(None, "x", sock=Capture())
    client.mask = True  # as a client's are (RFC 6455 5.3)
    payloads = [rng.randbytes(n) for n in [*range(126), 126, 300, 60000]]
    for payload in payloads:
        client.send_frame(BINARY, payload)
    wire = bytes(client.socket.data)
    for cut in (len(wire), 1, 5, 64):
        hub, got = HubWebSocket("x", Outbox()), []
        for k in range(0, len(wire), cut):
            hub.inbuf += wire[k : k + cut]
            while (frame := hub.next_frame()) is not None:
                got.append((frame[0], bytes(frame[1])))
            hub.compact()
        assert got == [(BINARY, p) for p in payloads], cut


def test_an_oversized_message_or_header_is_refused(server):
    raw = raw_join(server.port, server.secret)
    try:
        raw.sendall(bytes((0x82, 0x80 | 127)) + (1 << 40).to_bytes(8, "big") + b"\0\0\0\0")  # a terabyte, announced
        answer = b""
        while chunk := raw.recv(4096):
            answer += chunk
        assert answer[:4] == bytes((0x88, 2 + len("message too big"))) + (1009).to_bytes(2, "big")
    finally:
        raw.close()
    assert http(server.port, b"GET / HTTP/1.1\r\nX: " + b"a" * 9000 + b"\r\n\r\n").startswith(b"HTTP/1.1 431 ")
    assert "at most 65536" in server.wait_log("(431)")


# -- a client too slow to read -------------------------------------------------------------------------------


def test_a_client_too_slow_to_read_is_disconnected_and_logged_and_the_bus_goes_on(tmp_path):
    server = Server(tmp_path, "--max-buffer", "65536")
    slow = flood = None
    try:
        slow = raw_join(server.port, server.secret, rcvbuf=4096)  # never reads again
        flood = raw_join(server.port, server.secret)
        batch = masked(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)) * 2000
        deadline = time.monotonic() + 120
        while "too slow" not in server.err():
            assert time.monotonic() < deadline, f"the slow client was never dropped: {server.err()}"
            flood.sendall(batch)
        assert "#1 127.0.0.1" in server.wait_log("dropped: too slow")
        flood.close()  # the frames it sent are still being relayed: the segment is quiet once it is gone
        flood = None
        server.wait_log("#2 127.0.0.1")
        server.wait_log("disconnected without a close frame")
        assert_still_relays(server)
    finally:
        for s in (slow, flood):
            if s is not None:
                s.close()
        assert server.stop() == 0


# -- JSON clients and periodic tasks -------------------------------------------------------------------------


def test_a_json_client_sends_and_receives_as_a_binary_one_does(server):
    ws = WebSocket(server.url, ["can.json.v1"], headers=server.auth)
    proto = RemoteClientProtocol({}, ws)
    assert ws.protocol == "can.json.v1"
    b = server.bus()
    try:
        sent = frames(10)
        t0 = time.time()
        for m in sent:
            proto.send_msg(m)
        assert_stream(receive(b, 10), sent, t0, time.time())
        t0 = time.time()
        for m in sent:
            b.send(m)
        got = []
        deadline = time.monotonic() + 10
        while len(got) < 10 and time.monotonic() < deadline:
            event = proto.recv(0.5)
            if isinstance(event, can.Message):
                got.append(event)
        assert_stream(got, sent, t0, time.time())
    finally:
        proto.close()
        b.shutdown()


def test_periodic_tasks_are_refused_with_an_error(server):
    a = server.bus()
    try:
        task = a.send_periodic(can.Message(arbitration_id=0x300, data=b"\x01", is_extended_id=False), 0.01)
        with pytest.raises(RemoteError, match="periodic"):
            for _ in range(20):
                a.recv(0.5)
        task.stop(remove_task=False)
    finally:
        a.shutdown()
    assert "periodic_start" in server.wait_log("periodic_start")


# -- refusals ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "path",
    ["/", "/index.html", "/../../../../etc/passwd", "/..%2f..%2f..%2fetc%2fpasswd", "/web/index.html", "//etc/passwd"],
)
def test_no_file_is_ever_served(server, path):
    # not even to a client that has the run's secret
    for auth in (b"", f"Authorization: Bearer {server.secret}\r\n".encode()):
        answer = http(server.port, f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n".encode() + auth + b"\r\n")
        head, _, body = answer.partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 404 "), answer
        assert body == b"" and b"Content-Length: 0" in head
        assert b"root:" not in answer and b"<html" not in answer.lower()
    assert "refused #" in server.wait_log("(404)")


def assert_still_relays(server) -> None:
    """Two new clients: a frame from one reaches the other, intact and freshly stamped."""
    a, b = server.bus(), server.bus()
    try:
        relayed(a, [b], frames(1))
    finally:
        shut(a, b)


def test_other_requests_are_refused_and_the_server_goes_on(server):
    assert http(server.port, b"POST / HTTP/1.1\r\nContent-Length: 0\r\n\r\n").startswith(b"HTTP/1.1 404 ")
    assert http(server.port, b"not http at all\r\n\r\n").startswith(b"HTTP/1.1 400 ")
    # a web page's upgrade (a browser always sends Origin)
    answer = http(
        server.port,
        b"GET / HTTP/1.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nOrigin: http://example.com\r\n\r\n",
    )
    assert answer.startswith(b"HTTP/1.1 403 ") and answer.endswith(b"\r\n\r\n")
    assert_still_relays(server)
    log = server.err()
    assert log.count("refused #") == 3


def test_a_client_without_the_runs_secret_is_refused_and_logged(server, tmp_path):
    upgrade = (
        b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
        b"Sec-WebSocket-Protocol: can.binary+json.v1\r\n"
    )
    # python-can-remote's own client presents no secret; a forger who guesses one presents the wrong one
    with pytest.raises(AssertionError):
        can.Bus(interface="remote", channel=server.url)
    assert http(server.port, upgrade + b"\r\n").startswith(b"HTTP/1.1 401 ")
    assert http(server.port, upgrade + b"Authorization: Bearer " + b"0" * 64 + b"\r\n\r\n").startswith(b"HTTP/1.1 401 ")
    other = secret_file.write_secret(tmp_path / "other.secret")
    with pytest.raises(can.CanInitializationError, match="not this run's secret"):
        can.Bus(interface="absim", channel=server.url, secret_file=str(other))
    log = server.wait_log("wrong secret")
    assert log.count("no secret: not a client of this run (401)") == 2
    assert log.count("a wrong secret: not a client of this run (401)") == 2
    assert " joined " not in log
    assert_still_relays(server)  # the run's own clients still get in


def test_a_secret_file_others_can_read_is_refused(tmp_path):
    secret = secret_file.write_secret(tmp_path / "bus.secret")
    secret.chmod(0o644)
    res = subprocess.run(
        [sys.executable, "-m", "tools.run.bus_server", "--port", "0", "--secret-file", str(secret)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert res.returncode == 2 and "must be 0600" in res.stderr


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "localhost"])
def test_it_binds_loopback_only(tmp_path, host):
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.run.bus_server",
            "--host",
            host,
            "--port",
            "0",
            "--secret-file",
            str(tmp_path / "bus.secret"),
            "--port-file",
            str(tmp_path / "port"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert res.returncode == 2
    assert "127.0.0.1 only" in res.stderr
    assert not (tmp_path / "port").exists()


def test_a_handed_socket_that_is_not_listening_on_loopback_is_refused(tmp_path):
    """--listen-fd (absim run binds the socket, the server serves on it): a socket bound but not listening is
    refused with one line, and no port file is written."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        fd = sock.fileno()
        res = subprocess.run(
            [sys.executable, "-m", "tools.run.bus_server", "--listen-fd", str(sock.fileno()), "--secret-file",
             str(tmp_path / "bus.secret"), "--port-file", str(tmp_path / "port")],
            capture_output=True, text=True, timeout=60, check=False, pass_fds=(sock.fileno(),),
        )  # fmt: skip
    assert res.returncode == 2
    assert f"--listen-fd {fd}: not a TCP socket listening on 127.0.0.1" in res.stderr
    assert not (tmp_path / "port").exists()


# -- stopping ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_closes_every_client_and_exits_0(tmp_path, sig):
    server = Server(tmp_path)
    a, b = server.bus(), server.bus()
    try:
        server.proc.send_signal(sig)
        for bus in (a, b):
            with pytest.raises(WebsocketClosed) as closed:
                for _ in range(40):
                    bus.recv(0.5)
            assert closed.value.code == 1001
        assert server.proc.wait(30) == 0
    finally:
        for bus in (a, b):  # closed by the server: python-can's own shutdown would wait on a closed socket
            can.BusABC.shutdown(bus)
        server.stop()
    assert "stopped" in server.err()
