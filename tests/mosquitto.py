"""A real Mosquitto broker on a loopback port for the MQTT tests (the Debian package
``mosquitto``; ``.ci/run`` installs it). Tests that need it skip cleanly where it is absent."""

from __future__ import annotations

import os
import pwd
import shutil
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

MOSQUITTO = shutil.which("mosquitto") or ("/usr/sbin/mosquitto"
                                          if Path("/usr/sbin/mosquitto").exists() else None)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class TlsFiles:
    """A test CA, a server certificate it signed for 127.0.0.1, and a client certificate."""

    ca: Path
    server_cert: Path
    server_key: Path
    client_cert: Path
    client_key: Path


def make_tls(directory: Path) -> TlsFiles:
    """A CA and the certificates it signs, made with the ``openssl`` command (skips without
    it). The server's certificate names 127.0.0.1 (subjectAltName), as clients verify it."""
    openssl = shutil.which("openssl")
    if openssl is None:
        pytest.skip("openssl is not installed")
    directory.mkdir(parents=True, exist_ok=True)

    def run(*args: str) -> None:
        subprocess.run([openssl, *args], check=True, capture_output=True, cwd=directory)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj",
        "/CN=roadfriction test CA", "-keyout", "ca.key", "-out", "ca.pem")
    for name, extra in (("server", "subjectAltName=IP:127.0.0.1"),
                        ("client", "extendedKeyUsage=clientAuth")):
        run("req", "-newkey", "rsa:2048", "-nodes", "-subj", f"/CN={name}", "-keyout",
            f"{name}.key", "-out", f"{name}.csr")
        (directory / f"{name}.ext").write_text(extra + "\n")
        run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
            "-CAcreateserial", "-days", "2", "-extfile", f"{name}.ext", "-out", f"{name}.pem")
    return TlsFiles(directory / "ca.pem", directory / "server.pem", directory / "server.key",
                    directory / "client.pem", directory / "client.key")


class Broker:
    """Mosquitto with persistence in ``directory`` (QoS 1 sessions survive its restarts)."""

    def __init__(self, directory: Path, port: int | None = None,
                 tls: TlsFiles | None = None) -> None:
        if MOSQUITTO is None:
            pytest.skip("mosquitto is not installed (apt-get install mosquitto)")
        self.directory = directory
        self.port = port or free_port()
        self.conf = directory / "mosquitto.conf"
        directory.mkdir(parents=True, exist_ok=True)
        # Started as root, mosquitto drops to its own user, who cannot reach a test's private
        # directory: it stays this user, so that it can write its persistence file (the
        # sessions that keep QoS 1 messages across its restarts) and its log here.
        user = pwd.getpwuid(os.getuid()).pw_name
        self.conf.write_text(
            f"user {user}\nlistener {self.port} 127.0.0.1\nallow_anonymous true\n"
            + ("" if tls is None else f"cafile {tls.ca}\ncertfile {tls.server_cert}\n"
                                      f"keyfile {tls.server_key}\n")
            +
            f"persistence true\n"
            f"persistence_location {directory}/\nautosave_interval 1\n"
            f"log_dest file {directory}/mosquitto.log\nmax_queued_messages 100000\n")
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        assert MOSQUITTO is not None
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.conf)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return
            except OSError:
                time.sleep(0.05)
        raise RuntimeError(f"mosquitto did not listen on {self.port}")

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            self.proc.wait(10)
            self.proc = None
