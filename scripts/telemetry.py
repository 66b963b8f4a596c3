#!/usr/bin/env python3
"""Reads a running real-time testbed from Python with the PyPI package iceoryx2 0.10.

    python3 -m pip install 'iceoryx2==0.10.*'
    python3 scripts/telemetry.py --prefix P             # the scheduler's seconds
    python3 scripts/telemetry.py --prefix P --samples   # the robots' samples q(s_k)

The payloads are mirrored with ctypes, field for field as runtime/src/wire/payload.rs
lays them out (#[repr(C)], little-endian); `type_name` returns the iceoryx2 type name
the Rust side gives them, which iceoryx2 checks with the size and alignment on open.
The services are opened, never created, so nothing is left behind when the run ends.
Exits 0 after --count messages or once no message came for 3 s after the first; 2 if
the run's service does not exist within --wait seconds.
"""

import argparse
import ctypes
import sys
import time

import iceoryx2 as iox2

MAX_DOF = 8
MAX_SLAVES = 64


class TelemetryRow(ctypes.Structure):
    _fields_ = [
        ("wake_p50_ns", ctypes.c_int64),  # -1: no report yet
        ("wake_p99_ns", ctypes.c_int64),
        ("wake_max_ns", ctypes.c_int64),
        ("overruns", ctypes.c_uint64),
        ("interval", ctypes.c_uint64),  # the second the wake-up figures are of
        ("state", ctypes.c_uint32),  # 1 lost, 2 held, 4 reported
        ("pid", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "teleop.TelemetryRow"


class TelemetryMsg(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("k", ctypes.c_uint64),
        ("grants", ctypes.c_uint64),
        ("elapsed_ns", ctypes.c_int64),
        ("duration_ns", ctypes.c_int64),
        ("deliveries", ctypes.c_uint64),
        ("lateness_mean_ns", ctypes.c_int64),
        ("lateness_max_ns", ctypes.c_int64),
        ("lateness_run_max_ns", ctypes.c_int64),
        ("robots", ctypes.c_uint32),  # rows in use: row 0 the master, row i slave i
        ("reserved", ctypes.c_uint32),
        ("rows", TelemetryRow * (MAX_SLAVES + 1)),
    ]

    @staticmethod
    def type_name() -> str:
        return "teleop.TelemetryMsg"


class Header(ctypes.Structure):
    _fields_ = [
        ("k", ctypes.c_uint64),
        ("s_k_ns", ctypes.c_int64),
        ("send_ns", ctypes.c_int64),
        ("sender", ctypes.c_uint32),  # 0 master, i slave i
        ("reserved", ctypes.c_uint32),
    ]


class SampleMsg(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("step", ctypes.c_int64),
        ("dof", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("q", ctypes.c_double * MAX_DOF),
    ]

    @staticmethod
    def type_name() -> str:
        return "teleop.SampleMsg"


def robot(i: int) -> str:
    return "master" if i == 0 else f"slave{i}"


def us(ns: int) -> str:
    return "-" if ns < 0 else f"{ns // 1000}.{ns % 1000 // 100}"


def show_telemetry(m: TelemetryMsg) -> str:
    rows = ", ".join(
        f"{robot(i)} wake p50 {us(r.wake_p50_ns)} p99 {us(r.wake_p99_ns)} µs"
        f" overruns {r.overruns}{' lost' if r.state & 1 else ''}{' held' if r.state & 2 else ''}"
        for i, r in enumerate(m.rows[: m.robots])
    )
    return (
        f"{m.elapsed_ns // 10**9} of {m.duration_ns // 10**9} s: k = {m.k}, {m.grants} grants,"
        f" lateness mean {m.lateness_mean_ns // 1000} µs max {m.lateness_max_ns // 1000} µs; {rows}"
    )


def show_sample(m: SampleMsg) -> str:
    q = " ".join(f"{x:.4f}" for x in m.q[: m.dof])
    return f"{robot(m.header.sender)} k = {m.header.k} q = [{q}] rad"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--prefix", required=True)
    p.add_argument("--samples", action="store_true", help="the samples, not the telemetry")
    p.add_argument("--count", type=int, default=0, help="stop after this many (0: until the run ends)")
    p.add_argument("--wait", type=float, default=5.0, help="seconds to wait for the service")
    a = p.parse_args()

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    what, payload, show = (
        ("samples", SampleMsg, show_sample) if a.samples else ("telemetry", TelemetryMsg, show_telemetry)
    )
    # iceoryx2's defaults, as every process of the run uses them (no config file),
    # and, as there, no dead-node clean-up of its own: it would load the global
    # configuration, which says "No config file was loaded" on stderr.
    config = iox2.config.default()
    config.global_cfg.node.cleanup_dead_nodes_on_creation = False
    config.global_cfg.node.cleanup_dead_nodes_on_destruction = False
    node = iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)
    name = iox2.ServiceName.new(f"teleop/{a.prefix}/{what}")
    deadline = time.monotonic() + a.wait
    while True:
        try:
            service = node.service_builder(name).publish_subscribe(payload).open()
            break
        except iox2.PublishSubscribeOpenError as e:
            if time.monotonic() >= deadline:
                print(f"telemetry.py: no service teleop/{a.prefix}/{what} within {a.wait} s ({e})", file=sys.stderr)
                return 2
            time.sleep(0.1)
    subscriber = service.subscriber_builder().create()
    seen, last = 0, time.monotonic()
    while a.count == 0 or seen < a.count:
        sample = subscriber.receive()
        if sample is None:
            if seen and time.monotonic() - last > 3.0:
                break
            time.sleep(0.02)
            continue
        print(show(sample.payload().contents), flush=True)
        sample.delete()
        seen, last = seen + 1, time.monotonic()
    subscriber.delete()
    return 0


if __name__ == "__main__":
    sys.exit(main())
