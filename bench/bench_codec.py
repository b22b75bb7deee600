"""Cost of our codec and runtime helpers on a 4 MB Tensor between two processes, against raw Zenoh.

One sender (this process) and one receiver (a child process) on tcp/127.0.0.1, linked directly (peer to
peer), with Zenoh shared memory on and off. Three variants are interleaved message by message on the same
sessions, so that the shared machine's load hits them alike:

  raw      publisher.put(bytes) -> handler.recv(), payload.to_bytes(), np.frombuffer (the baseline)
  codec    codec.split(Frame, array) + encode -> put ... recv -> decode + from_tensor (codec.py only;
           the split payload the services use: one copy to send, a view to receive)
  runtime  runtime.Publisher.put(split) -> runtime.Subscriber.recv() + from_tensor (codec + runtime.py)
  inline   to_tensor + encode ... decode + from_tensor: the array inside protobuf (the plain form,
           which small messages use; shown for comparison)

Latency is from before encoding (sender clock) to the numpy array in the receiver (same host clock);
throughput is what a back-to-back burst delivers. Then the steps of the codec path are timed in-process
to show where the time goes.

    .venv/bin/python bench/bench_codec.py [--n 150] [--rounds 2] [--shape 8,128,1024]
"""

from __future__ import annotations

import argparse
import json
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from forksense.config import ServiceSettings
from forksense.contracts import codec
from forksense.contracts.messages import Frame, Header
from node.runtime import Service
from node.session import ZenohSettings

VARIANTS = ("raw", "codec", "runtime", "inline")
RAW_KEY, CODEC_KEY, INLINE_KEY = "bench/raw", "bench/codec", "bench/inline"
CTL_KEY, ACK_KEY = "bench/ctl", "bench/ack"
PREFIX = struct.Struct("<qq8s")  # raw payload: send time, id, phase


def service(shm: bool, listen: list[str], connect: list[str]) -> Service:
    z = ZenohSettings(listen=listen, connect=connect, shm_enabled=shm, shm_pool_mib=128)
    return Service("bench", ServiceSettings(zenoh=z, log_level="WARNING")).open()


# -- receiver (child process) ------------------------------------------------------------------------
class Receiver:
    def __init__(self, shm: bool, port: int, shape: tuple[int, ...]) -> None:
        self.shape, self.records, self.lock = shape, [], threading.Lock()
        self.svc = service(shm, [f"tcp/127.0.0.1:{port}"], [])
        s = self.svc.session
        self.raw = s.declare_subscriber(RAW_KEY, zenoh.handlers.RingChannel(2))
        self.codec = s.declare_subscriber(CODEC_KEY, zenoh.handlers.RingChannel(2))
        self.inline = s.declare_subscriber(INLINE_KEY, zenoh.handlers.RingChannel(2))
        self.runtime = self.svc.subscriber("frame", sensor="bench")  # the frame stream's own QoS and depth
        self.ack = s.declare_publisher(ACK_KEY)
        self.done = threading.Event()
        self.ctl = s.declare_subscriber(CTL_KEY, lambda _: self.done.set())

    def note(self, variant: str, phase: str, sent_ns: int, arr: np.ndarray) -> None:
        t = time.time_ns()
        assert arr.shape == self.shape
        with self.lock:
            self.records.append((variant, phase, sent_ns, t))
            if phase == "warm":
                self.ack.put(variant)

    def raw_loop(self) -> None:
        while True:
            b = self.raw.recv().payload.to_bytes()
            sent, _, phase = PREFIX.unpack_from(b)
            arr = np.frombuffer(b, np.float32, offset=PREFIX.size).reshape(self.shape)
            if phase.rstrip(b"\0") == b"end":
                return
            self.note("raw", phase.rstrip(b"\0").decode(), sent, arr)

    def codec_loop(self) -> None:
        self.decode_loop(self.codec, "codec")

    def inline_loop(self) -> None:
        self.decode_loop(self.inline, "inline")

    def decode_loop(self, sub, variant: str) -> None:
        while True:
            msg = codec.decode(Frame, sub.recv().payload.to_bytes())
            arr = codec.from_tensor(msg.input, dtype=np.float32, shape=self.shape)
            if msg.header.frame_id == "end":
                return
            self.note(variant, msg.header.frame_id, msg.header.stamp_ns, arr)

    def runtime_loop(self) -> None:
        while self.svc.running:
            msg = self.runtime.recv(timeout_s=0.5)
            if msg is not None:
                arr = codec.from_tensor(msg.input, dtype=np.float32, shape=self.shape)
                self.note("runtime", msg.header.frame_id, msg.header.stamp_ns, arr)

    def run(self) -> None:
        threads = [
            threading.Thread(target=f, daemon=True)
            for f in (self.raw_loop, self.codec_loop, self.inline_loop)
        ]
        threads.append(threading.Thread(target=self.runtime_loop))
        for t in threads:
            t.start()
        print("ready", flush=True)
        self.done.wait(600)
        self.svc.stop()
        for t in threads:
            t.join(5)
        print(json.dumps(self.records), flush=True)
        self.svc.close()


# -- sender (this process) -------------------------------------------------------------------------------
class Sender:
    def __init__(self, shm: bool, port: int, array: np.ndarray) -> None:
        self.array = array
        self.svc = service(shm, [], [f"tcp/127.0.0.1:{port}"])
        s = self.svc.session
        self.raw = s.declare_publisher(RAW_KEY)  # the same default QoS as a LATEST stream: DROP
        self.codec = s.declare_publisher(CODEC_KEY)
        self.inline = s.declare_publisher(INLINE_KEY)
        self.runtime = self.svc.publisher("frame", sensor="bench")
        self.ctl = s.declare_publisher(CTL_KEY)
        self.buf = bytearray(PREFIX.size + array.nbytes)
        self.buf[PREFIX.size :] = array.tobytes()
        self.acks: dict[str, int] = dict.fromkeys(VARIANTS, 0)
        self._ack = s.declare_subscriber(ACK_KEY, self._on_ack)
        self.n = 0

    def _on_ack(self, sample: zenoh.Sample) -> None:
        self.acks[sample.payload.to_string()] += 1

    def send(self, variant: str, phase: str) -> None:
        self.n += 1
        t0 = time.time_ns()
        if variant == "raw":
            PREFIX.pack_into(self.buf, 0, t0, self.n, phase.encode())
            self.raw.put(self.buf)
            return
        frame = Frame(header=Header(stamp_ns=t0, frame_id=phase, seq=self.n, valid=True), sensor="bench")
        if variant == "inline":
            codec.to_tensor(self.array, out=frame.input)
            self.inline.put(codec.encode(frame))
            return
        msg = codec.split(frame, {"input": self.array})
        if variant == "codec":
            self.codec.put(codec.encode(msg))
        else:
            self.runtime.put(msg)

    def session(self, n: int, burst: int, gap_s: float) -> None:
        deadline = time.monotonic() + 30
        while min(self.acks.values()) < 3 and time.monotonic() < deadline:
            for v in VARIANTS:  # Zenoh may miss the first messages of a new link: warm up until seen
                self.send(v, "warm")
                time.sleep(gap_s)
        if min(self.acks.values()) < 3:
            raise RuntimeError(f"receiver never acknowledged the warm-up: {self.acks}")
        for i in range(n):
            for v in (
                VARIANTS[i % len(VARIANTS) :] + VARIANTS[: i % len(VARIANTS)]
            ):  # rotate the order as well
                self.send(v, "lat")
                time.sleep(gap_s)
        for rep in range(2):
            for v in VARIANTS:
                for _ in range(burst):
                    self.send(v, f"b{rep}")
                time.sleep(0.5)  # let the burst drain before the next variant's

    def finish(self, child: subprocess.Popen) -> None:
        deadline = time.monotonic() + 15
        while child.poll() is None and time.monotonic() < deadline:
            self.ctl.put(b"done")
            self.send("raw", "end")
            self.send("codec", "end")
            self.send("inline", "end")
            time.sleep(0.1)
        self.svc.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_pair(shm: bool, args: argparse.Namespace, array: np.ndarray) -> list[tuple]:
    port = free_port()
    cmd = [
        sys.executable,
        __file__,
        "--recv",
        "--port",
        str(port),
        "--shm",
        str(int(shm)),
        "--shape",
        args.shape,
    ]
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[1])
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("receiver did not start")
        sender = Sender(shm, port, array)
        try:
            sender.session(args.n, args.burst, args.gap_ms / 1000)
        finally:
            sender.finish(child)
        out, _ = child.communicate(timeout=15)
        return [tuple(r) for r in json.loads(out.strip().splitlines()[-1])]
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()


# -- report ------------------------------------------------------------------------------------------------
def throughput_mb_s(pairs: list[list[tuple]], variant: str, nbytes: int) -> tuple[float, int]:
    """Median over the bursts of delivered bytes / (last arrival - first send), and messages delivered."""
    rates, delivered = [], 0
    for records in pairs:
        for rep in range(2):
            burst = sorted((s, r) for v, p, s, r in records if v == variant and p == f"b{rep}")
            delivered += len(burst)
            if len(burst) >= 2:
                rates.append(len(burst) * nbytes / ((burst[-1][1] - burst[0][0]) / 1e9) / 1e6)
    return (float(np.median(rates)) if rates else float("nan")), delivered


def report(results: dict[bool, list[list[tuple]]], nbytes: int, sent_lat: int, sent_burst: int) -> None:
    print(f"\n{nbytes / 1e6:.2f} MB Tensor, sender -> receiver process, tcp/127.0.0.1 peer link")
    head = f"{'shm':>4} {'variant':>8} {'n':>5} {'p50 ms':>8} {'p99 ms':>8} {'p50/raw':>8} {'p99/raw':>8}"
    print(head + f" {'MB/s':>7} {'burst rx':>8}")
    for shm, pairs in results.items():
        records = [r for pair in pairs for r in pair]
        lat = {
            v: np.array([(r - s) / 1e6 for vv, p, s, r in records if vv == v and p == "lat"])
            for v in VARIANTS
        }
        base = np.percentile(lat["raw"], [50, 99])
        for v in VARIANTS:
            p50, p99 = np.percentile(lat[v], [50, 99])
            mbs, rx = throughput_mb_s(pairs, v, nbytes)
            print(
                f"{'on' if shm else 'off':>4} {v:>8} {len(lat[v]):>5} {p50:8.2f} {p99:8.2f} "
                f"{p50 / base[0]:8.2f} {p99 / base[1]:8.2f} {mbs:7.0f} {rx:>8}"
            )
    print(
        f"(latency: {sent_lat} sent per variant and shm; lost ones not in n; burst rx of {sent_burst} sent)"
    )


def profile(array: np.ndarray, reps: int = 40) -> None:
    """Where each path spends its time: each step alone, in this process, median of `reps`."""
    frame = Frame(header=Header(valid=True))
    codec.to_tensor(array, out=frame.input)
    inline = codec.encode(frame)
    split = codec.encode(codec.split(Frame(header=Header(valid=True)), {"input": array}))
    zb = zenoh.ZBytes(split)
    parsed = codec.decode(Frame, inline)
    steps = {  # a fresh Frame per call, as the sender does (a reused one grows its arena)
        "array.tobytes() (one 4 MB copy)": lambda: array.tobytes(),
        "split: split + encode": lambda: codec.encode(codec.split(Frame(header=Header()), {"input": array})),
        "split: decode + from_tensor": lambda: codec.from_tensor(codec.decode(Frame, split).input),
        "inline: to_tensor(new Frame().input)": lambda: codec.to_tensor(array, out=Frame().input),
        "inline: encode (SerializeToString)": lambda: codec.encode(frame),
        "inline: decode (ParseFromString)": lambda: codec.decode(Frame, inline),
        "inline: from_tensor (reads .data)": lambda: codec.from_tensor(parsed.input),
        "zenoh: ZBytes(bytes) (put copies)": lambda: zenoh.ZBytes(split),
        "zenoh: ZBytes.to_bytes() (recv)": lambda: zb.to_bytes(),
    }
    print("\nsteps, in-process (median ms); raw does one ZBytes copy to send and to_bytes to receive:")
    for name, fn in steps.items():
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        print(f"  {name:38s} {np.median(times) * 1000:7.3f}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=150, help="latency messages per variant and round")
    p.add_argument("--rounds", type=int, default=2, help="rounds of (shm on, shm off)")
    p.add_argument("--burst", type=int, default=30, help="messages per throughput burst")
    p.add_argument("--gap-ms", type=float, default=25.0, help="pause between latency messages")
    p.add_argument("--shape", default="8,128,1024", help="float32 Tensor shape (default 4 MiB)")
    p.add_argument("--recv", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, help=argparse.SUPPRESS)
    p.add_argument("--shm", type=int, default=1, help=argparse.SUPPRESS)
    args = p.parse_args()
    shape = tuple(int(d) for d in args.shape.split(","))
    if args.recv:
        Receiver(bool(args.shm), args.port, shape).run()
        return 0
    array = np.random.default_rng(0).random(shape, dtype=np.float32)
    results: dict[bool, list[list[tuple]]] = {True: [], False: []}
    for r in range(args.rounds):
        for shm in (True, False) if r % 2 == 0 else (False, True):
            results[shm].append(run_pair(shm, args, array))
    report(results, array.nbytes, args.n * args.rounds, 2 * args.burst * args.rounds)
    profile(array)
    return 0


if __name__ == "__main__":
    sys.exit(main())
