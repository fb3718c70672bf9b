"""Transport round trip on loopback: Zenoh put → echo put back, beside a plain TCP socket echo.

Both echo peers run in one child process (``python -m console.benchmarks.transport --echo``) so the
round trip crosses processes as on a real machine; both use the same payload sizes (200 B, a
control message; 50 kB, a camera frame). Zenoh uses congestion control BLOCK, as the control
streams do; TCP has Nagle off on both ends.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import threading
import time

import zenoh

from tandem.chair_runtime.transport import TransportConfig, free_tcp_port
from tandem.console.benchmarks import BenchResult

PING, PONG = "tandem/bench/ping", "tandem/bench/pong"
SIZES = (200, 50_000)
_HEADER = 4  # TCP frames are length-prefixed: a 4-byte big-endian size, then the payload


def _zenoh_config(*, listen: int | None = None, connect: int | None = None) -> zenoh.Config:
    cfg = TransportConfig.loopback("bench", listen_port=listen, connect_port=connect)
    with cfg.zenoh_config() as conf:
        return conf


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("peer closed")
        buf += chunk
    return bytes(buf)


def _echo_main(zenoh_port: int, tcp_port: int) -> None:
    """The child: echo every Zenoh ping as a pong, and every TCP frame back, until stdin closes."""
    with zenoh.open(_zenoh_config(listen=zenoh_port)) as session:
        pub = session.declare_publisher(PONG, congestion_control=zenoh.CongestionControl.BLOCK)
        sub = session.declare_subscriber(PING, zenoh.handlers.FifoChannel(1024))

        def zenoh_echo() -> None:
            for sample in sub:  # ends when the session closes
                pub.put(sample.payload)

        def tcp_echo() -> None:
            with socket.create_server(("127.0.0.1", tcp_port)) as server:
                conn, _ = server.accept()
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                with conn:
                    try:
                        while True:
                            head = _recv_exact(conn, _HEADER)
                            conn.sendall(head + _recv_exact(conn, int.from_bytes(head, "big")))
                    except ConnectionError:
                        return

        for fn in (zenoh_echo, tcp_echo):
            threading.Thread(target=fn, daemon=True).start()
        print("ready", flush=True)
        sys.stdin.read()  # the parent closes stdin when done


def _best_mean(fn, payload: bytes, n: int, repeats: int) -> float:
    for _ in range(max(10, n // 10)):
        fn(payload)  # warm up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn(payload)
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def run(*, quick: bool) -> list[BenchResult]:
    n, repeats = (200, 3) if quick else (2000, 5)
    zport, tport = free_tcp_port(), free_tcp_port()
    child = subprocess.Popen(
        [sys.executable, "-m", "tandem.console.benchmarks.transport", "--echo", str(zport), str(tport)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )
    results: list[BenchResult] = []
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("transport bench: echo peer did not start")
        with zenoh.open(_zenoh_config(connect=zport)) as session:
            pong = session.declare_subscriber(PONG, zenoh.handlers.FifoChannel(1024))
            ping = session.declare_publisher(PING, congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 10.0
            while pong.try_recv() is None:  # wait until both sides' declarations have met
                if time.monotonic() > deadline:
                    raise RuntimeError("transport bench: no echo from the zenoh peer")
                ping.put(b"hello")
                time.sleep(0.01)
            time.sleep(0.05)
            while pong.try_recv() is not None:
                pass

            def zenoh_rtt(payload: bytes) -> None:
                ping.put(payload)
                pong.recv()

            sock = socket.create_connection(("127.0.0.1", tport), timeout=10.0)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with sock:
                def tcp_rtt(payload: bytes) -> None:
                    sock.sendall(len(payload).to_bytes(_HEADER, "big") + payload)
                    _recv_exact(sock, _HEADER + len(payload))

                for size in SIZES:
                    payload = bytes(size)
                    ours = _best_mean(zenoh_rtt, payload, n, repeats)
                    peer = _best_mean(tcp_rtt, payload, n, repeats)
                    label = f"{size} B" if size < 1000 else f"{size // 1000} kB"
                    results.append(BenchResult(
                        name=f"transport.round_trip_{label.replace(' ', '')}", ours=ours * 1e3, peer=peer * 1e3,
                        unit="ms", peer_name="TCP socket echo",
                        note=f"zenoh put→put back, BLOCK, two processes on loopback, {label}",
                    ))
    finally:
        if child.stdin:
            child.stdin.close()
        try:
            child.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait(timeout=5.0)
    return results


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="transport benchmark (run via `tandem bench`)")
    parser.add_argument("--echo", nargs=2, type=int, metavar=("ZENOH_PORT", "TCP_PORT"))
    args = parser.parse_args()
    if args.echo:
        _echo_main(*args.echo)
    else:
        print(json.dumps([r.as_dict() for r in run(quick=True)], indent=2))
