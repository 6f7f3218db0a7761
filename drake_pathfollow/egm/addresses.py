"""Addresses of an EGM session: where the PC listens, whom it trusts.

A PC that listens on every interface takes EGM datagrams from any network the machine is
on. The check is made on what the name resolves to, not on its spelling: ``0``,
``0.0``, ``0x0``, ``::0`` and ``::ffff:0.0.0.0`` are all the unspecified address.
"""

import ipaddress
import socket

__all__ = ["CheckListenHost", "ResolveHost", "ResolveListenAddress", "ParseHostPort",
           "IsUnspecified"]


def IsUnspecified(address: str) -> bool:
    """True for 0.0.0.0, :: and the IPv4-mapped ::ffff:0.0.0.0 (any scope id)."""
    ip = ipaddress.ip_address(address.split("%", 1)[0])
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_unspecified


def ResolveHost(host: str, port: int = 0, *, what: str = "host") -> list[tuple]:
    """getaddrinfo for a UDP socket; ValueError naming ``what`` when it does not
    resolve. Each entry is (family, sockaddr)."""
    if not host:
        raise ValueError(f"{what} is empty")
    try:
        infos = socket.getaddrinfo(host, int(port), type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as e:
        raise ValueError(f"{what} '{host}' does not resolve: {e}") from e
    return [(info[0], info[4]) for info in infos]


def CheckListenHost(host: str, *, allow_all_interfaces: bool = False) -> None:
    """ValueError when ``host`` is empty, does not resolve, or resolves to the
    unspecified address (every interface) and that is not explicitly allowed."""
    if allow_all_interfaces:
        if host:
            ResolveHost(host, what="listen_host")
        return
    if not host:
        raise ValueError("'' would listen on every interface; give the PC's address "
                         "on the robot network")
    for _, sockaddr in ResolveHost(host, what="listen_host"):
        if IsUnspecified(sockaddr[0]):
            raise ValueError(
                f"'{host}' ({sockaddr[0]}) would listen on every interface; give the "
                "PC's address on the robot network")


def ResolveListenAddress(host: str, port: int, *, allow_all_interfaces: bool = False):
    """(family, sockaddr) to bind for ``host:port``, after :func:`CheckListenHost`."""
    CheckListenHost(host, allow_all_interfaces=allow_all_interfaces)
    if not 0 <= int(port) < 65536:
        raise ValueError(f"listen_port must be in 0..65535, got {port}")
    if not host:
        return socket.AF_INET, ("", int(port))
    return ResolveHost(host, port, what="listen_host")[0]


def ParseHostPort(text: str, *, port_required: bool) -> tuple[str, int]:
    """``HOST:PORT``, ``[IPv6]:PORT`` or, unless ``port_required``, a bare ``HOST`` or
    ``[IPv6]`` / IPv6 literal (port 0). ValueError naming the text otherwise."""
    text = text.strip()
    host, port = text, ""
    if text.startswith("["):
        close = text.find("]")
        if close < 0:
            raise ValueError(f"'{text}': '[' without ']'")
        host, rest = text[1:close], text[close + 1:]
        if rest and not rest.startswith(":"):
            raise ValueError(f"'{text}' is not [HOST]:PORT")
        port = rest[1:]
    elif text.count(":") == 1:
        host, port = text.split(":")
    elif text.count(":") > 1:
        # A bare IPv6 literal has no port (write [addr]:port for one).
        try:
            ipaddress.ip_address(text.split("%", 1)[0])
        except ValueError:
            raise ValueError(f"'{text}' is not HOST:PORT (IPv6: [ADDRESS]:PORT)") from None
    if not host:
        raise ValueError(f"'{text}': no host")
    if not port:
        if port_required:
            raise ValueError(f"'{text}' has no port: give HOST:PORT")
        return host, 0
    if not port.isdigit() or not 0 <= int(port) < 65536:
        raise ValueError(f"'{text}': port must be in 0..65535")
    return host, int(port)
