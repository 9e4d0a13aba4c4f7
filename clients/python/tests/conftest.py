"""Fixtures: a real ``pursuit serve`` (``target/debug/pursuit`` of this repository, or
``$PURSUIT_BIN``) on free loopback ports, auth on, HTTP and Zenoh."""

from __future__ import annotations

import os
import pathlib
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from typing import Iterator

import httpx
import pytest

from pursuit_client import PursuitClient

REPO = pathlib.Path(__file__).resolve().parents[3]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Server:
    url: str
    token: str
    zenoh_endpoint: str
    log: pathlib.Path

    def client(self) -> PursuitClient:
        return PursuitClient(self.url, token=self.token)


@pytest.fixture(scope="session")
def server() -> Iterator[Server]:
    binary = pathlib.Path(os.environ.get("PURSUIT_BIN", REPO / "target" / "debug" / "pursuit"))
    if not binary.exists():
        pytest.fail(f"{binary} missing: cargo build --bin pursuit first")
    work = pathlib.Path(tempfile.mkdtemp(prefix="pursuit-py-"))
    port, zport = free_port(), free_port()
    token = f"py-{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{zport}"
    log = work / "server.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [
                str(binary), "serve",
                "--http", f"127.0.0.1:{port}",
                "--db", str(work / "py.redb"),
                "--auth-token", token,
                "--zenoh-listen", endpoint,
                "--no-multicast-scouting",
                "--link-timeout", "2",
            ],
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                pytest.fail(f"server exited: {log.read_text()[-2000:]}")
            try:
                if httpx.get(f"{url}/readyz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                pytest.fail("server not ready within 60 s")
            time.sleep(0.1)
        yield Server(url=url, token=token, zenoh_endpoint=endpoint, log=log)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture()
def client(server: Server) -> Iterator[PursuitClient]:
    c = server.client()
    yield c
    c.close()
