"""AUTOSAR SecOC for the bench's command frames: a freshness value and a truncated AES-128
CMAC, in the layout of ``cantools.autosar.secoc``.

A secured message (one with ``Freshness`` and ``Mac`` signals) is, in this order:

- the authentic PDU: its first ``SecOCPayloadLength`` bytes (for ``LevelSetpoint``: the E2E
  CRC and counter, the mode and the setpoint), E2E-protected on its own;
- the low ``Freshness.length`` bits of the sender's ``SecOCFreshnessLength``-bit freshness
  counter;
- the leading ``Mac.length`` bits of the AES-128 CMAC (NIST SP 800-38B, RFC 4493) over the
  16-bit ``SecOCDataID``, the authentic PDU and the whole freshness value, big endian.

That is the data ``cantools.autosar.secoc.compute_authenticator`` builds and the frame
``apply_authenticator`` makes (the tests check both against cantools). The receiver
rebuilds the whole freshness value from its low bits as SecOC does: the smallest value
newer than the last one it accepted with those low bits. A frame whose MAC verifies only
with an older value (a replayed frame) is refused as stale; any other is refused as not
authentic.

Keys are 16 bytes (AES-128), given as 32 hex digits in a file or in the environment
(``KEY_ENV``), never on a command line. ``VIRTUAL_TIME_KEY`` is public: it keeps a
virtual-time run deterministic and protects nothing.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cantools.database.can import Message

__all__ = [
    "KEY_BYTES",
    "KEY_ENV",
    "VIRTUAL_TIME_KEY",
    "SecOCKeyError",
    "SecOCLayout",
    "aes_cmac",
    "check_key_file",
    "key_from_environment",
    "parse_key",
    "read_freshness",
    "read_key_file",
    "write_freshness",
]

#: AES-128.
KEY_BYTES = 16
#: The environment variable a node process (and the harness) takes the key from: hex.
KEY_ENV = "HILBENCH_SECOC_KEY"
#: The key of virtual-time runs, derived from a public label: deterministic logs, no secret.
VIRTUAL_TIME_KEY = hashlib.sha256(b"hilbench virtual-time SecOC key (public)").digest()[:KEY_BYTES]


class SecOCKeyError(ValueError):
    """A key that cannot be used: one line naming where it came from and what is wrong."""


def aes_cmac(key: bytes, data: bytes) -> bytes:
    """The 16-byte AES-CMAC of ``data`` under ``key`` (``cryptography``'s)."""
    # Imported here (once per frame, a dictionary look-up after the first): a key file's
    # check and the settings model need this module, not the cipher.
    from cryptography.hazmat.primitives.ciphers import algorithms
    from cryptography.hazmat.primitives.cmac import CMAC

    mac = CMAC(algorithms.AES(key))
    mac.update(data)
    return mac.finalize()


def parse_key(text: str, origin: str) -> bytes:
    """A key from 32 hex digits (surrounding white space ignored); ``SecOCKeyError`` naming
    ``origin`` otherwise."""
    digits = text.strip()
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise SecOCKeyError(f"{origin}: the SecOC key must be hex digits") from None
    if len(key) != KEY_BYTES:
        raise SecOCKeyError(
            f"{origin}: the SecOC key must be {KEY_BYTES} bytes ({2 * KEY_BYTES} hex digits), "
            f"got {len(key)}"
        )
    return key


def read_key_file(path: str | Path) -> bytes:
    """The key in ``path``; ``SecOCKeyError`` naming the file if it is missing or not a key."""
    try:
        text = Path(path).read_text(encoding="ascii")
    except FileNotFoundError:
        raise SecOCKeyError(f"{path}: no such key file") from None
    except (OSError, UnicodeDecodeError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else "not text"
        raise SecOCKeyError(f"{path}: cannot read the key file: {reason}") from None
    return parse_key(text, str(path))


def check_key_file(value: object) -> str | None:
    """Settings check for a key file path: None, or a file holding a key (not kept)."""
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise ValueError(f"expected the path of a key file, got {value!r}")
    read_key_file(value)
    return value


def key_from_environment(environ: Mapping[str, str] | None = None) -> bytes | None:
    """The key in ``KEY_ENV`` (None if it is not set); ``SecOCKeyError`` if it is not a key."""
    env = os.environ if environ is None else environ
    text = env.get(KEY_ENV)
    return None if text is None else parse_key(text, KEY_ENV)


def read_freshness(path: str | Path) -> int:
    """The freshness value kept in ``path`` (one decimal line; 0: no such file), as the
    sender and the receiver of a secured message keep it between sessions (a real ECU in
    non-volatile memory). ``ValueError`` naming the file if it holds something else;
    ``OSError`` as it comes."""
    try:
        text = Path(path).read_text(encoding="ascii")
    except FileNotFoundError:
        return 0
    except UnicodeDecodeError:
        text = ""
    try:
        value = int(text.strip())
    except ValueError:
        raise ValueError(f"{path}: not a freshness value (delete it to start from 0)") from None
    return max(value, 0)


def write_freshness(path: str | Path, value: int) -> None:
    """Keep ``value`` in ``path`` whole or not at all (a temporary file beside it, renamed
    over it): a process killed half way leaves the previous value. ``OSError`` as it
    comes (the temporary file removed)."""
    import tempfile

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(f"{int(value)}\n")
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@dataclass(frozen=True)
class SecOCLayout:
    """Where a secured message's parts are, from its DBC attributes and signals."""

    data_id: int
    payload_length: int  #: bytes of the authentic PDU
    freshness_bits: int  #: of the whole freshness value (SecOCFreshnessLength)
    freshness_tx_bits: int  #: carried in the frame (Freshness.length)
    mac_bits: int  #: carried in the frame (Mac.length)

    @property
    def freshness_mask(self) -> int:
        return (1 << self.freshness_tx_bits) - 1

    @classmethod
    def of(cls, message: Message) -> SecOCLayout | None:
        """The layout of ``message`` (None if it has no ``Freshness`` and ``Mac``); a
        ``ValueError`` saying what does not fit if it is not the layout above."""
        names = {s.name for s in message.signals}
        if not {"Freshness", "Mac"} & names:
            return None
        if not {"Freshness", "Mac"} <= names:
            raise ValueError(f"{message.name}: SecOC needs both Freshness and Mac signals")
        attrs = message.dbc.attributes if message.dbc else {}

        def attr(name: str) -> int:
            a = attrs.get(name)
            if a is None or not int(a.value):
                raise ValueError(f"{message.name}: SecOC needs the attribute {name}")
            return int(a.value)

        n = attr("SecOCPayloadLength")
        fresh = message.get_signal_by_name("Freshness")
        mac = message.get_signal_by_name("Mac")
        layout = cls(attr("SecOCDataID"), n, attr("SecOCFreshnessLength"), fresh.length, mac.length)
        # bitstruct's MSB-first packing of cantools' apply_authenticator, as DBC signals
        fresh_ok = fresh.length == 8 and fresh.start == 8 * n and not fresh.is_signed
        mac_ok = (
            mac.byte_order == "big_endian"
            and not mac.is_signed
            and mac.length % 8 == 0
            and mac.start == 8 * (n + 1) + 7
            and n + 1 + mac.length // 8 == message.length
        )
        if not (fresh_ok and mac_ok and 0 < layout.freshness_tx_bits <= layout.freshness_bits):
            raise ValueError(
                f"{message.name}: SecOC layout must be the authentic PDU (bytes 0.."
                f"{n - 1}), Freshness (8 bits, byte {n}), then Mac (big endian, unsigned, "
                "whole bytes) to the end of the frame"
            )
        return layout

    def authenticator(self, key: bytes, frame: bytes | bytearray, freshness: int) -> bytes:
        """The truncated MAC (``mac_bits // 8`` bytes) of ``frame``'s authentic PDU at the
        whole ``freshness`` value."""
        n = self.payload_length
        data = (
            self.data_id.to_bytes(2, "big")
            + bytes(frame[:n])
            + freshness.to_bytes(self.freshness_bits // 8, "big")
        )
        return aes_cmac(key, data)[: self.mac_bits // 8]

    def sign(self, key: bytes, frame: bytearray, freshness: int) -> None:
        """Write the truncated freshness and MAC into ``frame`` (its authentic PDU done)."""
        n = self.payload_length
        frame[n] = freshness & self.freshness_mask
        frame[n + 1 :] = self.authenticator(key, frame, freshness)

    def verify(self, key: bytes, frame: bytes | bytearray, last: int) -> tuple[int | None, bool]:
        """``(freshness, stale)``: the whole freshness value if ``frame`` is authentic and
        newer than ``last`` (else None), and whether its MAC verifies only with a value not
        newer than ``last`` (a replay)."""
        n = self.payload_length
        mask = self.freshness_mask
        low = frame[n]
        candidate = (last & ~mask) | low
        if candidate <= last:
            candidate += mask + 1
        mac = bytes(frame[n + 1 :])
        if candidate < 1 << self.freshness_bits and hmac.compare_digest(
            self.authenticator(key, frame, candidate), mac
        ):
            return candidate, False
        older = candidate - (mask + 1)
        stale = older >= 0 and hmac.compare_digest(self.authenticator(key, frame, older), mac)
        return None, stale
