"""The MAVLink 2 signing key: read from a file, checked, never echoed."""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

from drivers.mavlink.dialect import SIGNING_KEY_LEN
from drivers.mavlink.errors import MavlinkConfigError

#: Largest key file read [bytes]; a key file is 32 raw bytes or 64 hex digits and a newline.
MAX_KEY_FILE_BYTES = 1024


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte key in `path`: 32 raw bytes, or 64 hexadecimal digits (whitespace ignored).

    Raises
    ------
    MavlinkConfigError
        One line that names the file and what is wrong with it, never its content: missing or
        unreadable, readable by every user (mode o+r), not a regular file, too long, or not a
        key of the right length.
    """
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise MavlinkConfigError(
            f"cannot read the MAVLink signing key {p}: {exc.strerror or exc}"
        ) from None
    if not stat.S_ISREG(st.st_mode):
        raise MavlinkConfigError(f"MAVLink signing key {p} is not a regular file")
    if st.st_mode & stat.S_IROTH:
        raise MavlinkConfigError(
            f"MAVLink signing key {p} is readable by every user (chmod o-r {p})"
        )
    try:
        with p.open("rb") as fh:
            raw = fh.read(MAX_KEY_FILE_BYTES + 1)
    except OSError as exc:
        raise MavlinkConfigError(
            f"cannot read the MAVLink signing key {p}: {exc.strerror or exc}"
        ) from None
    if len(raw) > MAX_KEY_FILE_BYTES:
        raise MavlinkConfigError(f"MAVLink signing key {p} is longer than {MAX_KEY_FILE_BYTES} B")
    if len(raw) == SIGNING_KEY_LEN:
        return raw
    try:
        key = bytes.fromhex(raw.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != SIGNING_KEY_LEN:
        raise MavlinkConfigError(
            f"MAVLink signing key {p} must hold {SIGNING_KEY_LEN} raw bytes or "
            f"{2 * SIGNING_KEY_LEN} hex digits"
        )
    return key


def write_signing_key(path: str | Path) -> None:
    """Write a new random key to `path` as 64 hex digits, mode 0600 (fails if it exists)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as fh:
        fh.write(secrets.token_hex(SIGNING_KEY_LEN) + "\n")
