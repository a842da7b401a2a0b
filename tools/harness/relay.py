"""Faults on a UDP link, for tests and tools/bench/faults.py: a relay that loses, delays or duplicates datagrams.

    vehicle --udpout--> [relay: listen_port] --> autopilot (udpin, target_port)
    vehicle <---------- [relay]              <-- autopilot's replies

The relay listens where the vehicle sends, forwards each datagram to the autopilot from a socket of its
own (so the autopilot's replies come back to it), and sends those replies on to the vehicle's address.
Each datagram, either way, is lost with probability ``loss`` and otherwise delivered ``delay_s`` later.
Seeded: the same seed loses the same datagrams of the same stream. With ``capture``, it keeps what the
autopilot sent (a replay attack's material).
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import subprocess
import threading
import time


def stop_processes(procs: list[subprocess.Popen], grace_s: float = 5.0) -> None:
    """Stop exactly these processes, by their pids: SIGTERM to all, then SIGKILL to any still up after
    grace_s (tests and benchmarks clean up what they started, and nothing else)."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(grace_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


class Relay:
    def __init__(self, listen_port: int, target_port: int, loss: float = 0.0, delay_s: float = 0.0,
                 seed: int = 0, host: str = "127.0.0.1", capture: bool = False) -> None:
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {loss}")
        if delay_s < 0.0:
            raise ValueError(f"delay_s must be >= 0, got {delay_s}")
        self.loss, self.delay_s = loss, delay_s
        self.rng = random.Random(seed)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the vehicle's side
        self.front.bind((host, listen_port))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the autopilot's side
        self.back.bind((host, 0))
        self.target = (host, target_port)
        self.vehicle: tuple[str, int] | None = None
        self.passed = self.lost = 0
        self.captured: list[bytes] | None = [] if capture else None  # what the autopilot sent, for a replay
        self._queue: list[tuple[float, int, socket.socket, bytes, tuple[str, int]]] = []
        self._n = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _offer(self, sock: socket.socket, data: bytes, to: tuple[str, int]) -> None:
        if self.loss and self.rng.random() < self.loss:
            self.lost += 1
            return
        self.passed += 1
        if self.delay_s <= 0.0:
            sock.sendto(data, to)
            return
        self._n += 1
        heapq.heappush(self._queue, (time.monotonic() + self.delay_s, self._n, sock, data, to))

    def _run(self) -> None:
        while not self._stop.is_set():
            timeout = 0.01
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0][0] - time.monotonic()))
            r, _, _ = select.select([self.front, self.back], [], [], timeout)
            for sock in r:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self.front:
                    self.vehicle = addr
                    self._offer(self.back, data, self.target)
                elif self.vehicle is not None:
                    if self.captured is not None:
                        self.captured.append(data)
                    self._offer(self.front, data, self.vehicle)
            now = time.monotonic()
            while self._queue and self._queue[0][0] <= now:
                _, _, sock, data, to = heapq.heappop(self._queue)
                try:
                    sock.sendto(data, to)
                except OSError:
                    pass

    def inject(self, data: bytes) -> None:
        """A datagram of the test's own, to the autopilot from the relay's socket: from the vehicle's address, as
        the autopilot sees it (a forger on the path, or one that spoofs the source address)."""
        self.back.sendto(data, self.target)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.front.close()
        self.back.close()
