"""MAVLink 2 signing keys: reading a key file and setting up a pymavlink connection.

A key file holds the 32-byte secret key either as 64 hexadecimal characters (one line, the
form `openssl rand -hex 32` writes) or as exactly 32 raw bytes. Anything else is an error: a
passphrase would be a different key on the autopilot's side (MAVProxy and QGroundControl hash
theirs with SHA-256; hash it the same way and store the hex).
"""

from __future__ import annotations

import os
import stat

from diffwam_exec.errors import InvalidArgumentError

KEY_BYTES = 32


def read_signing_key(path: str | os.PathLike) -> bytes:
    """The 32-byte key in ``path``; ``InvalidArgumentError`` naming the file if it is missing,
    malformed, or readable by others (a key anyone on the machine can read signs nothing)."""
    path = os.fspath(path)
    try:
        mode = os.stat(path).st_mode
        with open(path, "rb") as handle:
            data = handle.read(4 * KEY_BYTES + 2)
    except OSError as error:
        raise InvalidArgumentError(f"signing key {path}: {error.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise InvalidArgumentError(f"signing key {path} is readable by group or others: chmod 600 it")
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == KEY_BYTES:
        return data
    raise InvalidArgumentError(f"signing key {path}: expected {2 * KEY_BYTES} hex characters or {KEY_BYTES} raw "
                               f"bytes, got {len(data)} bytes")


def setup_signing(connection, key: bytes, require_signed: bool) -> None:
    """Sign everything ``connection`` (a pymavlink connection) sends with ``key``; accept only
    correctly signed messages if ``require_signed``; otherwise pymavlink's callback accepts
    unsigned messages too (and, as pymavlink calls it for them as well, wrongly signed ones:
    require signing wherever signing matters)."""
    if not isinstance(key, bytes) or len(key) != KEY_BYTES:
        raise InvalidArgumentError(f"a signing key is {KEY_BYTES} bytes")
    accept_unsigned = None if require_signed else (lambda _mav, _message_id: True)
    connection.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=accept_unsigned)
