"""Reliability of a live ``patchpose serve`` on loopback, scenario by scenario, against the targets of
docs/reliability.md: fuzzing, overload at twice the capacity, a burst, disconnecting clients, SIGTERM, broken models.

    .venv/bin/python bench/reliability.py [--scenario NAME ...] [--quick] [--json runs/reliability.json]

Every scenario starts its own server (``python -m service.cli serve`` on a free 127.0.0.1 port, the bundled
models unless ``--models``), talks to it only over loopback with a minimal HTTP/1.1 client (one connection per
request, so the client's own cost stays small), bounds every request loop in count and time, and stops the
server at the end. Liveness is probed by a separate process (``probe`` subcommand) every 0.5 s with a 3 s timeout,
as a kubelet would, so its latencies are not the load generator's. Memory is the server's ``VmRSS``/``VmHWM``,
work is its CPU time (``/proc/<pid>/stat``). ``--quick`` runs the short versions (the reliability tests' sizes).
The machine's load average is printed with the results: the machine may be shared, so compare ratios.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import re
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
MODELS = REPO / "models"
SAMPLE = MODELS / "box" / "samples" / "box_test_test_000000_000002.png"
REGION = '{"x": 269, "y": 351, "w": 108, "h": 108}'
START_TIMEOUT_S = 240.0
K8S_MEMORY_LIMIT_MB = 2048.0


# --- the server ----------------------------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@dataclass
class Server:
    """A ``patchpose serve`` process on ``127.0.0.1:port``; its log in ``log``."""

    port: int
    process: subprocess.Popen[bytes]
    log: Path

    def proc_status_kb(self, key: str) -> float:
        for line in Path(f"/proc/{self.process.pid}/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return float(line.split()[1])
        raise KeyError(key)

    def rss_mb(self) -> float:
        return self.proc_status_kb("VmRSS") / 1024

    def peak_rss_mb(self) -> float:
        return self.proc_status_kb("VmHWM") / 1024

    def cpu_s(self) -> float:
        fields = Path(f"/proc/{self.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def metrics(self) -> dict[str, float]:
        reply = run(http(self.port, "GET", "/metrics", timeout_s=10))
        out: dict[str, float] = {}
        for line in reply.body.decode().splitlines():
            if line and not line.startswith("#"):
                name, _, value = line.rpartition(" ")
                out[name] = float(value)
        return out

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 60.0) -> tuple[int, float]:
        """Send ``sig`` and wait: the exit status and the seconds it took."""
        t0 = time.monotonic()
        if self.process.poll() is None:
            self.process.send_signal(sig)
        try:
            rc = self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            rc = self.process.wait(10)
        return rc, time.monotonic() - t0


@contextlib.contextmanager
def serving(models: Path, env: dict[str, str] | None = None, log_dir: Path | None = None) -> Iterator[Server]:
    """A ready server on a free port with ``PATCHPOSE_*`` ``env``; stopped (SIGTERM, then SIGKILL) at the end."""
    port = free_port()
    log_dir = log_dir or Path(tempfile.mkdtemp(prefix="patchpose-rel-"))
    log = log_dir / f"server-{port}.log"
    full_env = {**os.environ, "PATCHPOSE_LOG_LEVEL": "warning"}
    full_env.update(env or {})
    cmd = [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port", str(port)]
    with log.open("wb") as out:
        proc = subprocess.Popen([*cmd, "--models", str(models)], cwd=REPO, env=full_env, stdout=out, stderr=out)
    server = Server(port, proc, log)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while run(http(port, "GET", "/health/ready", timeout_s=5)).status != 200:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the server did not become ready:\n{log.read_text()[-4000:]}")
            time.sleep(0.2)
        yield server
    finally:
        server.stop(signal.SIGTERM, 60)


# --- a minimal HTTP/1.1 client -------------------------------------------------------------------------------------


@dataclass
class Reply:
    """An answer (``status`` None when there was none: ``error`` says why) and the seconds it took."""

    status: int | None
    seconds: float
    headers: dict[str, str] = field(default_factory=dict)
    body: bytes = b""
    error: str = ""

    def json(self) -> Any:
        return json.loads(self.body)


async def http(
    port: int,
    method: str,
    path: str,
    body: bytes = b"",
    headers: dict[str, str] | None = None,
    timeout_s: float = 60.0,
    hang_up_after_s: float | None = None,
    expect_continue: bool = False,
) -> Reply:
    """One request on a new connection to 127.0.0.1:``port``; ``hang_up_after_s``: close it unanswered then;
    ``expect_continue``: send the body only after the server's ``100 Continue`` (as curl does), so that a request
    refused at its headers uploads nothing."""
    t0 = time.perf_counter()
    try:
        reader, writer = await asyncio.wait_for(asyncio.open_connection("127.0.0.1", port), timeout_s)
    except (ConnectionRefusedError, TimeoutError) as exc:
        return Reply(None, time.perf_counter() - t0, error=type(exc).__name__)
    head = [f"{method} {path} HTTP/1.1", "Host: 127.0.0.1", f"Content-Length: {len(body)}"]
    head += [f"{k}: {v}" for k, v in (headers or {}).items()]
    expect = expect_continue and bool(body)
    head += ["Expect: 100-continue"] if expect else []

    async def send() -> None:
        writer.write(("\r\n".join(head) + "\r\n\r\n").encode("latin-1") + (b"" if expect else body))
        await writer.drain()

    async def answer() -> tuple[int, dict[str, str]]:
        status_line = await reader.readline()
        got: dict[str, str] = {}
        while (line := await reader.readline()) not in (b"\r\n", b""):
            key, _, value = line.decode("latin-1").partition(":")
            got[key.strip().lower()] = value.strip()
        return int(status_line.split()[1]), got

    async def exchange() -> Reply:
        # read the answer while the body is still going out: a server may answer (and refuse) before reading it
        sending = asyncio.create_task(send())
        try:
            status, got = await answer()
            if status == 100:
                writer.write(body)
                await writer.drain()
                status, got = await answer()
            data = await reader.readexactly(int(got.get("content-length", "0")))
        finally:
            if not sending.done():
                sending.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await sending
        return Reply(status, time.perf_counter() - t0, got, data)

    limit = timeout_s if hang_up_after_s is None else hang_up_after_s
    try:
        return await asyncio.wait_for(exchange(), limit)
    except TimeoutError:
        return Reply(None, time.perf_counter() - t0, error="hung_up" if hang_up_after_s is not None else "timeout")
    except (ConnectionError, asyncio.IncompleteReadError, IndexError, ValueError) as exc:
        return Reply(None, time.perf_counter() - t0, error=type(exc).__name__)
    finally:
        writer.close()


def run(coro: Any) -> Any:
    return asyncio.run(coro)


def multipart(image: bytes, fields: dict[str, str], filename: str = "image.png") -> tuple[bytes, dict[str, str]]:
    """A multipart body with the file ``image`` and the text ``fields``, and its Content-Type header."""
    boundary = f"patchpose{random.getrandbits(64):016x}"
    parts = [
        f'--{boundary}\r\nContent-Disposition: form-data; name="{k}"\r\n\r\n{v}\r\n'.encode() for k, v in fields.items()
    ]
    head = f'--{boundary}\r\nContent-Disposition: form-data; name="image"; filename="{filename}"\r\n\r\n'
    body = b"".join(parts) + head.encode() + image + f"\r\n--{boundary}--\r\n".encode()
    return body, {"Content-Type": f"multipart/form-data; boundary={boundary}"}


@dataclass(frozen=True)
class Kind:
    """A kind of request: its path and multipart fields (the bundled sample as the image)."""

    name: str
    path: str
    fields: dict[str, str]

    def body(self, image: bytes) -> tuple[bytes, dict[str, str]]:
        return multipart(image, self.fields)


REGION_POSE = Kind("pose with a region", "/pose", {"objects": "box", "region": REGION, "seed": "0"})
DETECT_POSE = Kind("pose with detection", "/pose", {"objects": "box", "seed": "0"})
DETECT_ALL = Kind("pose with detection, all objects", "/pose", {"seed": "0"})
DETECT_ONLY = Kind("detect", "/detect", {"objects": "box"})
OVERLAY = Kind("overlay with a region", "/pose?overlay=true", {"objects": "box", "region": REGION, "seed": "0"})


def server_s(reply: Reply) -> float | None:
    """The server's own time for the request (its ``Server-Timing: app;dur=`` header), s."""
    timing = reply.headers.get("server-timing", "")
    return float(timing.split("dur=")[1]) / 1e3 if "dur=" in timing else None


def in_flight(metrics: Reply) -> float:
    for line in metrics.body.decode().splitlines():
        if line.startswith("patchpose_requests_in_flight "):
            return float(line.split()[1])
    return 0.0


def summary(seconds: list[float]) -> dict[str, float]:
    if not seconds:
        return {}
    s = sorted(seconds)
    return {"n": len(s), "p50": s[len(s) // 2], "p99": s[min(len(s) - 1, int(0.99 * len(s)))], "max": s[-1]}


def tally(replies: list[Reply]) -> dict[str, int]:
    return dict(Counter(str(r.status) if r.status is not None else r.error for r in replies))


# --- liveness probes in their own process --------------------------------------------------------------------------


async def probe_loop(port: int, interval_s: float, duration_s: float, out: Path) -> None:
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    results, t_end = [], time.monotonic() + duration_s
    while not stop.is_set() and time.monotonic() < t_end:
        t0 = time.monotonic()
        reply = await http(port, "GET", "/health/live", timeout_s=3.0)
        results.append(
            {"status": reply.status, "seconds": reply.seconds, "error": reply.error, "server_s": server_s(reply)}
        )
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), max(0.0, interval_s - (time.monotonic() - t0)))
    out.write_text(json.dumps(results))


@contextlib.contextmanager
def probing(port: int, interval_s: float = 0.5, max_s: float = 900.0) -> Iterator[list[dict[str, Any]]]:
    """Liveness probes from a separate process while the block runs; the list fills with them at the end."""
    out = Path(tempfile.mkstemp(prefix="patchpose-probes-", suffix=".json")[1])
    cmd = [sys.executable, __file__, "probe", str(port), str(interval_s), str(max_s), str(out)]
    proc = subprocess.Popen(cmd, cwd=REPO)
    results: list[dict[str, Any]] = []
    try:
        time.sleep(0.3)
        yield results
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
        results += json.loads(out.read_text() or "[]")
        out.unlink()


def probe_report(probes: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [p["seconds"] for p in probes if p["status"] == 200]
    server = [p["server_s"] for p in probes if p["status"] == 200 and p["server_s"] is not None]
    return {
        "probes": len(probes),
        "failed": len(probes) - len(ok),
        "over_100ms": sum(s > 0.1 for s in ok),
        "latency_s": summary(ok),
        "server_s": summary(server),
    }


# --- scenarios -----------------------------------------------------------------------------------------------------


def poses(reply: Reply) -> Any:
    return [(i["object"], i["R"], i["t_mm"]) for i in reply.json()["instances"]]


async def fire(port: int, kind: Kind, image: bytes, n: int, gap_s: float = 0.0, **kw: Any) -> list[Reply]:
    """``n`` requests of ``kind``, started ``gap_s`` apart (0: at once), each on its own connection."""

    async def one(i: int) -> Reply:
        await asyncio.sleep(i * gap_s)
        body, headers = kind.body(image)
        return await http(port, "POST", kind.path, body, headers, **kw)

    return list(await asyncio.gather(*(one(i) for i in range(n))))


def capacity(server: Server, kind: Kind, image: bytes, seconds: float, clients: int = 4) -> float:
    """Requests per second answered 200 by ``clients`` closed-loop clients over ``seconds``."""

    async def loop(t_end: float) -> int:
        done = 0
        while time.monotonic() < t_end:
            body, headers = kind.body(image)
            done += (await http(server.port, "POST", kind.path, body, headers, timeout_s=120)).status == 200
        return done

    async def all_() -> int:
        t_end = time.monotonic() + seconds
        return sum(await asyncio.gather(*(loop(t_end) for _ in range(clients))))

    t0 = time.monotonic()
    done = run(all_())
    return float(done / (time.monotonic() - t0))


def shed_report(replies: list[Reply], reference: Any, deadline_s: float) -> dict[str, Any]:
    """Admitted answers (correct, in time) and refusals (503 with Retry-After, how fast), and anything else."""
    ok = [r for r in replies if r.status == 200]
    shed = [r for r in replies if r.status == 503]
    return {
        "requests": len(replies),
        "by_status": tally(replies),
        "answered": summary([r.seconds for r in ok]),
        "answered_wrong": sum(not same_poses(poses(r), reference) for r in ok),
        "answered_late": sum(r.seconds > deadline_s for r in ok),
        "shed": summary([r.seconds for r in shed]),
        "shed_server_s": summary([t for r in shed if (t := server_s(r)) is not None]),
        "shed_over_100ms": sum(r.seconds > 0.1 for r in shed),
        "shed_without_retry_after": sum("retry-after" not in r.headers for r in shed),
        "other": len(replies) - len(ok) - len(shed),
    }


def settle(server: Server, seconds: float = 6.0) -> None:
    """Wait until nothing is in flight, then ``seconds`` more (the memory trimmer runs when idle)."""
    t_end = time.monotonic() + 120
    while time.monotonic() < t_end and server.metrics().get("patchpose_requests_in_flight", 0.0) > 0:
        time.sleep(0.2)
    time.sleep(seconds)


def scenario_overload(
    models: Path, seconds: float, factor: float = 2.0, burst: int = 100, plain_burst: bool = False
) -> dict[str, Any]:
    """Twice the capacity of region requests for ``seconds``, then a burst of detection requests for all objects
    sent as curl sends large uploads (``Expect: 100-continue``: a request refused at its headers uploads nothing),
    and with ``plain_burst`` the same burst again from a client that sends every body whole first; liveness probed
    and memory followed throughout."""
    image = SAMPLE.read_bytes()
    deadline_s = 30.0
    with serving(models) as server, probing(server.port) as probes:
        ref_region = poses(run(fire(server.port, REGION_POSE, image, 1))[0])
        ref_all = poses(run(fire(server.port, DETECT_ALL, image, 1))[0])
        run(fire(server.port, REGION_POSE, image, 2))
        settle(server)
        idle_mb = server.rss_mb()
        rate = capacity(server, REGION_POSE, image, min(20.0, seconds / 2))
        arrivals = max(1, round(factor * rate * seconds))
        overload = run(fire(server.port, REGION_POSE, image, arrivals, gap_s=1.0 / (factor * rate), timeout_s=60))
        settle(server, 2.0)
        bursts = run(fire(server.port, DETECT_ALL, image, burst, timeout_s=60, expect_continue=True))
        settle(server, 2.0)
        plain = run(fire(server.port, DETECT_ALL, image, burst, timeout_s=60)) if plain_burst else []
        settle(server)
        after_mb = server.rss_mb()
        peak_mb = server.peak_rss_mb()
        t0 = time.perf_counter()
        after_ok = same_poses(poses(run(fire(server.port, REGION_POSE, image, 1))[0]), ref_region)
        next_s = time.perf_counter() - t0
    return {
        "capacity_per_s": rate,
        "offered_per_s": factor * rate,
        "seconds": seconds,
        "overload": shed_report(overload, ref_region, deadline_s),
        "burst": shed_report(bursts, ref_all, deadline_s),
        **({"burst_plain": shed_report(plain, ref_all, deadline_s)} if plain_burst else {}),
        "liveness": probe_report(probes),
        "memory_mb": {"idle": idle_mb, "peak": peak_mb, "after": after_mb, "limit": K8S_MEMORY_LIMIT_MB},
        "after": {"correct": after_ok, "seconds": next_s},
    }


def scenario_disconnect(models: Path, clients: int = 30, after_s: float = 0.5) -> dict[str, Any]:
    """``clients`` detection requests that hang up after ``after_s``: the server's CPU spent on them against what
    they would have cost, and the next request's latency against an idle one's. Admission is opened wide (nothing
    is refused) so that only cancellation can save the work."""
    image = SAMPLE.read_bytes()
    env = {
        "PATCHPOSE_MAX_QUEUED_REQUESTS": "64",
        "PATCHPOSE_MAX_QUEUE_WAIT_S": "600",
        "PATCHPOSE_REQUEST_TIMEOUT_S": "600",
    }
    with serving(models, env) as server:
        run(fire(server.port, DETECT_POSE, image, 1))
        alone, cpu = [], []
        for _ in range(3):
            c0, t0 = server.cpu_s(), time.perf_counter()
            assert run(fire(server.port, DETECT_POSE, image, 1))[0].status == 200
            alone.append(time.perf_counter() - t0)
            cpu.append(server.cpu_s() - c0)
        idle_s, cpu_one = statistics.median(alone), statistics.median(cpu)
        c0 = server.cpu_s()
        replies = run(fire(server.port, DETECT_POSE, image, clients, hang_up_after_s=after_s))
        settle(server, 0.5)
        spent = server.cpu_s() - c0
        cancelled = server.metrics().get('patchpose_cancelled_total{reason="client_gone"}', 0.0)
        t0 = time.perf_counter()
        next_ok = run(fire(server.port, DETECT_POSE, image, 1))[0].status == 200
        next_s = time.perf_counter() - t0
    return {
        "clients": clients,
        "hang_up_after_s": after_s,
        "by_outcome": tally(replies),
        "cpu_one_s": cpu_one,
        "cpu_spent_s": spent,
        "work_done": spent / (clients * cpu_one),
        "cancelled": cancelled,
        "idle_s": idle_s,
        "next_s": next_s,
        "next_ok": next_ok,
        "next_over_idle": next_s / idle_s,
    }


CROP_XY = (160, 240)
"""The 320 x 240 window of the sample around the box (for scenarios that need many requests in flight)."""


def cropped_sample() -> bytes:
    import cv2
    import numpy as np

    bgr = cv2.imdecode(np.frombuffer(SAMPLE.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    x, y = CROP_XY
    ok, buf = cv2.imencode(".png", bgr[y : y + 240, x : x + 320])
    assert ok
    return bytes(buf.tobytes())


def cropped(kind: Kind) -> Kind:
    """``kind`` on :func:`cropped_sample`: its region moved with the crop and the sample's camera with its
    principal point moved with it (a crop is not the training camera's frame)."""
    fields = dict(kind.fields)
    if "region" in fields:
        r = json.loads(fields["region"])
        fields["region"] = json.dumps({**r, "x": r["x"] - CROP_XY[0], "y": r["y"] - CROP_XY[1]})
    if kind.path.startswith(("/pose", "/detect")):
        K = json.loads((SAMPLE.parent / "gt.json").read_text())[SAMPLE.name]["K"]
        camera = {"fx": K[0][0], "fy": K[1][1], "cx": K[0][2] - CROP_XY[0], "cy": K[1][2] - CROP_XY[1]}
        fields["camera"] = json.dumps(camera)
    return Kind(kind.name, kind.path, fields)


def scenario_sigterm(models: Path, per_kind: int = 8, drain_s: float = 20.0) -> dict[str, Any]:
    """``per_kind`` requests of each kind in flight (the paper's pipeline, the sample's 320 x 240 window), then
    SIGTERM: all answered, new ones refused, exit 0 within the drain time."""
    image = cropped_sample()
    kinds = tuple(cropped(k) for k in (REGION_POSE, DETECT_POSE, DETECT_ONLY, OVERLAY))
    total = per_kind * len(kinds)
    env = {
        "PATCHPOSE_DRAIN_TIMEOUT_S": str(drain_s),
        "PATCHPOSE_PIPELINE": "paper",
        "PATCHPOSE_MAX_QUEUED_REQUESTS": "64",
        "PATCHPOSE_MAX_QUEUE_WAIT_S": "600",
    }
    with serving(models, env) as server:
        run(fire(server.port, kinds[1], image, 1))

        async def scene() -> tuple[list[Reply], Reply, Reply, Reply, float]:
            tasks = [asyncio.create_task(fire(server.port, k, image, per_kind, timeout_s=120)) for k in kinds]
            t_end = time.monotonic() + 30
            while time.monotonic() < t_end and in_flight(await http(server.port, "GET", "/metrics")) < total:
                await asyncio.sleep(0.02)
            t0 = time.monotonic()
            server.process.send_signal(signal.SIGTERM)
            await asyncio.sleep(0.3)
            body, headers = kinds[0].body(image)
            late = await http(server.port, "POST", "/pose", body, headers, timeout_s=10)
            ready = await http(server.port, "GET", "/health/ready", timeout_s=3)
            live = await http(server.port, "GET", "/health/live", timeout_s=3)
            replies = [r for group in await asyncio.gather(*tasks) for r in group]
            return replies, late, ready, live, t0

        replies, late, ready, live, t_signal = run(scene())
        rc = server.process.wait(drain_s + 30)
        exit_s = time.monotonic() - t_signal
    return {
        "in_flight": total,
        "by_status": tally(replies),
        "new_request": late.status or late.error,
        "new_request_code": late.json().get("code") if late.status else None,
        "ready_while_draining": ready.status,
        "live_while_draining": live.status,
        "exit_status": rc,
        "exit_s": exit_s,
        "drain_s": drain_s,
    }


def scenario_bad_models(models: Path, corrupt: str = "box", meshless: str = "duck") -> dict[str, Any]:
    """A copy of ``models`` with ``corrupt``'s ONNX file garbage and ``meshless``'s mesh gone: the others serve,
    readiness names the broken ones without a path, the log has the paths."""
    tmp = Path(tempfile.mkdtemp(prefix="patchpose-bad-"))
    try:
        root = tmp / "models"
        shutil.copytree(models, root, ignore=shutil.ignore_patterns("samples", "*.json", "*.md", "*.csv"))
        (root / corrupt / "model.onnx").write_bytes(b"not an onnx file")
        for mesh in (root / meshless).glob("*.ply"):
            mesh.unlink()
        good = sorted(p.name for p in root.iterdir() if p.is_dir() and p.name not in (corrupt, meshless))
        env = {"PATCHPOSE_READY_REQUIRES_ALL_MODELS": "false"}
        with serving(root, env, log_dir=tmp) as server:
            ready = run(http(server.port, "GET", "/health/ready"))
            image = SAMPLE.read_bytes()
            served = [run(fire(server.port, Kind(g, "/pose", {"objects": g}), image, 1))[0] for g in good]
            broken = run(fire(server.port, Kind(corrupt, "/pose", {"objects": corrupt}), image, 1))[0]
            log = server.log.read_text()
        bodies = ready.body.decode() + broken.body.decode()
        return {
            "ready": ready.status,
            "failed": sorted(ready.json().get("failed", {})),
            "served": {g: r.status for g, r in zip(good, served, strict=True)},
            "broken_request": (broken.status, broken.json().get("code")),
            "paths_in_answers": str(tmp) in bodies or re.search(r"""(^|[\s'"(])/[\w.-]+/""", bodies) is not None,
            "paths_in_log": str(root / corrupt) in log,
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# --- fuzzing -------------------------------------------------------------------------------------------------------

SIX = (  # the six inputs that answered 500 before, and their neighbours
    ("nested JSON in camera", {"camera": "[" * 5000 + "]" * 5000}),
    ("nested JSON in region", {"region": '{"x":' * 3000 + "1" + "}" * 3000}),
    ("objects ','", {"objects": ","}),
    ("objects ' , '", {"objects": " , "}),
    ("fx Infinity", {"camera": '{"fx": Infinity, "fy": 500, "cx": 320, "cy": 240}'}),
    ("cx NaN", {"camera": '{"fx": 500, "fy": 500, "cx": NaN, "cy": 240}'}),
    ("fx 1e308", {"camera": '{"fx": 1e308, "fy": 500, "cx": 320, "cy": 240}'}),
    ("a huge integer", {"region": '{"x": 1' + "0" * 5000 + ', "y": 0, "w": 10, "h": 10}'}),
    ("seed true", {"seed": "true"}),
)
SIX_JSON = (
    ("JSON objects []", {"objects": []}),
    ("JSON seed true", {"seed": True}),
    ("JSON w true", {"region": {"x": 0, "y": 0, "w": True, "h": 10}}),
    ("JSON num_patches 2.0", {"num_patches": 2.0}),
    ("JSON nested camera", {"camera": {"fx": [[[[[[[[1]]]]]]]]}}),
)


@dataclass
class FuzzLog:
    """What the fuzzed server answered: statuses, and every answer that broke a rule."""

    statuses: Counter[str] = field(default_factory=Counter)
    problems: list[str] = field(default_factory=list)

    def check(self, label: str, status: int | None, content_type: str, body: bytes, error: str = "") -> None:
        self.statuses[str(status) if status is not None else error] += 1
        if status is None:
            self.problems.append(f"{label}: no answer ({error})")
        elif status >= 500:
            self.problems.append(f"{label}: {status} {body[:200]!r}")
        elif status >= 400:
            try:
                parsed = json.loads(body)
            except ValueError:
                parsed = None
            if not (isinstance(parsed, dict) and "error" in parsed and "code" in parsed):
                self.problems.append(f"{label}: {status} without a JSON error body ({content_type})")

    @property
    def requests(self) -> int:
        return sum(self.statuses.values())


def png(width: int, height: int, seed: int) -> bytes:
    import cv2
    import numpy as np

    rng = np.random.default_rng(seed)
    ok, buf = cv2.imencode(".png", rng.integers(0, 256, (height, width, 3), dtype=np.uint8))
    assert ok
    return bytes(buf.tobytes())


def fuzz_settings(examples: int) -> Any:
    """Hypothesis settings of a fuzzing run: ``examples`` inputs, generated only (nothing fails, nothing to shrink),
    the same ones every run."""
    from hypothesis import HealthCheck, Phase, settings

    return settings(
        max_examples=examples,
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
        derandomize=True,
    )


def fuzz_schema(port: int, examples: int, log: FuzzLog) -> None:
    """Schemathesis over the served OpenAPI schema: every operation, valid and invalid inputs (fewer than
    ``examples`` where an operation has few distinct inputs)."""
    import requests
    import schemathesis
    from hypothesis import given
    from hypothesis.errors import Unsatisfiable
    from schemathesis import GenerationMode

    spec = run(http(port, "GET", "/openapi.json")).json()
    ops = [r.ok() for r in schemathesis.openapi.from_dict(spec).get_all_operations()]
    per = max(1, examples // (2 * len(ops)))
    session = requests.Session()

    def caller(label: str) -> Any:
        def call(case: Any) -> None:
            try:
                r = case.call(base_url=f"http://127.0.0.1:{port}", session=session, timeout=60)
            except requests.ConnectionError as exc:
                log.check(label, None, "", b"", f"connection error: {exc}")
                return
            log.check(label, r.status_code, r.headers.get("content-type", ""), r.content)

        return call

    for op in ops:
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            test = fuzz_settings(per)(given(case=op.as_strategy(generation_mode=mode))(caller(f"{op.label} {mode}")))
            with contextlib.suppress(Unsatisfiable):  # an operation without inputs has no invalid ones
                test()


def fuzz_requests(port: int, examples: int, log: FuzzLog, sample: bytes, objects: list[str]) -> None:
    """Hand-made requests (hypothesis): valid and broken images, valid and odd fields of ``objects``, both
    encodings, the fixed cases."""
    import base64

    from hypothesis import given
    from hypothesis import strategies as st

    valid = st.builds(png, st.integers(1, 96), st.integers(1, 96), st.integers(0, 99))
    images = st.one_of(
        valid,
        valid,
        valid,
        st.just(sample[: len(sample) // 2]),
        st.just(b"\x89PNG\r\n\x1a\n" + b"\x00\x00\x00\rIHDR" + (100_000).to_bytes(4, "big") * 2 + b"\x08\x02"),
        st.binary(max_size=64),
        st.just(b"\xff\xd8\xff\xe0" + bytes(30)),
    )
    scalars = st.one_of(
        st.integers(-(2**70), 2**70),
        st.floats(allow_nan=True, allow_infinity=True),
        st.booleans(),
        st.none(),
        st.text(max_size=12),
    )
    members = st.sampled_from(["x", "y", "w", "h", "fx", "fy", "cx", "cy", "z"])
    json_values = st.recursive(
        scalars,
        lambda inner: st.lists(inner, max_size=3) | st.dictionaries(members, inner, max_size=5),
        max_leaves=12,
    )
    keys = st.sampled_from(["objects", "camera", "region", "num_patches", "seed", "max_instances", "bogus"])
    texts = st.one_of(st.text(max_size=40), json_values.map(json.dumps), st.integers(-5, 3000).map(str))
    bad_forms = st.dictionaries(keys, texts, max_size=4)
    corner, side = st.integers(-40, 120), st.integers(1, 200)
    box = st.builds(lambda x, y, w, h: json.dumps({"x": x, "y": y, "w": w, "h": h}), corner, corner, side, side)
    # the images are not the models' training size: a valid request names a camera, its principal point near them
    camera = st.builds(
        lambda f, c: json.dumps({"fx": f, "fy": f, "cx": c, "cy": c}), st.floats(1, 5000), st.floats(-1, 2)
    )
    good = {
        "objects": st.sampled_from([*objects, ",".join(objects)]),
        "region": box,
        "num_patches": st.integers(1, 64).map(str),
        "seed": st.integers(0, 2**63 - 1).map(str),
        "max_instances": st.integers(1, 3).map(str),
    }
    good_forms = st.fixed_dictionaries({"camera": camera}, optional=good)
    forms = st.one_of(good_forms, bad_forms)
    paths = st.sampled_from(["/pose", "/detect", "/pose?overlay=true", "/pose?overlay=maybe"])
    timeouts = st.one_of(
        st.none(), st.none(), st.none(), st.sampled_from(["0", "-1", "abc", "1e9", "0.5", "30", "NaN", ""])
    )
    raws = st.one_of(st.none(), st.none(), json_values)

    @fuzz_settings(examples)
    @given(image=images, form=forms, path=paths, as_json=st.booleans(), raw=raws, timeout=timeouts)
    def call(image: bytes, form: dict[str, str], path: str, as_json: bool, raw: Any, timeout: str | None) -> None:
        headers = {} if timeout is None else {"X-Request-Timeout": timeout}
        if as_json:
            payload: dict[str, Any] = {"image_base64": base64.b64encode(image).decode()}
            payload.update({k: as_json_value(k, v) for k, v in form.items()})
            if raw is not None:
                payload[sorted(form)[0] if form else "camera"] = raw
            body = json.dumps(payload, allow_nan=True).encode()
            headers["Content-Type"] = "application/json"
        else:
            body, ctype = multipart(image, form)
            headers.update(ctype)
        reply = run(http(port, "POST", path, body, headers, timeout_s=60))
        content_type = reply.headers.get("content-type", "")
        log.check(f"POST {path} {form!r:.120}", reply.status, content_type, reply.body, reply.error)

    call()
    for label, fields in SIX:
        body, headers = multipart(sample, fields)
        reply = run(http(port, "POST", "/pose", body, headers))
        log.check(label, reply.status, reply.headers.get("content-type", ""), reply.body, reply.error)
        if reply.status is not None and reply.status < 500 and reply.status != 422:
            log.problems.append(f"{label}: answered {reply.status}, not 422")
    for label, extra in SIX_JSON:
        body = json.dumps({"image_base64": base64.b64encode(sample).decode(), **extra}).encode()
        reply = run(http(port, "POST", "/pose", body, {"Content-Type": "application/json"}))
        log.check(label, reply.status, reply.headers.get("content-type", ""), reply.body, reply.error)
        if reply.status != 422:
            log.problems.append(f"{label}: answered {reply.status}, not 422")


def as_json_value(key: str, text: str) -> Any:
    """A multipart field's text as the JSON body's value: ``objects`` a list, the others parsed where they parse."""
    if key == "objects":
        return [o for o in text.split(",") if o]
    try:
        return json.loads(text)
    except ValueError:
        return text


def same_poses(a: Any, b: Any, tol: float = 1e-6) -> bool:
    """Whether two lists of ``(object, R, t_mm)`` agree to ``tol`` (relative)."""
    import numpy as np

    return len(a) == len(b) and all(
        oa == ob and np.allclose(Ra, Rb, atol=tol) and np.allclose(ta, tb, rtol=tol, atol=1e-6)
        for (oa, Ra, ta), (ob, Rb, tb) in zip(a, b, strict=True)
    )


def scenario_fuzz(
    models: Path,
    examples: int,
    sample: bytes | None = None,
    fields: dict[str, str] | None = None,
    env: dict[str, str] | None = None,
) -> dict[str, Any]:
    """``examples`` generated requests (half schema-driven, half hand-made) plus the fixed cases; then the server
    must be ready and answer the sample's pose exactly as before."""
    sample = SAMPLE.read_bytes() if sample is None else sample
    kind = Kind("sample", "/pose", fields or {"objects": "box", "region": REGION, "seed": "0"})
    log = FuzzLog()
    with serving(models, env) as server:
        before = poses(run(fire(server.port, kind, sample, 1))[0])
        fuzz_schema(server.port, examples // 2, log)
        names = [m["name"] for m in run(http(server.port, "GET", "/models")).json()["models"]]
        fuzz_requests(server.port, max(1, examples - log.requests), log, sample, names)
        ready = run(http(server.port, "GET", "/health/ready")).status
        after = run(fire(server.port, kind, sample, 1))[0]
        alive = server.process.poll() is None
    return {
        "requests": log.requests,
        "by_status": dict(log.statuses),
        "server_errors": sum(v for k, v in log.statuses.items() if k.isdigit() and int(k) >= 500),
        "no_answer": sum(v for k, v in log.statuses.items() if not k.isdigit()),
        "problems": log.problems[:20],
        "ready_after": ready,
        "alive_after": alive,
        "same_pose_after": after.status == 200 and same_poses(poses(after), before),
    }


def request_costs(models: Path, pipeline: str, kinds: tuple[Kind, ...], width: int, height: int) -> list[int]:
    """The estimated cost (:mod:`service.cost`) of each kind, as the server computes it, for the bundled sample."""
    from service.cost import CostQuery, detect_cost, request_cost
    from service.model import OnnxModel, find_model_files
    from service.settings import Settings

    config = Settings(pipeline=pipeline).pipeline_config()
    metas = {m.meta.name: m.meta for m in (OnnxModel.load(f) for f in find_model_files(models))}
    out = []
    for kind in kinds:
        names = kind.fields["objects"].split(",") if "objects" in kind.fields else sorted(metas)
        objects = [(config.for_model(metas[n]), metas[n]) for n in names]
        if kind.path == "/detect":
            out.append(detect_cost(objects, width, height))
        else:
            out.append(request_cost(objects, width, height, CostQuery(detection="region" not in kind.fields)))
    return out


def scenario_cost(models: Path, repeats: int = 3) -> dict[str, Any]:
    """The server's CPU time per request of each kind against its estimated cost: the cost model's check (a constant
    CPU per unit across kinds means the weights are right)."""
    image = SAMPLE.read_bytes()
    out: dict[str, Any] = {}
    plan = {"default": (REGION_POSE, DETECT_POSE, DETECT_ALL, DETECT_ONLY), "paper": (REGION_POSE, DETECT_POSE)}
    for pipeline, kinds in plan.items():
        costs = request_costs(models, pipeline, kinds, 640, 480)
        with serving(models, {"PATCHPOSE_PIPELINE": pipeline}) as server:
            for kind, cost in zip(kinds, costs, strict=True):
                run(fire(server.port, kind, image, 1))
                cpu = []
                for _ in range(repeats):
                    c0 = server.cpu_s()
                    assert run(fire(server.port, kind, image, 1))[0].status == 200
                    cpu.append(server.cpu_s() - c0)
                spent = statistics.median(cpu)
                out[f"{pipeline}: {kind.name}"] = {"cost": cost, "cpu_s": spent, "cpu_ms_per_unit": 1e3 * spent / cost}
    return out


def load_average() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


SCENARIOS = ("cost", "fuzz", "overload", "disconnect", "sigterm", "bad_models")


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args and args[0] == "probe":
        port, interval, duration, out = args[1:5]
        asyncio.run(probe_loop(int(port), float(interval), float(duration), Path(out)))
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", type=Path, default=MODELS)
    p.add_argument("--scenario", action="append", choices=SCENARIOS)
    p.add_argument("--quick", action="store_true", help="the short versions (the reliability tests' sizes)")
    p.add_argument("--json", type=Path, help="also write the results here")
    opts = p.parse_args(args)
    results: dict[str, Any] = {"load_average_before": load_average(), "cpus": os.cpu_count()}
    for name in opts.scenario or SCENARIOS:
        t0 = time.monotonic()
        if name == "cost":
            results[name] = scenario_cost(opts.models)
        elif name == "fuzz":
            results[name] = scenario_fuzz(opts.models, 300 if opts.quick else 1200)
        elif name == "overload":
            results[name] = scenario_overload(opts.models, 15.0 if opts.quick else 60.0, plain_burst=not opts.quick)
        elif name == "disconnect":
            results[name] = scenario_disconnect(opts.models)
        elif name == "sigterm":
            results[name] = scenario_sigterm(opts.models)
        else:
            results[name] = scenario_bad_models(opts.models)
        results[name]["wall_s"] = time.monotonic() - t0
        print(json.dumps({name: results[name]}, indent=1), flush=True)
    results["load_average_after"] = load_average()
    print(f"load average before {results['load_average_before']}, after {results['load_average_after']}")
    if opts.json:
        opts.json.parent.mkdir(parents=True, exist_ok=True)
        opts.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
