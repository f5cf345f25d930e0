"""MAVLink 2 message signing: the shared key and its persistent timestamp.

The key file holds the 32-byte secret, either raw or as 64 hexadecimal characters. Signing
timestamps (10 microsecond units since 2015-01-01) must strictly increase per link across
restarts (mavlink.io message-signing guide), so the newest one used is kept beside the key in
``<key_file>.timestamp`` and a restarted process starts above it, or above the clock if that
is later.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z


class SigningKeyError(ValueError):
    """A key file that cannot be used."""


@dataclass(frozen=True)
class SigningKey:
    """A signing secret and where its timestamp persists."""

    secret: bytes
    timestamp_file: Path

    @classmethod
    def load(cls, key_file: str | Path) -> "SigningKey":
        path = Path(key_file)
        try:
            raw = path.read_bytes()
        except OSError as error:
            raise SigningKeyError(f"{path}: cannot read the signing key: {error.strerror}") from None
        text = raw.strip()
        if len(text) == 64:
            try:
                secret = bytes.fromhex(text.decode("ascii"))
            except (UnicodeDecodeError, ValueError):
                raise SigningKeyError(f"{path}: 64 characters but not hexadecimal") from None
        elif len(raw) == 32:
            secret = raw
        else:
            raise SigningKeyError(f"{path}: a signing key is 32 bytes or 64 hexadecimal characters")
        return cls(secret=secret, timestamp_file=path.with_name(path.name + ".timestamp"))

    def initial_timestamp(self) -> int:
        """Above both the clock and the newest timestamp used before (10 us units since 2015)."""
        clock = int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)
        try:
            stored = int(self.timestamp_file.read_text().strip())
        except (OSError, ValueError):
            stored = 0
        return max(clock, stored + 1)

    def save_timestamp(self, timestamp: int) -> None:
        """Keep the newest timestamp used, for the next start."""
        try:
            previous = int(self.timestamp_file.read_text().strip())
        except (OSError, ValueError):
            previous = 0
        self.timestamp_file.write_text(f"{max(previous, int(timestamp))}\n")
