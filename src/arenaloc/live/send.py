"""``arenaloc send``: play a log as a robot would, optionally late and lossy, for tests and rehearsal.

The messages are :func:`arenaloc.live.rehearsal.rehearsal_from_log`'s (start pose, readings,
ground truth). Each is sent when its time comes at ``speed`` times real time; with
``delay_tof_ms`` every ToF reading is held back by a uniform random 0..delay_tof_ms (its
timestamp unchanged, as a slow sensor bus does), and with ``drop`` each reading or
ground-truth row is lost with that probability (the start pose never is).

Over TCP it ends a connection as docs/live_protocol.md asks of a robot: ``live`` answers the
start pose on the connection, and a socket closed with that answer unread is reset, which makes
the kernel throw away every byte it had not sent yet (most of a log sent at ``--speed inf``). So
the sender half-closes (``shutdown(SHUT_WR)``: the receiver reads to the end of the data, then
end of stream) and reads, ignoring them, the answers until the receiver closes its side too.
"""

from __future__ import annotations

import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import EstimatorConfig
from ..errors import ArenalocError
from ..io import load_log
from .protocol import POSE, format_message
from .rehearsal import rehearsal_from_log
from .sources import parse_address


@dataclass(frozen=True)
class SendSummary:
    """What :func:`send_log` sent.

    Attributes
    ----------
    to : str
        Destination.
    sent, dropped, delayed : int
        Messages sent, dropped on purpose, and ToF readings delayed.
    wall_s : float
        Wall time of the sending (over TCP, until the receiver closed the connection).
    delivered : bool or None
        Over TCP: whether the receiver read to the end and closed its side within
        :data:`DRAIN_TIMEOUT_S` (False: the connection was closed anyway, and lines the receiver
        had not read yet may be lost). None for UDP and standard output, which do not tell.
    """

    to: str
    sent: int
    dropped: int
    delayed: int
    wall_s: float
    delivered: bool | None = None

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {"to": self.to, "sent": self.sent, "dropped": self.dropped, "delayed": self.delayed,
                "wall_s": self.wall_s, "delivered": self.delivered}


#: How long a TCP sender waits, once everything is sent, for the receiver to read it all and close
#: the connection [s]. ``live`` reads on while it compiles, so this only runs out for a receiver
#: that stopped reading or never closes.
DRAIN_TIMEOUT_S = 60.0


def schedule(lines: list[tuple[float, bool, str]], delay_tof_ms: float, drop: float,
             rng: np.random.Generator) -> tuple[list[tuple[float, str]], int, int]:
    """Send times (log clock) and lines after lateness and loss; ``lines`` are ``(t_s, is_tof, line)``
    with the start pose first. Returns the schedule in send order, the drop count and the delay count."""
    out: list[tuple[float, int, str]] = []
    dropped = delayed = 0
    for k, (t, is_tof, line) in enumerate(lines):
        if k > 0 and drop > 0 and rng.random() < drop:
            dropped += 1
            continue
        due = t
        if is_tof and delay_tof_ms > 0:
            due = t + rng.uniform(0.0, delay_tof_ms) * 1e-3
            delayed += 1
        out.append((due, k, line))
    out.sort()
    return [(due, line) for due, _, line in out], dropped, delayed


def send_log(path: str | Path, to: str, config: EstimatorConfig, speed: float = 1.0, delay_tof_ms: float = 0.0,
             drop: float = 0.0, seed: int = 0, init: str = "gt", truth: bool = True) -> SendSummary:
    """Send the log at ``path`` to ``to`` (``udp://H:P``, ``tcp://H:P`` or ``-`` for stdout); see the module docstring."""
    if not speed > 0:
        raise ArenalocError(f"--speed must be > 0, got {speed}")
    if not 0 <= drop < 1:
        raise ArenalocError(f"--drop must be in [0, 1), got {drop}")
    if delay_tof_ms < 0:
        raise ArenalocError(f"--delay-tof must be >= 0 ms, got {delay_tof_ms}")
    log = load_log(path, config)
    tof = {s.stream for s in config.tof.sensors}
    messages = rehearsal_from_log(log, config, init, truth).messages
    lines = [(m.t_s, m.kind in tof, format_message(m)) for m in messages]
    plan, dropped, delayed = schedule(lines, delay_tof_ms, drop, np.random.default_rng(seed))
    assert messages[0].kind == POSE
    write, close = open_destination(to)
    start = time.perf_counter()
    delivered = None
    t0 = plan[0][0]
    try:
        for due, line in plan:
            if speed != float("inf"):
                wait = start + (due - t0) / speed - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            try:
                write(line.encode("ascii"))
            except (BrokenPipeError, ConnectionResetError):  # the reader went away (e.g. `| head`): stop sending
                break
    finally:
        delivered = close()
    return SendSummary(to, len(plan), dropped, delayed, time.perf_counter() - start, delivered)


def open_destination(to: str) -> tuple[Callable[[bytes], object], Callable[[], bool | None]]:
    """``(write, close)`` for ``to`` (``-``, ``udp://H:P`` or ``tcp://H:P``): ``write`` sends bytes;
    ``close`` ends the link and says whether the receiver confirmed it read everything (TCP: it
    closed its side after the data, :func:`close_tcp`; None where a link cannot tell)."""
    if to == "-":
        out = sys.stdout.buffer
        return (lambda b: (out.write(b), out.flush())), (lambda: None)
    a = parse_address(to, option="--to")
    if a.scheme == "udp":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        return (lambda b: _send_datagram(sock, b, (a.host, a.port))), (lambda: sock.close())
    try:
        sock = socket.create_connection((a.host, a.port), timeout=5.0)
    except OSError as exc:
        raise ArenalocError(f"{to}: cannot connect ({exc.strerror or exc})") from None
    # The timeout was for connecting: a receiver busy for a while (applying what it kept while
    # compiling) makes writes wait, as a robot's would, not fail.
    sock.settimeout(None)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock.sendall, (lambda: close_tcp(sock))


def close_tcp(sock: socket.socket, timeout_s: float = DRAIN_TIMEOUT_S) -> bool:
    """End a TCP connection without losing what is still on its way (see the module docstring):
    half-close, read and drop the receiver's answers until it closes (or ``timeout_s`` passes),
    then close. True if the receiver closed its side, so it had read every byte sent."""
    closed = False
    try:
        sock.shutdown(socket.SHUT_WR)
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            sock.settimeout(left)
            if not sock.recv(4096):
                closed = True
                break
    except OSError:  # reset, or the timeout: nothing more can be done for the bytes in flight
        pass
    finally:
        sock.close()
    return closed


def _send_datagram(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
    try:
        sock.sendto(data, addr)
    except OSError:  # nobody listening (ICMP refused) or buffer full: a robot's datagram is lost too
        pass
