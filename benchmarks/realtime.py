"""Real-time benchmark: `forcectl serve` + `deploy` on loopback at T = 7 ms and T = 2 ms (not a test).

    python benchmarks/realtime.py [--duration 60] [--periods 0.007,0.002] [--pings 2000]

For each T: a `forcectl serve a465-paper` process (real time, deadline T/2, ``--max-misses`` large so
that the run goes on and every miss is counted rather than ending it), the paper's controller
deployed against it in this process for ``--duration`` s, and meanwhile a second socket pinging the
server (PING/PONG through the robot's own event loop) for the protocol's round-trip latency.
Prints compute time p50/p99/max, cycle jitter (receive intervals − T), client deadline misses,
commands the robot held, lost measurements, the robot's own overruns, and the RTT p50/p99/max,
with the machine's load average before and after: the numbers mean little without it.
"""
from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from forcectl.hardware.deploy import deploy
from forcectl.hardware.protocol import MsgType, pack_header, unpack_header
from forcectl.scenario import load_scenario


def pinger(port: int, stop: threading.Event, period: float, out: list[float]) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.connect(("127.0.0.1", port))
    s.settimeout(0.5)
    seq = 0
    while not stop.is_set():
        stamp = time.monotonic()
        s.send(pack_header(MsgType.PING, seq, 0.0, stamp))
        try:
            while True:
                h, _ = unpack_header(s.recv(65536))
                if h.type == MsgType.PONG and h.stamp == stamp:
                    out.append(time.monotonic() - stamp)
                    break
        except (socket.timeout, ConnectionRefusedError):
            pass
        seq += 1
        time.sleep(period)


def one(T: float, duration: float, ping_period: float) -> dict:
    sets = [f"timing.T={T}", "plant.h=0.001", f"timing.t_end={15.0 + duration}"]
    with tempfile.TemporaryDirectory() as tmp:
        err = open(Path(tmp) / "serve.err", "w+")
        most = max(1, int(0.1 / T + 1e-9))  # the held-torque bound: max_misses·T <= 100 ms
        cmd = [sys.executable, "-m", "forcectl", "serve", "a465-paper", "--port", "0", "--once", "--max-misses",
               str(most)] + [a for s in sets for a in ("--set", s)]
        srv = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True)
        port = int(srv.stdout.readline().rsplit(":", 1)[1])
        rtts: list[float] = []
        stop = threading.Event()
        th = threading.Thread(target=pinger, args=(port, stop, ping_period, rtts), daemon=True)
        load0 = os.getloadavg()
        th.start()
        res = deploy(scenario=load_scenario("a465-paper", sets), robot=f"udp://127.0.0.1:{port}", figures=False,
                     max_misses=most)
        stop.set()
        th.join()
        load1 = os.getloadavg()
        srv.wait(30)
        err.seek(0)
        text = err.read()
    over = text.rsplit(" robot overruns", 1)[0].rsplit(" ", 1)[1] if " robot overruns" in text else "?"
    s = dict(res.metrics["timing"])
    r = np.asarray(rtts)
    s.update({"status": res.meta["status"], "rtt_n": int(r.size), "rtt_p50": float(np.percentile(r, 50)),
              "rtt_p99": float(np.percentile(r, 99)), "rtt_max": float(r.max()), "robot_overruns": over,
              "load_before": load0, "load_after": load1})
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--periods", default="0.007,0.002")
    ap.add_argument("--ping-period", type=float, default=0.01, help="seconds between PINGs")
    args = ap.parse_args()
    print(f"{os.cpu_count()} CPUs; load average {os.getloadavg()}")
    us = lambda v: f"{1e6 * v:8.0f}"  # noqa: E731
    for T in (float(x) for x in args.periods.split(",")):
        s = one(T, args.duration, args.ping_period)
        print(f"\nT = {1e3 * T:g} ms, {args.duration:g} s, {s['samples']} samples, status {s['status']}, load "
              f"{s['load_before'][0]:.1f} -> {s['load_after'][0]:.1f}")
        print(f"  compute [us]      p50 {us(s['compute_p50'])}  p99 {us(s['compute_p99'])}  max {us(s['compute_max'])}")
        print(f"  jitter |dt-T| [us] std {us(s['jitter_std'])}  p99 {us(s['jitter_p99_abs'])}  "
              f"max {us(s['jitter_max_abs'])}")
        print(f"  round trip [us]   p50 {us(s['rtt_p50'])}  p99 {us(s['rtt_p99'])}  max {us(s['rtt_max'])}  "
              f"({s['rtt_n']} pings)")
        print(f"  commands held by the robot {s['deadline_misses']} ({100 * s['deadline_misses'] / s['samples']:.2f} %), "
              f"client's estimate of late sends {s['client_late']}, lost measurements {s['lost_measurements']}, robot "
              f"overruns {s['robot_overruns']}")


if __name__ == "__main__":
    main()
