"""A UDP relay that the simulated world puts between the vehicle's MAVLink link and the ground station, so that a
fault can cut the radio link (`--fault gcs-loss@T:D`) without touching the flight code.

The vehicle's link `udpout:HOST:PORT` is rewritten to `udpout:127.0.0.1:<relay port>`; the relay forwards what the
vehicle sends to HOST:PORT and what comes back to the vehicle. While blocked, both directions are dropped.

The relay is served from the SITL's loop thread after every tick, so it is a link of bounded capacity: at most
`max_per_service` datagrams per direction per call (MAX_PER_SERVICE = 64: ~20 000 datagrams/s at the SITL's ~320
ticks/s, far above any ground station's traffic). Beyond that, datagrams wait in the socket's buffer and the kernel
drops what overflows it, as a saturated radio link would; a flood at the ground-station side then costs the loops a
bounded time per tick instead of all of it.
"""

from __future__ import annotations

import select
import socket

MAX_PER_SERVICE = 64  # datagrams per direction per service() call (see the module docstring)


class UdpRelay:
    def __init__(self, target: tuple[str, int], max_per_service: int = MAX_PER_SERVICE):
        self.target = target
        self.max_per_service = max_per_service
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.vehicle_side.setblocking(False)
        self.gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_side.bind(("127.0.0.1", 0))
        self.gcs_side.setblocking(False)
        self.vehicle_addr: tuple[str, int] | None = None
        self.blocked = False
        self.forwarded = 0
        self.dropped = 0
        self._vehicle_fd = self.vehicle_side.fileno()
        self._gcs_fd = self.gcs_side.fileno()
        self._poll = select.poll()
        self._poll.register(self._vehicle_fd, select.POLLIN)
        self._poll.register(self._gcs_fd, select.POLLIN)

    @property
    def port(self) -> int:
        return self.vehicle_side.getsockname()[1]

    def service(self) -> None:
        """Forward what is waiting, both ways, at most max_per_service datagrams each (dropped while blocked).

        One poll(0) first: served after every tick, the relay mostly finds nothing, and a poll is one cheap
        system call where two failing recvfrom are two raised exceptions."""
        ready = self._poll.poll(0)
        if not ready:
            return
        fds = [fd for fd, _ in ready]
        if self._vehicle_fd in fds:
            self._from_vehicle()
        if self._gcs_fd in fds:
            self._from_gcs()

    def _from_vehicle(self) -> None:
        for _ in range(self.max_per_service):
            try:
                data, addr = self.vehicle_side.recvfrom(65536)
            except BlockingIOError:
                break
            self.vehicle_addr = addr
            self._pass(self.gcs_side, data, self.target)

    def _from_gcs(self) -> None:
        for _ in range(self.max_per_service):
            try:
                data, _ = self.gcs_side.recvfrom(65536)
            except BlockingIOError:
                break
            if self.vehicle_addr is not None:
                self._pass(self.vehicle_side, data, self.vehicle_addr)

    def _pass(self, sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        if self.blocked:
            self.dropped += 1
            return
        try:
            sock.sendto(data, addr)
            self.forwarded += 1
        except OSError:  # nobody listening (ICMP refused) is what a radio link would show as loss
            self.dropped += 1

    def close(self) -> None:
        self.vehicle_side.close()
        self.gcs_side.close()


def relay_links(links: list[str]) -> tuple[list[str], list[UdpRelay]]:
    """Put a relay in front of every `udpout:` link (others pass unchanged)."""
    out, relays = [], []
    for url in links:
        if url.startswith("udpout:"):
            host, _, port = url[len("udpout:"):].rpartition(":")
            relay = UdpRelay((host, int(port)))
            relays.append(relay)
            out.append(f"udpout:127.0.0.1:{relay.port}")
        else:
            out.append(url)
    return out, relays
