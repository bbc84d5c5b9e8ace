"""Benchmark of ``harpnext label``: where the time goes, the I/O floor, and memory vs log length.

    python benchmarks/bench_label.py [--scans 4] [--points 30000] [--factor 10] [--device auto]
                                     [--batch-size N] [--compression zstd zstd:3 lz4 none]
                                     [--io-reps 3] [--pace-reps 3] [--paired-reps 5]
                                     [--threads N] [--compress-threads N]
                                     [--weights PATH] [--json OUT]

1. Writes a synthetic ROS 2 MCAP (PointCloud2, 32-byte points with padding, ring and time, plus
   a small String topic) of ``--scans`` scans, and one ``--factor`` times longer.
2. Times each stage on the short log, in one thread so the stages do not overlap:
   read+decode (stream source + codec), device pre-processing (upload, filter, projection),
   network (forward + softmax), encode+write (labelled clouds + every record into a zstd MCAP).
3. Times a plain copy of the same file with the ``mcap`` library (reader -> writer) for each
   compression: the I/O floor. Our read+decode+encode+write is timed beside it, alternated, the
   best of ``--io-reps`` runs on each side, and given as a multiple of it, with the bytes each
   writes (we write every cloud and its labelled copy) and the multiple per byte written. A
   compression is ``zstd``, ``lz4`` or ``none``, or with a level, ``zstd:3``; the copy always
   writes at mcap's fixed levels (zstd 3, lz4 0), so ``zstd:3`` is the like-for-like row and
   ``zstd`` (our default level 1) is what a job writes. Our writer compresses as the job does on
   this device: on the CPU inline, on CUDA on its pool's threads; ``--compress-threads N`` sets
   N pool threads instead (0: inline).
4. Runs ``--pace-reps`` rounds, each in fresh processes: the long log's scans through
   ``Segmenter.predict`` one batch after another (decoded first, one warm-up batch), then the real
   job (``harpnext label``, as the command runs it) on both logs. A round's pace is the job's wall time
   per extra scan (long less short: start-up cancels) over ``predict``'s; the median counts and the
   range shows what the shared machine adds. Peak RSS of both jobs; flat memory means the 10x peak
   is within 10% of the 1x. Start-up (importing torch, the weights) is in these jobs.
5. The pace, measured in this process (``--paired-reps``, default 5): the whole job on the long
   log with the network already loaded, as a fleet worker runs it, over ``predict`` on the same
   scans, the two alternated seconds apart, for each compression in the job's own I/O mode and
   for the first compression in the other mode too (on the CPU: decode and write threads beside
   the network). Each ratio includes opening the log and committing the file; the median counts.
   Beside it, each job's wall time over its own time in ``predict`` (the same seconds, so the
   machine's drift between runs cancels: what the job adds to the network) and its ``predict``
   over ``predict`` alone (what the job's I/O costs the network); their product is the ratio.
Without ``--weights`` a fresh random network is used (speed does not depend on the weights).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def write_log(path: Path, scans: int, points: int, seed: int = 0, vary: float = 0.0) -> None:
    """A ROS 2 MCAP of ``scans`` PointCloud2 messages at 10 Hz and a 2 Hz String topic.

    With ``vary`` > 0 each scan's point count is drawn uniformly from ``points * (1 +- vary)``.
    """
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    rng = np.random.default_rng(seed)
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "ring", "time"],
            "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
            "offsets": [0, 4, 8, 16, 20, 24],
            "itemsize": 32,
        }
    )
    fields = [
        {"name": n, "offset": o, "datatype": d, "count": 1}
        for n, o, d in (
            ("x", 0, 7),
            ("y", 4, 7),
            ("z", 8, 7),
            ("intensity", 16, 7),
            ("ring", 20, 4),
            ("time", 24, 7),
        )
    ]
    with open(path, "wb") as f:
        w = Writer(f)
        pc = w.register_msgdef(
            "sensor_msgs/msg/PointCloud2",
            ts.generate_msgdef("sensor_msgs/msg/PointCloud2", ros_version=2)[0],
        )
        st = w.register_msgdef("std_msgs/msg/String", "string data\n")
        mean_points = points
        for i in range(scans):
            if vary > 0:
                points = int(rng.integers(int(mean_points * (1 - vary)), int(mean_points * (1 + vary)) + 1))
            ring = rng.integers(0, 32, points)
            el = np.deg2rad(-30 + ring * 40 / 31)
            az = rng.uniform(-np.pi, np.pi, points)
            r = rng.uniform(1.5, 60, points)
            a = np.zeros(points, dt)
            a["x"], a["y"], a["z"] = (
                r * np.cos(el) * np.cos(az),
                r * np.cos(el) * np.sin(az),
                r * np.sin(el),
            )
            a["intensity"], a["ring"], a["time"] = (
                rng.uniform(0, 255, points),
                ring,
                np.linspace(0, 0.1, points),
            )
            t = 1_000_000_000 + i * 100_000_000
            msg = {
                "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "lidar"},
                "height": 1,
                "width": points,
                "fields": fields,
                "is_bigendian": False,
                "point_step": 32,
                "row_step": 32 * points,
                "data": a.tobytes(),
                "is_dense": False,
            }
            w.write_message("/points", pc, msg, log_time=t, publish_time=t, sequence=i)
            if i % 5 == 0:
                w.write_message("/status", st, {"data": f"scan {i}"}, log_time=t + 1, publish_time=t + 1)
        w.finish()


def mcap_copy(src: Path, dst: Path, compression: str = "zstd") -> float:
    """The I/O floor: read every record with the mcap library and write it with ``compression``."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    t0 = time.perf_counter()
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        r = make_reader(fi)
        w = Writer(fo, compression=kind[compression])
        w.start(profile=r.get_header().profile, library="copy")
        schemas, channels = {}, {}
        for sch, ch, m in r.iter_messages(log_time_order=False):
            if ch.id not in channels:
                if sch.id not in schemas:
                    schemas[sch.id] = w.register_schema(sch.name, sch.encoding, sch.data)
                channels[ch.id] = w.register_channel(
                    ch.topic, ch.message_encoding, schemas[sch.id], ch.metadata
                )
            w.add_message(channels[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return time.perf_counter() - t0


def split_compression(spec: str) -> tuple[str, int | None]:
    """``"zstd:3"`` -> ("zstd", 3); ``"lz4"`` -> ("lz4", None): the compression's default level."""
    name, _, level = spec.partition(":")
    return name, int(level) if level else None


def write_labelled(
    items,
    results,
    profile: str,
    out: Path,
    compression: str,
    threads: int | None = None,
    reserved: tuple[frozenset[int], frozenset[int]] = (frozenset(), frozenset()),
) -> float:
    """Encode every labelled cloud and write it with every record: the job's sink on its own,
    keeping the input's ids and copying its chunks whole where the compression matches, as the job
    does for an MCAP input (``items`` read with ``chunks=True``)."""
    from pipeline.sinks import LabelledScan, McapSink

    name, level = split_compression(compression)
    t0 = time.perf_counter()
    sink = McapSink(
        out,
        profile=profile,
        library="bench",
        overwrite=True,
        compression=name,
        compression_level=level,
        compress_threads=threads,
        keep_ids=True,
        reserved_ids=reserved,
    )
    it_results = iter(results)
    for it in items:
        sink.copy(it.record)
        if it.points is not None:
            lab, sc = next(it_results)
            sink.add_scan(
                LabelledScan(it.record, it.cloud, it.topic.codec, it.points, lab, sc, it.frame_index)
            )
    sink.commit({"bench": "1"})
    return time.perf_counter() - t0


def read_and_decode(log: Path, intensity_max: float) -> tuple[list, str, float]:
    """Every record of the MCAP ``log`` read (its chunks too, whole) and every cloud decoded, as
    the job does: (prepared items, the log's profile, seconds)."""
    from pipeline.label import TopicPlan
    from pipeline.sources.mcap_source import McapSource

    plan = TopicPlan((), intensity_max, None, "/labelled", lambda s: None)
    t0 = time.perf_counter()
    with McapSource(log) as src:
        profile = src.profile
        items = [plan.prepare(r) for r in src.records(chunks=True)]
    return items, profile, time.perf_counter() - t0


def summary_ids(log: Path) -> tuple[frozenset[int], frozenset[int]]:
    """The schema and channel ids ``log``'s summary lists (the sink numbers its own above them)."""
    from pipeline.sources.mcap_source import McapSource

    with McapSource(log) as src:
        return src.summary_ids()


def io_figures(
    log: Path, work: Path, intensity_max: float, compression: str, reps: int, threads: int | None = None
) -> dict:
    """Our I/O path (read + decode, then encode + write of the last ``stage_times`` run's labels)
    against a plain ``mcap`` copy with the same compression: each side the best of ``reps`` runs,
    alternated, so both are measured alike. Also the bytes each writes, and the ratio per byte."""
    results = STATE["last"][1]
    read = write = copy = float("inf")
    name = split_compression(compression)[0]
    ours, plain = work / f"io-{compression}.mcap", work / f"copy-{name}.mcap"
    for _ in range(reps):
        items, profile, t = read_and_decode(log, intensity_max)
        read = min(read, t)
        write = min(
            write, write_labelled(items, results, profile, ours, compression, threads, summary_ids(log))
        )
        del items
        copy = min(copy, mcap_copy(log, plain, name))
    bytes_ratio = ours.stat().st_size / plain.stat().st_size
    ratio = (read + write) / copy
    return {
        "read_decode_s": read,
        "encode_write_s": write,
        "io_s": read + write,
        "mcap_copy_s": copy,
        "ratio": ratio,
        "bytes_ratio": bytes_ratio,
        "ratio_per_byte": ratio / bytes_ratio,
    }


def stage_times(log: Path, out: Path, seg, batch_size: int, compression: str = "zstd") -> dict[str, float]:
    """Each stage of the job on its own, in this thread."""
    import torch

    from harpnext.model.preprocess import preprocess

    def sync():
        if seg.device.type == "cuda":
            torch.cuda.synchronize()

    items, profile, read_decode = read_and_decode(log, seg.preset.intensity_max)
    scans = [it for it in items if it.points is not None]
    pre = net = 0.0
    results = []
    with torch.inference_mode():
        for i in range(0, len(scans), batch_size):
            chunk = scans[i : i + batch_size]
            sync()
            t0 = time.perf_counter()
            pts = torch.from_numpy(np.concatenate([c.points for c in chunk])).to(seg.device)
            sizes = torch.tensor([len(c.points) for c in chunk], device=seg.device)
            valid = torch.isfinite(pts[:, :3]).all(1) & (pts[:, :3].abs().sum(1) > 0)
            scan_of = torch.repeat_interleave(torch.arange(len(chunk), device=seg.device), sizes)
            batch = preprocess(pts[valid], torch.bincount(scan_of[valid], minlength=len(chunk)), seg.preset)
            sync()
            t1 = time.perf_counter()
            logits = seg.inference_model(batch, with_aux=False)["logits"]
            score, label = torch.softmax(logits.float(), 1).max(1)
            label, score = label.to(torch.uint8).cpu().numpy(), score.cpu().numpy()
            sync()
            net += time.perf_counter() - t1
            pre += t1 - t0
            off = 0
            for c in chunk:  # valid points only here; the job fills 255/0 for the others
                n = len(c.points)
                lab = np.full(n, 255, np.uint8)
                sc = np.zeros(n, np.float32)
                v = np.isfinite(c.points[:, :3]).all(1)
                k = int(v.sum())
                lab[v], sc[v] = label[off : off + k], score[off : off + k]
                off += k
                results.append((lab, sc))
    encode_write = write_labelled(  # no overlap
        items, results, profile, out, compression, threads=0, reserved=summary_ids(log)
    )
    STATE["last"] = (items, results, profile)
    return {  # Segmenter.predict itself is timed in fresh processes, by pace_rounds
        "read_decode": read_decode,
        "preprocess": pre,
        "network": net,
        "encode_write": encode_write,
    }


STATE: dict = {}  # the last stage_times run's decoded records and labels, to re-encode

CHILD = """
import json, resource, sys, time
from pathlib import Path
from harpnext.inference.allocator import retain_freed_memory
retain_freed_memory()  # as the harpnext command line does
mode, log, out, weights, device, batch, precision, threads = sys.argv[1:9]
compression, _, level = sys.argv[10].partition(":")
batch = int(batch) or None
if int(threads):
    import torch
    torch.set_num_threads(int(threads))
if mode == "job":
    from pipeline.label import LabelOptions, run_label
    o = LabelOptions(input=Path(log), output=Path(out), weights=Path(weights), device=device,
                     batch_size=batch, precision=precision, overwrite=True, quiet=True,
                     compression=compression, compression_level=int(level) if level else None)
    s = run_label(o)
    fig = {"wall_s": s.wall_s, "scans": s.scans, "scans_per_s": s.scans_per_s, "timings": s.timings}
else:  # predict: the same scans, decoded first, through Segmenter.predict one batch after another
    from harpnext import Segmenter
    from harpnext.inference.batch_size import auto_batch_size
    sys.path.insert(0, sys.argv[9])  # this benchmark's folder
    from bench_label import read_and_decode
    seg = Segmenter.from_weights(Path(weights), device=device, precision=precision)
    items = read_and_decode(Path(log), seg.preset.intensity_max)[0]
    scans = [it.points for it in items if it.points is not None]
    batch = batch or auto_batch_size(seg.device, seg.preset, seg.precision)
    seg.predict(scans[:batch])  # warm-up: the job's first batch pays for its kernels too
    t0 = time.perf_counter()
    for i in range(0, len(scans), batch):
        seg.predict(scans[i : i + batch])
    t = time.perf_counter() - t0
    fig = {"predict_s": t, "scans": len(scans), "predict_per_scan_s": t / len(scans)}
fig["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(fig))
"""


def run_child(
    mode: str,
    log: Path,
    out: Path,
    weights: Path,
    device: str,
    batch_size: int | None,
    precision: str,
    threads: int = 0,
    compression: str = "zstd",
) -> dict:
    """``mode`` "job" (the real job) or "predict" (its scans through ``Segmenter.predict`` alone) in a
    fresh process, so its peak RSS and its pace are its own."""
    res = subprocess.run(
        [
            sys.executable,
            "-c",
            CHILD,
            mode,
            str(log),
            str(out),
            str(weights),
            device,
            str(batch_size or 0),
            precision,
            str(threads),
            str(Path(__file__).resolve().parent),
            compression,
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    if res.returncode != 0:
        raise SystemExit(f"{mode} failed: {res.stderr.strip()}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def pace_rounds(
    short: Path,
    long: Path,
    work: Path,
    weights: Path,
    device: str,
    batch_size: int | None,
    precision: str,
    reps: int,
    threads: int = 0,
    compression: str = "zstd",
) -> list[dict]:
    """``reps`` rounds, each: ``predict`` on the long log's scans, then the job on the short and
    the long log, all in fresh processes. A round's ratio is the job's time per extra scan (long
    less short, so start-up cancels) over ``predict``'s per scan, measured minutes apart on the
    same machine; the spread over rounds is what the machine adds."""
    rounds = []
    for _ in range(reps):
        pred = run_child(
            "predict", long, work / "unused.mcap", weights, device, batch_size, precision, threads
        )
        job = (weights, device, batch_size, precision, threads, compression)
        one = run_child("job", short, work / "out1.mcap", *job)
        ten = run_child("job", long, work / "out10.mcap", *job)
        extra = (ten["wall_s"] - one["wall_s"]) / (ten["scans"] - one["scans"])
        rounds.append(
            {
                "predict_per_scan_s": pred["predict_per_scan_s"],
                "job_extra_per_scan_s": extra,
                "job_marginal_per_scan_vs_predict": extra / pred["predict_per_scan_s"],
                "job_per_scan_vs_predict": ten["wall_s"] / ten["scans"] / pred["predict_per_scan_s"],
                "job_short": one,
                "job_long": ten,
            }
        )
    return rounds


def paired_pace(
    log: Path, work: Path, seg, batch_size: int, variants: list[tuple[str, bool | None]], reps: int
) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Per variant (compression, ``LabelOptions.overlap``), ``reps`` ratios: the whole job on
    ``log`` (``run_label`` with the loaded network: the log opened, every record read, labelled
    and written, the file committed) over ``predict`` on the same scans, decoded first. Both run
    in this process, one after the other, so a ratio compares runs seconds apart: the machine's
    slow and fast spells, which move the fresh-process rounds by tens of percent, fall on both
    sides. ``predict`` runs before the first job and after each; a job is set against the mean of
    the two beside it, and the order of the variants is reversed every other repetition.

    Returns those ratios, and per variant each job's wall time over its own ``predict`` time."""
    from pipeline.label import LabelOptions, run_label

    items = read_and_decode(log, seg.preset.intensity_max)[0]
    scans = [it.points for it in items if it.points is not None]

    def predict() -> float:
        t0 = time.perf_counter()
        for i in range(0, len(scans), batch_size):
            seg.predict(scans[i : i + batch_size])
        return time.perf_counter() - t0

    ratios: dict[str, list[float]] = {variant_name(*v): [] for v in variants}
    own: dict[str, list[float]] = {variant_name(*v): [] for v in variants}
    before = predict()
    for rep in range(reps):
        for comp, overlap in variants if rep % 2 == 0 else variants[::-1]:
            name, level = split_compression(comp)
            opts = LabelOptions(
                input=log,
                output=work / "paired.mcap",
                device=str(seg.device),
                batch_size=batch_size,
                precision=seg.precision,
                compression=name,
                compression_level=level,
                overwrite=True,
                quiet=True,
                overlap=overlap,
            )
            t0 = time.perf_counter()
            summary = run_label(opts, segmenter=seg)
            job = time.perf_counter() - t0
            after = predict()
            ratios[variant_name(comp, overlap)].append(job / ((before + after) / 2))
            own[variant_name(comp, overlap)].append(job / summary.timings["predict"])
            before = after
    return ratios, own


def variant_name(compression: str, overlap: bool | None) -> str:
    return compression + {None: "", True: " (I/O threads)", False: " (I/O between batches)"}[overlap]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=int, default=4)
    ap.add_argument("--points", type=int, default=30_000)
    ap.add_argument("--factor", type=int, default=10)
    ap.add_argument("--device", default="auto")
    ap.add_argument(
        "--precision",
        default="auto",
        help="as harpnext label's (auto: bf16 on CPUs with native bf16); the job and the stages share it",
    )
    ap.add_argument("--batch-size", type=int, default=None, help="default: the job's own choice")
    ap.add_argument(
        "--compression",
        nargs="+",
        default=["zstd", "zstd:3", "lz4", "none"],
        help="I/O ratio for each (first: the job's); NAME or NAME:LEVEL (zstd: our default level 1; "
        "zstd:3 is the copy's level)",
    )
    ap.add_argument(
        "--compress-threads",
        type=int,
        default=None,
        help="our writer's compression threads in the I/O rows (default: as the job on this device: "
        "inline on the CPU, the writer's own choice on CUDA; 0: inline)",
    )
    ap.add_argument("--io-reps", type=int, default=3, help="runs of each I/O path; the best counts")
    ap.add_argument(
        "--pace-reps",
        type=int,
        default=3,
        help="rounds of predict / short job / long job in fresh processes (pace with start-up, RSS)",
    )
    ap.add_argument(
        "--paired-reps",
        type=int,
        default=5,
        help="repetitions of predict / job per compression on the long log in this process, "
        "alternated; the median ratio is the pace (0: skip)",
    )
    ap.add_argument(
        "--threads",
        type=int,
        default=0,
        help="torch threads here and in the children (default: torch's own, one per core); fewer "
        "than the cores leaves the job's decode and write threads a core of their own",
    )
    ap.add_argument("--weights", type=Path)
    ap.add_argument("--workdir", type=Path)
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)

    import torch

    from harpnext import Segmenter
    from harpnext.inference.allocator import retain_freed_memory

    if args.threads:
        torch.set_num_threads(args.threads)

    retain_freed_memory()  # as the harpnext command line does (harpnext/inference/allocator.py)
    from harpnext.inference.weights_file import save_weights

    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench-label-"))
    work.mkdir(parents=True, exist_ok=True)
    short, long = work / "short.mcap", work / "long.mcap"
    write_log(short, args.scans, args.points)
    write_log(long, args.scans * args.factor, args.points)
    if args.weights is None:
        args.weights = work / "random.safetensors"
        fresh = Segmenter("nuscenes", device="cpu")
        save_weights(fresh.model, args.weights, fresh.preset)
    seg = Segmenter.from_weights(args.weights, device=args.device, precision=args.precision)
    from harpnext.inference.batch_size import auto_batch_size

    batch_size = args.batch_size or auto_batch_size(seg.device, seg.preset, seg.precision)
    seg.predict([np.zeros((100, 4), np.float32) + 5])  # warm-up (allocator, kernels)
    stages = stage_times(short, work / "stages.mcap", seg, batch_size, args.compression[0])
    from pipeline.label import io_on_threads

    # the writer as the job sets it up on this device: compressing on its pool's threads when the
    # job's I/O runs on threads (CUDA), else inline, between batches (the CPU)
    threaded = io_on_threads(seg)
    pool = args.compress_threads if args.compress_threads is not None else (None if threaded else 0)
    io_by = {
        comp: io_figures(short, work, seg.preset.intensity_max, comp, args.io_reps, pool)
        for comp in args.compression
    }
    rounds = pace_rounds(
        short,
        long,
        work,
        args.weights,
        args.device,
        args.batch_size,
        seg.precision,
        args.pace_reps,
        args.threads,
        args.compression[0],
    )
    # each compression in the job's own mode, and the first one in the other mode too
    variants = [(c, None) for c in args.compression] + [(args.compression[0], not threaded)]
    paired, own = (
        paired_pace(long, work, seg, batch_size, variants, args.paired_reps) if args.paired_reps else ({}, {})
    )
    one = max((r["job_short"] for r in rounds), key=lambda j: j["peak_rss_mib"])
    ten = max((r["job_long"] for r in rounds), key=lambda j: j["peak_rss_mib"])
    marginal = sorted(r["job_marginal_per_scan_vs_predict"] for r in rounds)
    with_start = sorted(r["job_per_scan_vs_predict"] for r in rounds)
    fig = {
        "device": str(seg.device),
        "scans": args.scans,
        "points": args.points,
        "batch_size": batch_size,
        "precision": seg.precision,
        "log_mib": short.stat().st_size / 2**20,
        "stages_s": stages,
        "io_ratio_to_mcap_copy": io_by[args.compression[0]]["ratio"],
        "io_by_compression": io_by,
        "io_compress_threads": pool,
        "job_1x": one,
        f"job_{args.factor}x": ten,
        "rss_ratio": ten["peak_rss_mib"] / one["peak_rss_mib"],
        "pace_rounds": rounds,
        # medians over the rounds; each round's predict and jobs ran minutes apart in fresh processes
        "job_per_scan_vs_predict": float(np.median(with_start)),
        # the long log's extra scans over the short one's: start-up (torch, weights, first kernels) cancels
        "job_marginal_per_scan_vs_predict": float(np.median(marginal)),
        "job_marginal_range": [marginal[0], marginal[-1]],
        # in this process, job and predict alternated seconds apart: the pace figure
        "paired_job_vs_predict": {c: float(np.median(v)) for c, v in paired.items()},
        "paired_rounds": paired,
        # each job over its own seconds in predict: the job's I/O and bookkeeping, drift cancelled
        "paired_job_vs_own_predict": {c: float(np.median(v)) for c, v in own.items()},
        "paired_own_rounds": own,
    }
    total = sum(stages.values())
    print(
        f"harpnext label benchmark: {args.scans} scans x {args.points:,} points "
        f"({fig['log_mib']:.1f} MiB MCAP), device {seg.device}, {seg.precision}, batch {batch_size}, "
        f"torch threads {torch.get_num_threads()}"
    )
    print(f"{'stage':<28}{'seconds':>10}{'share':>8}{'ms/scan':>10}")
    for name, label in (
        ("read_decode", "read + decode"),
        ("preprocess", "device pre-processing"),
        ("network", "network"),
        ("encode_write", "encode + write"),
    ):
        v = stages[name]
        print(f"{label:<28}{v:>10.3f}{v / total:>8.1%}{1000 * v / args.scans:>10.1f}")
    from pipeline.sinks.mcap_writer import default_threads

    how = "inline" if pool == 0 else f"on {default_threads() if pool is None else pool} pool thread(s)"
    print(
        f"I/O path against a plain mcap copy of the same log (mcap's levels: zstd 3, lz4 0), best of "
        f"{args.io_reps} runs each; our writer compresses {how}:"
    )
    print(
        f"{'compression':<12}{'read+decode':>12}{'encode+write':>13}{'our I/O s':>10}{'copy s':>8}"
        f"{'ratio':>8}{'bytes':>7}{'per byte':>9}"
    )
    for comp, v in io_by.items():
        print(
            f"{comp:<12}{v['read_decode_s']:>12.3f}{v['encode_write_s']:>13.3f}{v['io_s']:>10.3f}"
            f"{v['mcap_copy_s']:>8.3f}{v['ratio']:>7.2f}x{v['bytes_ratio']:>6.2f}x{v['ratio_per_byte']:>8.2f}x"
        )
    print(
        f"read+decode+encode+write = {fig['io_ratio_to_mcap_copy']:.2f} x the plain mcap copy "
        f"({args.compression[0]}, the job's); 'bytes': what we write over what the copy writes"
    )
    print(
        f"{'job (largest RSS of the rounds)':<32}{'scans':>7}{'wall s':>9}{'scans/s':>9}{'peak RSS MiB':>14}"
    )
    for name, j in (("1x", one), (f"{args.factor}x", ten)):
        print(
            f"{name:<32}{j['scans']:>7}{j['wall_s']:>9.2f}{j['scans_per_s']:>9.2f}{j['peak_rss_mib']:>14.1f}"
        )
    print(f"peak RSS {args.factor}x / 1x = {fig['rss_ratio']:.3f}")
    print("pace, each round in fresh processes: predict on the long log's scans, then both jobs")
    print(f"{'round':<7}{'predict ms/scan':>16}{'job ms/extra scan':>19}{'ratio':>8}{'with start-up':>15}")
    for i, r in enumerate(rounds, 1):
        print(
            f"{i:<7}{1000 * r['predict_per_scan_s']:>16.1f}{1000 * r['job_extra_per_scan_s']:>19.1f}"
            f"{r['job_marginal_per_scan_vs_predict']:>7.2f}x{r['job_per_scan_vs_predict']:>14.2f}x"
        )
    print(
        f"job per scan ({args.factor}x log, start-up included) = {fig['job_per_scan_vs_predict']:.2f} x "
        "Segmenter.predict per scan (median of the rounds)"
    )
    print(
        f"job per extra scan ({args.factor}x log over 1x: start-up cancels) = "
        f"{fig['job_marginal_per_scan_vs_predict']:.2f} x Segmenter.predict per scan, median of "
        f"{len(rounds)} rounds (range {marginal[0]:.2f}-{marginal[-1]:.2f}; 1.00: the network's pace)"
    )
    if paired:
        print(
            f"pace in this process: the whole job on the {args.factor}x log (network loaded; opened to "
            f"committed) over Segmenter.predict on its scans, alternated, {args.paired_reps} repetitions"
        )
        print(
            f"{'compression':<28}{'median':>8}{'range':>13}  {'own predict':>11}  {'its predict':>11}"
            "  repetitions"
        )
        for comp, v in paired.items():
            mine = np.median(own[comp])
            print(
                f"{comp:<28}{np.median(v):>7.3f}x{min(v):>6.3f}-{max(v):.3f}  {mine:>10.3f}x"
                f"  {np.median(np.asarray(v) / np.asarray(own[comp])):>10.3f}x  "
                + " ".join(f"{x:.3f}" for x in v)
            )
        print(
            "'own predict': the job's wall time over its own seconds in predict (drift cancels); "
            "'its predict': its predict over predict alone"
        )
        first = args.compression[0]
        print(
            f"job per scan ({first}, the job's default) = {fig['paired_job_vs_predict'][first]:.3f} x "
            "Segmenter.predict per scan (median; 1.00: the network's pace)"
        )
    if args.json:
        args.json.write_text(json.dumps(fig, indent=2))
    return fig


if __name__ == "__main__":
    main()
