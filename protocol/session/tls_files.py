"""One identity's TLS files in a secure run, and the check made before anything starts.

Only paths are handled here: Zenoh reads the content. A message never quotes a certificate or
a key, only the file's path and what is wrong with it."""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from pathlib import Path

CA_NAME = "fleet-ca"


class TlsFilesError(ValueError):
    """A TLS file that cannot be used; the message names it."""


@dataclass(frozen=True)
class Tls:
    """The fleet CA's certificate, this identity's certificate and its private key."""

    ca: Path
    cert: Path
    key: Path

    @classmethod
    def of(cls, folder: Path, identity: str) -> "Tls":
        """The files `fleet certs` writes for `identity` into `folder`."""
        folder = Path(folder)
        return cls(folder / f"{CA_NAME}.pem", folder / f"{identity}.pem",
                   folder / f"{identity}.key")

    def check(self) -> None:
        """A clear error naming the first file that is missing, unreadable or not PEM, or a
        private key that others may read."""
        for path in (self.ca, self.cert, self.key):
            try:
                with open(path, "rb") as f:
                    head = f.read(64)
            except FileNotFoundError:
                raise TlsFilesError(f"{path}: no such file (make the certificates with "
                                    f"`fleet certs`)") from None
            except OSError as err:
                raise TlsFilesError(f"{path}: cannot be read ({err.strerror})") from None
            if not head.startswith(b"-----BEGIN "):
                raise TlsFilesError(f"{path}: not a PEM file")
        mode = os.stat(self.key).st_mode
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise TlsFilesError(f"{self.key}: others may read this private key (mode "
                                f"{stat.S_IMODE(mode):04o}); chmod 600 it")
