"""A throwaway test bed of Linux network namespaces: hosts joined by a bridge.

Every name carries a random tag and every address lives only inside namespaces this
creates; :meth:`TestBed.close` deletes them all (so does the context manager).
"""

from __future__ import annotations

import shutil
import subprocess
import uuid
from types import TracebackType

SUBNET = "10.213.{net}.{host}"


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=20)


def netns_unavailable() -> str | None:
    """Why namespaces cannot be used here, or ``None`` if they can."""
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    name = f"brnes-probe-{uuid.uuid4().hex[:6]}"
    try:
        _ip("netns", "add", name)
    except subprocess.CalledProcessError as e:
        return f"ip netns add failed: {e.stderr.strip() or e}"
    _ip("netns", "del", name)
    return None


class NetBed:
    """``hosts`` namespaces, host ``k`` at ``10.213.<net>.<k+1>/24``, each with a veth into a bridge namespace."""

    def __init__(self, hosts: int, net: int = 77) -> None:
        self.tag = uuid.uuid4().hex[:6]
        self.bridge = f"brnes-br-{self.tag}"
        self.hosts = [f"brnes-h{k}-{self.tag}" for k in range(hosts)]
        self.addresses = [SUBNET.format(net=net, host=k + 1) for k in range(hosts)]
        self._made: list[str] = []
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    def _build(self) -> None:
        _ip("netns", "add", self.bridge)
        self._made.append(self.bridge)
        _ip("-n", self.bridge, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.bridge, "link", "set", "br0", "up")
        for k, (ns, addr) in enumerate(zip(self.hosts, self.addresses, strict=True)):
            _ip("netns", "add", ns)
            self._made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
            # veth: eth0 in the host, p<k> in the bridge namespace, enslaved to br0
            _ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", f"p{k}", "netns", self.bridge)
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", self.bridge, "link", "set", f"p{k}", "master", "br0")
            _ip("-n", self.bridge, "link", "set", f"p{k}", "up")

    def link(self, host: int, up: bool) -> None:
        """Take host ``host``'s link down or up (a partition)."""
        _ip("-n", self.hosts[host], "link", "set", "eth0", "up" if up else "down")

    def close(self) -> None:
        """Delete every namespace this made."""
        for ns in reversed(self._made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)
        self._made.clear()

    def __enter__(self) -> NetBed:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def namespaces_left(tag: str) -> list[str]:
    """Namespaces whose name carries ``tag`` (there should be none after close)."""
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=20).stdout
    return [line.split()[0] for line in out.splitlines() if tag in line]
