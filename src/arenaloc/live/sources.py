"""Where live readings come from: standard input, UDP, TCP, a serial port, or a replayed log.

Every source hands the live loop raw lines with their arrival time (``time.perf_counter()``,
taken as the bytes leave the operating system), through one method: :meth:`Source.read`
waits at most ``timeout_s`` and returns the lines that arrived, an empty list when none did (a
silent source is not an error), or None once the source has ended (end of file, end of a
replay). Framing is the same everywhere (:class:`LineFramer`); a UDP datagram also ends a line,
so a truncated datagram is one malformed line, not a corruption of the next.
"""

from __future__ import annotations

import ipaddress
import os
import select
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Protocol
from urllib.parse import parse_qs, urlsplit

from ..errors import ArenalocError
from .protocol import MAX_LINE_BYTES, format_message

#: What a source returns: (arrival time [s, perf_counter], raw line without the newline).
Arrival = tuple[float, bytes]
#: Bytes read from a socket, pipe or port at once.
CHUNK_BYTES = 65536
#: Answers kept for a TCP connection whose robot does not read them [bytes]: sent before the next
#: answer; beyond this, answers to it are dropped (its robot is not reading them).
MAX_UNSENT_BYTES = 4096


class Source(Protocol):
    """A stream of raw protocol lines."""

    name: str

    def read(self, timeout_s: float) -> list[Arrival] | None:
        """Lines that arrived within ``timeout_s``; [] if none; None once the source has ended."""

    def reply(self, line: bytes) -> None:
        """Send ``line`` back to whoever sent the last lines, where the link goes both ways (the
        start pose's answer, docs/live_protocol.md); a one-way source drops it."""

    def close(self) -> None:
        """Release the socket, port or file."""


class LineFramer:
    """Splits a byte stream into lines; a run of more than :data:`MAX_LINE_BYTES` without a newline
    is passed on as one over-long line (the parser rejects it) and dropped up to the next newline."""

    def __init__(self) -> None:
        self._buf = b""
        self._skipping = False

    def feed(self, data: bytes, t_s: float) -> list[Arrival]:
        """Lines completed by ``data``."""
        parts = (self._buf + data).split(b"\n")
        self._buf = parts.pop()
        out: list[Arrival] = []
        for p in parts:
            if self._skipping:
                self._skipping = False
                continue
            out.append((t_s, p))
        if len(self._buf) > MAX_LINE_BYTES:
            if not self._skipping:
                out.append((t_s, self._buf[: MAX_LINE_BYTES + 1]))
            self._buf, self._skipping = b"", True
        return out


class FdSource:
    """Lines from a readable file descriptor: standard input, a pipe, a pseudo-terminal."""

    def __init__(self, fd: int, name: str) -> None:
        self.name, self._fd, self._framer = name, fd, LineFramer()

    def read(self, timeout_s: float) -> list[Arrival] | None:
        """See :meth:`Source.read`."""
        ready, _, _ = select.select([self._fd], [], [], timeout_s)
        if not ready:
            return []
        data = os.read(self._fd, CHUNK_BYTES)
        t = time.perf_counter()
        if not data:
            tail = self._framer.feed(b"\n", t) if self._framer._buf else []
            return tail or None
        return self._framer.feed(data, t)

    def reply(self, line: bytes) -> None:
        """A pipe goes one way: nothing is sent back."""

    def close(self) -> None:
        """Nothing to release: the descriptor belongs to whoever opened it."""


class UdpSource:
    """Datagrams received on a bound UDP socket; each holds one or more lines."""

    def __init__(self, host: str, port: int) -> None:
        self.name = f"udp://{host}:{port}"
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise ArenalocError(f"{self.name}: cannot bind ({exc.strerror})") from None
        self.port = self._sock.getsockname()[1]
        self._sock.setblocking(False)
        self._peer: tuple | None = None

    def read(self, timeout_s: float) -> list[Arrival] | None:
        """See :meth:`Source.read`; drains every datagram already queued."""
        ready, _, _ = select.select([self._sock], [], [], timeout_s)
        out: list[Arrival] = []
        while ready:
            try:
                data, self._peer = self._sock.recvfrom(CHUNK_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. an ICMP error queued on the socket: not fatal, read on next time
                break
            t = time.perf_counter()
            out.extend((t, line) for line in data.split(b"\n") if line)
        return out

    def reply(self, line: bytes) -> None:
        """One datagram to the address the last datagram came from (lost, as UDP may lose it)."""
        if self._peer is not None:
            try:
                self._sock.sendto(line, self._peer)
            except OSError:
                pass

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


class TcpSource:
    """A listening TCP socket: robots (or anything else) connect and stream lines. Every
    connection is read as it has data, so a client that connects and stays silent (or a robot's
    stale connection) never holds up another; each has its own line framing."""

    def __init__(self, host: str, port: int) -> None:
        self.name = f"tcp://{host}:{port}"
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._server.bind((host, port))
        except OSError as exc:
            self._server.close()
            raise ArenalocError(f"{self.name}: cannot bind ({exc.strerror})") from None
        self._server.listen(8)
        self.port = self._server.getsockname()[1]
        self._conns: dict[socket.socket, LineFramer] = {}
        self._unsent: dict[socket.socket, bytes] = {}  # answers that did not fit, per connection
        self._last: socket.socket | None = None

    def read(self, timeout_s: float) -> list[Arrival] | None:
        """See :meth:`Source.read`: the lines completed on any connection."""
        ready, _, _ = select.select([self._server, *self._conns], [], [], timeout_s)
        out: list[Arrival] = []
        for sock in ready:
            if sock is self._server:
                try:
                    conn, _ = self._server.accept()
                except OSError:
                    continue
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                # Never waits: it is read when select says so, and answered as far as it takes
                # (a robot that does not read its answers must not stop the loop, see reply).
                conn.setblocking(False)
                self._conns[conn] = LineFramer()
                continue
            try:
                data = sock.recv(CHUNK_BYTES)
            except (BlockingIOError, InterruptedError):
                continue
            except ConnectionResetError:
                # A reset (a robot that closed with our answer unread, or aborted) loses nothing
                # received: Linux keeps the bytes that came before it, and recv returns them
                # first and raises only once they are read. What the robot had not sent yet
                # is lost on its side (docs/live_protocol.md: half-close, read, then close).
                data = b""
            except OSError:
                data = b""
            t = time.perf_counter()
            framer = self._conns[sock]
            if not data:  # the client went away: its unfinished line ends with it
                out.extend(framer.feed(b"\n", t) if framer._buf else [])
                del self._conns[sock]
                self._unsent.pop(sock, None)
                sock.close()
                if self._last is sock:
                    self._last = None
                continue
            lines = framer.feed(data, t)
            if lines:
                self._last = sock
            out.extend(lines)
        return out

    def reply(self, line: bytes) -> None:
        """Send ``line`` on the connection the last lines came from, without waiting: a robot that
        never reads its answers would otherwise stop the loop for good once the socket buffers
        are full (about 140000 answers). What does not fit goes before the next answer, so the
        robot reads whole lines; past :data:`MAX_UNSENT_BYTES` waiting, answers are dropped."""
        sock = self._last
        if sock is None:
            return
        unsent = self._unsent.get(sock, b"")
        if len(unsent) + len(line) <= MAX_UNSENT_BYTES:
            unsent += line
        try:
            sent = sock.send(unsent)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:  # the connection is gone: read notices and closes it
            return
        self._unsent[sock] = unsent[sent:]

    def close(self) -> None:
        """Close the connections and the listening socket."""
        for conn in self._conns:
            conn.close()
        self._conns.clear()
        self._unsent.clear()
        self._server.close()


class SerialSource:
    """A serial port through pyserial (``pip install arenaloc[live]``)."""

    def __init__(self, device: str, baud: int) -> None:
        try:
            import serial
        except ImportError:
            raise ArenalocError("serial sources need pyserial: pip install 'arenaloc[live]'") from None
        self.name = f"serial://{device}?baud={baud}"
        try:
            self._port = serial.Serial(device, baudrate=baud, timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ArenalocError(f"{self.name}: cannot open ({exc})") from None
        self._framer = LineFramer()

    def read(self, timeout_s: float) -> list[Arrival] | None:
        """See :meth:`Source.read`; None when the port goes away (unplugged)."""
        import serial

        try:
            ready, _, _ = select.select([self._port.fileno()], [], [], timeout_s)
            if not ready:
                return []
            data = self._port.read(max(1, self._port.in_waiting))
        except (serial.SerialException, OSError):
            return None
        return self._framer.feed(data, time.perf_counter())

    def reply(self, line: bytes) -> None:
        """Write ``line`` to the port."""
        try:
            self._port.write(line)
        except Exception:  # noqa: BLE001 - an unplugged port is noticed by read, not here
            pass

    def close(self) -> None:
        """Close the port."""
        self._port.close()


class ReplaySource:
    """A recorded log played through the same path as a robot's lines, at ``speed`` times real
    time (``inf``: as fast as the loop takes them), paced on the messages' own times."""

    def __init__(self, path: Path, speed: float, config, init: str = "gt") -> None:  # noqa: ANN001 - EstimatorConfig
        from ..io import load_log
        from .rehearsal import rehearsal_from_log

        if not speed > 0:
            raise ArenalocError(f"replay:{path}: speed must be > 0, got {speed}")
        self.name = f"replay:{path}?speed={speed:g}"
        log = load_log(path, config)
        self._lines = [format_message(m).rstrip("\n").encode("ascii") for m in rehearsal_from_log(log, config, init).messages]
        self._times = [float(m.split(b",")[2]) for m in self._lines]
        self._speed = speed
        self._next = 0
        self._t0_wall: float | None = None

    def read(self, timeout_s: float) -> list[Arrival] | None:
        """See :meth:`Source.read`: the lines whose time has come."""
        if self._next >= len(self._lines):
            return None
        now = time.perf_counter()
        if self._t0_wall is None:
            self._t0_wall = now
        if self._speed == float("inf"):
            batch = self._lines[self._next:self._next + 256]
            self._next += len(batch)
            t = time.perf_counter()
            return [(t, line) for line in batch]
        due_s = self._times[self._next] - self._times[0]
        wait = self._t0_wall + due_s / self._speed - now
        if wait > 0:
            time.sleep(min(wait, timeout_s))
            if wait > timeout_s:
                return []
        t = time.perf_counter()
        limit = self._times[0] + (t - self._t0_wall) * self._speed
        out: list[Arrival] = []
        while self._next < len(self._lines) and self._times[self._next] <= limit:
            out.append((t, self._lines[self._next]))
            self._next += 1
        return out

    def reply(self, line: bytes) -> None:
        """A replay does not listen: nothing is sent back."""

    def close(self) -> None:
        """Nothing to release."""


@dataclass(frozen=True)
class Address:
    """A parsed ``udp://`` or ``tcp://`` address."""

    scheme: str
    host: str
    port: int


def parse_address(url: str, schemes: tuple[str, ...] = ("udp", "tcp"), option: str = "") -> Address:
    """``udp://HOST:PORT`` (or another of ``schemes``) as an :class:`Address`; one clear error otherwise,
    naming the command-line ``option`` that gave it when there is one."""
    where = f"{option} {url!r}" if option else repr(url)
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in schemes or not parts.hostname or port is None:
        raise ArenalocError(f"{where}: expected {' or '.join(s + '://HOST:PORT' for s in schemes)}")
    host = parts.hostname
    # An address no socket can reach would take every record and deliver none: refuse it here.
    if all(c.isdigit() or c == "." for c in host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise ArenalocError(f"{where}: {host} is not an IPv4 address") from None
    else:
        try:
            socket.getaddrinfo(host, port, socket.AF_INET)
        except (OSError, UnicodeError):
            raise ArenalocError(f"{where}: unknown host {host}") from None
    return Address(parts.scheme, host, port)


def open_source(spec: str, config, init: str = "gt") -> Source:  # noqa: ANN001 - EstimatorConfig
    """The source named by ``spec``: ``-``, ``udp://H:P``, ``tcp://H:P``, ``serial:///dev/X?baud=B``
    or ``replay:LOG?speed=F`` (``init`` chooses a replay's start pose, as for ``arenaloc run``)."""
    import sys

    if spec == "-":
        return FdSource(sys.stdin.fileno(), "stdin")
    if spec.startswith(("udp://", "tcp://")):
        a = parse_address(spec, option="--source")
        return UdpSource(a.host, a.port) if a.scheme == "udp" else TcpSource(a.host, a.port)
    if spec.startswith("serial://"):
        parts = urlsplit(spec)
        query = parse_qs(parts.query)
        try:
            baud = int(query.get("baud", ["115200"])[0])
        except ValueError:
            raise ArenalocError(f"{spec!r}: baud must be an integer") from None
        if not parts.path:
            raise ArenalocError(f"{spec!r}: expected serial:///dev/PORT?baud=B")
        return SerialSource(parts.path, baud)
    if spec.startswith("replay:"):
        path, _, query = spec[len("replay:"):].partition("?")
        try:
            speed = float(parse_qs(query).get("speed", ["1"])[0])
        except ValueError:
            raise ArenalocError(f"{spec!r}: speed must be a number or inf") from None
        return ReplaySource(Path(path), speed, config, init)
    raise ArenalocError(f"--source {spec!r}: expected -, udp://H:P, tcp://H:P, serial:///dev/X?baud=B or replay:LOG?speed=F")


#: Lines a :class:`ReadAhead` hands on per read once the filter is ready (the loop ticks between).
READY_BATCH = 256


class ReadAhead:
    """A source read on a thread of its own from the moment it is opened until :meth:`ready`, so
    that nothing sent while the filter gets ready (numba compiling it: a minute on a first run) is
    lost to a full socket buffer or a robot's unanswered first lines; afterwards the lines kept
    come first, in arrival order and with their arrival times, then the source's own.

    It is a :class:`Source` itself.
    """

    def __init__(self, source: Source) -> None:
        self.name, self._source = source.name, source
        self._kept: list[Arrival] = []
        self._ended = False
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._drain, name="arenaloc-read-ahead", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        try:
            while not self._stop.is_set():
                batch = self._source.read(0.02)
                if batch is None:
                    self._ended = True
                    return
                self._kept.extend(batch)
        except BaseException as exc:  # noqa: BLE001 - raised again by read, on the loop's thread
            self._error = exc

    def ready(self) -> int:
        """Stop reading ahead (the loop reads from now on); the number of lines kept meanwhile."""
        self._stop.set()
        self._thread.join()
        return len(self._kept)

    def read(self, timeout_s: float) -> list[Arrival] | None:
        """See :meth:`Source.read`: the kept lines first, then the source's."""
        if self._thread.is_alive():
            self.ready()
        if self._kept:
            out = self._kept[:READY_BATCH]
            del self._kept[:READY_BATCH]
            return out
        if self._error is not None:
            error, self._error = self._error, None
            raise error
        if self._ended:
            return None
        return self._source.read(timeout_s)

    def reply(self, line: bytes) -> None:
        """See :meth:`Source.reply`."""
        self._source.reply(line)

    def close(self) -> None:
        """Stop reading ahead and close the source."""
        self._stop.set()
        self._thread.join()
        self._source.close()


def start_reading(spec: str, config, init: str = "gt", status: IO[str] | None = None) -> ReadAhead:  # noqa: ANN001
    """Open the source ``spec`` (as :func:`open_source`) and start keeping what it sends: the
    first step of ``arenaloc live``, before the filter is imported or compiled; says so on ``status``."""
    source = ReadAhead(open_source(spec, config, init))
    if status is not None:
        status.write(f"live: reading {source.name}; getting the filter ready (readings that arrive meanwhile "
                     "are kept and applied once it is)\n")
        status.flush()
    return source
