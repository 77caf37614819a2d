"""Which addresses hsastudy may listen on: loopback, unless another is allowed explicitly."""

from __future__ import annotations

import ipaddress
import socket

from hsastudy.errors import HsaStudyError


def listen_ip(host: str, label: str, purpose: str, allow_remote: bool) -> str:
    """The IP address host resolves to, if it is loopback or allow_remote; else HsaStudyError
    (remedy allow_remote). label: how the user wrote the address (for the message); purpose:
    what would listen there ("listening", "serving the trial")."""
    try:
        ip = ipaddress.ip_address(socket.gethostbyname(host))
    except (OSError, ValueError):
        raise HsaStudyError(f"{label}: cannot resolve {host!r}") from None
    if not ip.is_loopback and not allow_remote:
        raise HsaStudyError(
            f"{label}: {ip} is not a loopback address; {purpose} on another interface must be "
            "allowed explicitly",
            remedy="allow_remote",
        )
    return str(ip)


def interfaces_bound(ip: str) -> str:
    """Which interfaces a socket bound to ip listens on, for the operator to read: the address
    itself, or for 0.0.0.0 / :: every network interface of this machine by name."""
    if not ipaddress.ip_address(ip).is_unspecified:
        return ip
    try:
        names = [name for _, name in socket.if_nameindex()]
    except OSError:
        names = []
    listed = ", ".join(names) if names else "names unknown"
    return f"{ip}, which is every network interface of this machine ({listed})"
