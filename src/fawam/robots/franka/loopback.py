"""franky-sim (a MuJoCo FR3 behind libfranka's TCP/UDP protocol) on 127.0.0.1 only, time-bounded:
the hardware-free stand-in the Franka tests and benchmarks/bench_franka_loopback.py drive.

    with LoopbackSim(max_s=60) as sim:      # a child process serving 127.0.0.1:1337 (and 1338)
        robot = FrankaRobot(FrankaConfig(host=sim.host, realtime="ignore"))
        ...
        sim.kill()                          # the simulator dies: the robot loses its connection

    python -m fawam.robots.franka.loopback --max-s 60     # the server alone

franky-sim binds its command socket to the address it is given, but its UDP state socket to
0.0.0.0; the server process here turns every such bind into 127.0.0.1, so nothing listens on any
other interface. libfranka's ports are fixed, so a second simulator (or a robot proxy) already on
127.0.0.1:1337 makes `LoopbackSim` raise `LoopbackBusy` instead of talking to it.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import threading
import time

HOST = "127.0.0.1"
COMMAND_PORT = 1337            # libfranka's robot port (the gripper's is 1338)


class LoopbackBusy(RuntimeError):
    """127.0.0.1:1337 is already taken."""


def port_free(host: str = HOST, port: int = COMMAND_PORT) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # as franky-sim binds: TIME_WAIT is no owner
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _loopback_only() -> None:
    bind = socket.socket.bind

    def bind_loopback(self, address):
        if isinstance(address, tuple) and address and address[0] in ("", "0.0.0.0"):
            address = (HOST, *address[1:])
        return bind(self, address)

    socket.socket.bind = bind_loopback


def serve(max_s: float) -> None:
    """Run franky-sim's MuJoCo FR3 on 127.0.0.1 for at most `max_s` wall seconds."""
    _loopback_only()
    import franky_sim
    from franky_sim.mujoco_simulator import MujocoSimulator

    stop = time.monotonic() + max_s
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    with MujocoSimulator(enable_visualization=False) as sim:
        sim.add_robot()
        with franky_sim.SimulationServer(sim, hostname_candidates=[HOST]) as server:
            print(f"READY {HOST}", flush=True)
            server.running = True
            while time.monotonic() < stop:
                server.run_once(True)


class LoopbackSim:
    """The server as a child process, killed on exit and after `max_s` at the latest."""

    def __init__(self, max_s: float = 120.0, start_timeout_s: float = 60.0):
        self.host, self.max_s, self.start_timeout_s = HOST, float(max_s), float(start_timeout_s)
        self.proc: subprocess.Popen | None = None

    def start(self) -> "LoopbackSim":
        if not port_free():
            raise LoopbackBusy(f"{HOST}:{COMMAND_PORT} is in use (another franky-sim or robot proxy?)")
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen([sys.executable, "-m", "fawam.robots.franka.loopback", "--max-s", str(self.max_s)],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        lines: list[str] = []
        ready = threading.Event()

        def watch():
            for line in self.proc.stdout:
                lines.append(line.rstrip())
                if line.startswith("READY"):
                    ready.set()

        threading.Thread(target=watch, daemon=True).start()
        if not ready.wait(self.start_timeout_s):
            self.kill()
            raise RuntimeError(f"franky-sim did not come up on {HOST} within {self.start_timeout_s:g} s: "
                               + " | ".join(lines[-5:]))
        return self

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)

    def __enter__(self) -> "LoopbackSim":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.kill()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="franky-sim's MuJoCo FR3 on 127.0.0.1, time-bounded")
    p.add_argument("--max-s", type=float, default=120.0, help="serve at most this many wall seconds")
    serve(p.parse_args(argv).max_s)


if __name__ == "__main__":
    main()
