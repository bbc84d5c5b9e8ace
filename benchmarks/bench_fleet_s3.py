"""Benchmark of ``harpnext fleet`` on an object store (moto's S3 server on 127.0.0.1) against local disk.

    python benchmarks/bench_fleet_s3.py [--sizes-mb 100,1000] [--scans 4] [--points 30000]
                                        [--camera-mb 4] [--device cpu] [--json OUT]

For each size, writes one ROS 2 MCAP of that size: ``--scans`` LiDAR scans spread among large
camera-like messages (``--camera-mb`` of random bytes each, zstd chunks as a recorder writes them).
Then, in fresh processes, one worker each: ``harpnext fleet`` of the folder into a local folder,
and of the same log uploaded to the S3 server into an ``s3://`` prefix (the MCAP read in place in
one streamed GET, the output streamed out in a multipart upload). Samples the resident memory of the
fleet's process tree (driver and workers, not the S3 server) every 50 ms.

Prints a table: wall time on disk and through S3 (their ratio), the time the S3 server alone takes
to serve the log and take the output (the same bytes copied in one stream and one multipart upload,
no labelling: the floor of the S3 fleet's extra time), and the fleet's peak RSS on each; then the
peak RSS growth from the smallest to the largest log (flat = the log is never held
whole). The S3 server is moto's, in a process of its own; without ``--weights`` a random network
is used (speed does not depend on the weights).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
CAMERA_MSGDEF = (
    "std_msgs/Header header\nstring format\nuint8[] data\n" + "=" * 80 + "\nMSG: std_msgs/Header\n"
    "builtin_interfaces/Time stamp\nstring frame_id\n" + "=" * 80 + "\nMSG: builtin_interfaces/Time\n"
    "int32 sec\nuint32 nanosec\n"
)


def _cloud(rng: np.random.Generator, points: int, t: int) -> dict:
    """A PointCloud2 message (x, y, z, intensity as float32) of a spinning-LiDAR-like cloud."""
    az, el = rng.uniform(-np.pi, np.pi, points), rng.uniform(-0.5, 0.2, points)
    r = rng.uniform(1.5, 60, points)
    xyzi = np.stack(
        [
            r * np.cos(el) * np.cos(az),
            r * np.cos(el) * np.sin(az),
            r * np.sin(el),
            rng.uniform(0, 255, points),
        ],
        axis=1,
    ).astype("<f4")
    fields = [{"name": n, "offset": 4 * i, "datatype": 7, "count": 1} for i, n in enumerate("xyz")]
    fields.append({"name": "intensity", "offset": 12, "datatype": 7, "count": 1})
    return {
        "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "lidar"},
        "height": 1,
        "width": points,
        "fields": fields,
        "is_bigendian": False,
        "point_step": 16,
        "row_step": 16 * points,
        "data": xyzi.tobytes(),
        "is_dense": True,
    }


def write_log(path: Path, size_mb: int, scans: int, points: int, camera_mb: float) -> None:
    """An MCAP of about ``size_mb`` MB: ``scans`` scans evenly among camera messages of random bytes."""
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    rng = np.random.default_rng(0)
    frames = max(int(size_mb / camera_mb), scans)
    scan_at = set(np.linspace(0, frames - 1, scans).astype(int).tolist())
    image = rng.integers(0, 256, int(camera_mb * 1e6), dtype=np.uint8).tobytes()
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=8 * 1024 * 1024)
        pc = w.register_msgdef(
            "sensor_msgs/msg/PointCloud2", ts.generate_msgdef("sensor_msgs/msg/PointCloud2", ros_version=2)[0]
        )
        cam = w.register_msgdef("sensor_msgs/msg/CompressedImage", CAMERA_MSGDEF)
        for i in range(frames):
            t = 1_000_000_000 + i * 50_000_000
            header = {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "camera"}
            w.write_message("/camera", cam, {"header": header, "format": "jpeg", "data": image}, log_time=t)
            if i in scan_at:
                w.write_message("/points", pc, _cloud(rng, points, t), log_time=t + 1)
        w.finish()


def _tree_rss(pid: int) -> int:
    """Resident bytes of ``pid`` and all its descendants (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry))
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        todo.extend(children.get(p, []))
        try:
            with open(f"/proc/{p}/statm") as f:
                total += int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
        except (OSError, IndexError, ValueError):
            pass
    return total


def run_fleet(args: list[str], env: dict[str, str]) -> tuple[float, int]:
    """(wall seconds, peak RSS of the process tree) of ``python -m pipeline fleet ARGS``."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline", "fleet", *args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    peak = 0
    done = threading.Event()
    err: list[str] = []
    threading.Thread(target=lambda: (err.append(proc.stderr.read()), done.set()), daemon=True).start()
    while proc.poll() is None:
        peak = max(peak, _tree_rss(proc.pid))
        time.sleep(0.05)
    wall = time.perf_counter() - t0
    done.wait(5)
    if proc.returncode != 0:
        raise SystemExit(f"harpnext fleet failed ({proc.returncode}): {''.join(err).strip()[-2000:]}")
    return wall, peak


def start_s3() -> tuple[subprocess.Popen, str]:
    """moto's S3 server in a process of its own on 127.0.0.1 (a free port); (process, endpoint)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code = (
        "import time; from moto.moto_server.threaded_moto_server import ThreadedMotoServer as S; "
        f"S(ip_address='127.0.0.1', port={port}, verbose=False).start(); time.sleep(10**6)"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    endpoint = f"http://127.0.0.1:{port}"
    for _ in range(200):
        try:
            urllib.request.urlopen(f"{endpoint}/moto-api/", timeout=1)
            return proc, endpoint
        except OSError:
            time.sleep(0.1)
    proc.kill()
    raise SystemExit("the moto S3 server did not start")


def s3_env(endpoint: str) -> dict[str, str]:
    return {
        "AWS_ACCESS_KEY_ID": "bench",
        "AWS_SECRET_ACCESS_KEY": "bench",
        "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_ENDPOINT_URL": endpoint,
        "FSSPEC_S3_ENDPOINT_URL": endpoint,
        "NO_PROXY": "127.0.0.1",
    }


def store_alone(src: str, dst: str) -> float:
    """Seconds to copy the object ``src`` to ``dst`` as the fleet moves it (streamed in, multipart out)."""
    import shutil

    from pipeline.object_store import ObjectWriter, open_read

    t = time.perf_counter()
    with open_read(src) as f:
        out = ObjectWriter(dst)
        shutil.copyfileobj(f, out.file, 4 * 1024 * 1024)
        out.commit()
    return time.perf_counter() - t


def _weights(work: Path, given: Path | None) -> Path:
    if given is not None:
        return given
    from harpnext import Segmenter
    from harpnext.inference.weights_file import save_weights

    seg = Segmenter(preset="nuscenes", device="cpu")
    save_weights(seg.model, work / "random.safetensors", seg.preset)
    return work / "random.safetensors"


def measure(a: argparse.Namespace, work: Path, endpoint: str) -> list[dict]:
    """One row per log size: the fleet on local disk, then through S3."""
    import s3fs

    env = {
        **os.environ,
        **s3_env(endpoint),
        "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
    }
    os.environ.update(s3_env(endpoint))
    fs = s3fs.S3FileSystem(endpoint_url=endpoint)
    fs.mkdir("drives")
    fs.mkdir("labels")
    common = ["-w", str(_weights(work, a.weights)), "--device", a.device, "--workers", "1", "-q"]
    rows = []
    for mb in a.sizes_mb:
        src = work / f"logs{mb}"
        src.mkdir()
        write_log(src / "drive.mcap", mb, a.scans, a.points, a.camera_mb)
        size = (src / "drive.mcap").stat().st_size
        fs.put_file(str(src / "drive.mcap"), f"drives/s{mb}/drive.mcap")
        disk_s, disk_rss = run_fleet([str(src), "-o", str(work / f"out{mb}"), *common], env)
        s3_s, s3_rss = run_fleet([f"s3://drives/s{mb}/", "-o", f"s3://labels/s{mb}", *common], env)
        out = fs.info(f"labels/s{mb}/drive.mcap")["size"]
        assert out >= size, "the S3 output is smaller than its input"
        store_s = store_alone(f"s3://labels/s{mb}/drive.mcap", f"s3://labels/s{mb}/copy.mcap")
        (src / "drive.mcap").unlink()
        rows.append(
            {"log_mb": size / 1e6, "disk_s": disk_s, "s3_s": s3_s, "store_s": store_s}
            | {"disk_rss": disk_rss, "s3_rss": s3_rss}
        )
        fs.rm(f"drives/s{mb}", recursive=True)
        fs.rm(f"labels/s{mb}", recursive=True)
    return rows


def report(rows: list[dict], a: argparse.Namespace) -> None:
    print(f"{a.scans} scans x {a.points} points among {a.camera_mb} MB camera messages, device {a.device}, "
          f"1 worker, {os.cpu_count()} CPUs; S3: moto on 127.0.0.1")  # fmt: skip
    print(f"| {'log MB':>7} | {'disk s':>7} | {'S3 s':>7} | {'S3 / disk':>9} | {'S3 server alone s':>17} | "
          f"{'disk peak RSS MB':>16} | {'S3 peak RSS MB':>14} |")  # fmt: skip
    print(f"|{'-' * 9}|{'-' * 9}|{'-' * 9}|{'-' * 11}|{'-' * 19}|{'-' * 18}|{'-' * 16}|")
    for r in rows:
        ratio, disk, s3 = r["s3_s"] / r["disk_s"], r["disk_rss"] / 1e6, r["s3_rss"] / 1e6
        print(f"| {r['log_mb']:7.0f} | {r['disk_s']:7.2f} | {r['s3_s']:7.2f} | {ratio:9.2f} | "
              f"{r['store_s']:17.2f} | {disk:16.0f} | {s3:14.0f} |")  # fmt: skip
    lo, hi = rows[0], rows[-1]
    disk, s3 = hi["disk_rss"] / lo["disk_rss"] - 1, hi["s3_rss"] / lo["s3_rss"] - 1
    print(f"peak RSS from {lo['log_mb']:.0f} MB to {hi['log_mb']:.0f} MB: disk {disk:+.1%}, S3 {s3:+.1%}")


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes-mb", type=lambda s: [int(x) for x in s.split(",")], default=[100, 1000])
    ap.add_argument("--scans", type=int, default=4)
    ap.add_argument("--points", type=int, default=30_000)
    ap.add_argument("--camera-mb", type=float, default=4.0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--weights", type=Path)
    ap.add_argument("--json", type=Path, help="also write the figures here")
    a = ap.parse_args(argv)
    server, endpoint = start_s3()
    try:
        with tempfile.TemporaryDirectory(prefix="harpnext-bench-s3-") as tmp:
            rows = measure(a, Path(tmp), endpoint)
    finally:
        server.kill()
        server.wait()
    report(rows, a)
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()
