"""The shared key of a real-time link, and which addresses need one.

A link on a loopback address (``127.0.0.0/8``, ``localhost``) may run without a key: the
session handshake then keeps other local processes from steering the plant (see
``docs/realtime.md``, "Threat model"). Any other address (``0.0.0.0``, a LAN address, a
host name that resolves off the machine) needs the same ``--key-file`` on both sides:
every packet then carries an HMAC-SHA256 under that key (:mod:`.packet`).

A key file holds the key's bytes; surrounding whitespace (a final newline) is not part of
the key. It must be a regular file of 16 to 4096 bytes: ``head -c 32 /dev/urandom | base64
> link.key`` makes a good one.
"""

from __future__ import annotations

import ipaddress
import os
import socket
import stat

from ..errors import ConfigError

__all__ = ["MIN_KEY_BYTES", "MAX_KEY_BYTES", "load_key", "is_loopback", "require_key",
           "key_file_warning"]

MIN_KEY_BYTES = 16
MAX_KEY_BYTES = 4096


def load_key(path: str, option: str = "--key-file") -> bytes:
    """The key in ``path``; :class:`ConfigError` naming ``option`` if it is not usable."""
    if not path:
        raise ConfigError(option, "expected the path of a key file, got ''")
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ConfigError(option, f"cannot read {path!r}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(option, f"{path!r} is not a regular file")
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_KEY_BYTES + 1)
    except OSError as exc:
        raise ConfigError(option, f"cannot read {path!r}: {exc.strerror or exc}") from None
    if len(data) > MAX_KEY_BYTES:
        raise ConfigError(option, f"{path!r} is larger than {MAX_KEY_BYTES} bytes: not a "
                                  f"key file")
    key = data.strip()
    if len(key) < MIN_KEY_BYTES:
        raise ConfigError(option, f"the key in {path!r} has {len(key)} bytes, fewer than "
                                  f"{MIN_KEY_BYTES} (e.g. head -c 32 /dev/urandom | base64 "
                                  f"> {path})")
    return key


def key_file_warning(path: str) -> str | None:
    """A warning if other users may read the key file, else None."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if mode & (stat.S_IRGRP | stat.S_IROTH):
        return f"the key file {path!r} is readable by other users (chmod 600 {path})"
    return None


def is_loopback(host: str, option: str) -> bool:
    """Whether every IPv4 address ``host`` stands for is a loopback address."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except OSError as exc:
        raise ConfigError(option, f"cannot resolve {host!r}: {exc}") from None
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


def require_key(host: str, port: int, key: bytes | None, option: str) -> None:
    """Refuse a non-loopback address without a key (exit 2 naming ``option``)."""
    if key is None and not is_loopback(host, option):
        raise ConfigError(option, f"udp://{host}:{port} is not a loopback address: a link "
                                  f"beyond this machine needs a shared key on both sides "
                                  f"(--key-file)")
