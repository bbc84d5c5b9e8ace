"""Seeded fuzzing of every container we read: damaged input exits 0 or 1, never 3.

Each base log (MCAP chunked and unchunked, ROS 1 bag, ROS 2 bag with sqlite3 and with mcap storage)
is mutated by bit flips, truncations, overwritten length fields, huge declared sizes and swapped
records, then labelled (with and without ``--salvage``) and described (``info``) in-process through
``pipeline.cli.main``. Every run must exit 0 or 1 with at most a one-line error and no traceback,
finish within a per-run time limit, leave nothing at the output path when it fails, leave the
input untouched, and the whole test must stay within a bounded peak memory.

The network is a tiny HARP-NeXt (a real one, ~86k parameters on an 8x64 range image) so that the
test is about the readers, not about the network's cost. ``FUZZ_RUNS`` (mutations per container)
scales the test up for a longer local run, ``FUZZ_SEED`` picks other mutations and ``FUZZ_KEEP=DIR``
keeps each failing input there. Adding a container (e.g. packet logs) means adding one
entry to ``BASES``.
"""

from __future__ import annotations

import dataclasses
import os
import random
import resource
import signal
import struct
import time
from pathlib import Path

import pytest

from pipeline.cli import main
from pipeline.sources.ros1_stream import _records as ros1_records
from tests.helpers.logs import make_cloud, write_ros1_bag, write_ros2_bag, write_ros2_mcap

RUNS = int(os.environ.get("FUZZ_RUNS", "60"))  # per container: 5 x 60 = 300 mutations
SEED = int(os.environ.get("FUZZ_SEED", "20261216"))
RUN_LIMIT_S = 20  # one run (label or info) may take at most this long
PEAK_GROWTH_MB = 600  # the whole fuzz may not grow the peak RSS by more than this


class Hang(BaseException):
    """A run passed its time limit (BaseException: the CLI must not swallow it)."""


def _clouds(n: int = 3) -> dict:
    return {"/points": [make_cloud("plain", 40, seed=i) for i in range(n)]}


def _unchunked(src: Path, dst: Path) -> None:
    """Rewrite an MCAP without chunks (records straight in the data section)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        w = Writer(g, use_chunking=False)
        header = reader.get_header()
        w.start(profile=header.profile, library=header.library)
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic,
                    channel.message_encoding,
                    schemas.get(channel.schema_id, 0),
                    channel.metadata,
                )
            w.add_message(
                channels[channel.id], message.log_time, message.data, message.publish_time, message.sequence
            )
        w.finish()


def _mcap_spans(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of the top-level MCAP records after the header, up to the footer."""
    pos, spans = 8, []
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        end = pos + 9 + length
        if end > len(data):
            break
        if op != 0x01:
            spans.append((pos, end))
        if op == 0x02:
            break
        pos = end
    return spans


def _ros1_spans(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of the top-level ROS 1 bag records after the bag header."""
    starts = []
    try:
        for _, _, _, off in ros1_records(memoryview(data)[13:]):
            starts.append(13 + off)
    except (EOFError, ValueError, KeyError):
        pass
    return list(zip(starts, [*starts[1:], len(data)], strict=True))[1:]


def _sqlite_spans(data: bytes) -> list[tuple[int, int]]:
    page = struct.unpack_from(">H", data, 16)[0] if len(data) > 100 else 0
    page = 65536 if page == 1 else page
    if not page:
        return []
    return [(p, p + page) for p in range(page, len(data) - page + 1, page)]  # page 1 holds the schema


SPANS = {"mcap": _mcap_spans, "ros1": _ros1_spans, "sqlite": _sqlite_spans}


def _mutate(data: bytes, rng: random.Random, spans: list[tuple[int, int]]) -> tuple[bytes, str]:
    """One seeded mutation of a file's bytes, with a word saying which."""
    kind = rng.choice(["flip", "flip", "truncate", "length", "huge", "swap", "zero"])
    out = bytearray(data)
    n = len(out)
    if kind == "flip":
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(n)
            out[i] ^= 1 << rng.randrange(8)
    elif kind == "truncate":
        del out[rng.randrange(n) :]
    elif kind in ("length", "huge") and spans:
        start, end = rng.choice(spans)
        # the length field of a record: MCAP u64 at start+1, ROS 1 u32 at start (header length) or a
        # u32 further in; elsewhere any aligned word of the record
        at = rng.choice([start, start + 1, start + 4, min(start + rng.randrange(max(end - start, 1)), n - 8)])
        at = max(0, min(at, n - 8))
        if kind == "huge":
            value = rng.choice([2**32 - 1, 2**31, 2**63, 2**64 - 1, 2**40])
            struct.pack_into("<Q" if value >= 2**32 else "<I", out, at, value)
        else:
            old = struct.unpack_from("<I", out, at)[0]
            struct.pack_into("<I", out, at, max(0, old + rng.choice([-1000, -17, -1, 1, 9, 4096])) % 2**32)
    elif kind == "swap" and len(spans) >= 2:
        (a0, a1), (b0, b1) = sorted(rng.sample(spans, 2))
        if a1 <= b0:
            out = out[:a0] + out[b0:b1] + out[a1:b0] + out[a0:a1] + out[b1:]
    elif kind == "zero":
        i, k = rng.randrange(n), rng.randint(1, 4096)
        out[i : i + k] = bytes(len(out[i : i + k]))
    return bytes(out), kind


def _ros2(storage):
    def build(folder: Path) -> Path:
        write_ros2_bag(folder / "bag", _clouds(), storage=storage, chatter=2)
        return folder / "bag"

    return build


def _mcap(chunked: bool):
    def build(folder: Path) -> Path:
        path = folder / "log.mcap"
        write_ros2_mcap(path, _clouds(), chatter=2, chunk_size=700)
        if not chunked:
            flat = folder / "flat.mcap"
            _unchunked(path, flat)
            path.unlink()
            flat.rename(path)
        return path

    return build


def _ros1(folder: Path) -> Path:
    path = folder / "log.bag"
    write_ros1_bag(path, _clouds(), chatter=2, chunk_threshold=700, compression="bz2")
    return path


BASES = {
    "mcap-chunked": (_mcap(True), "mcap"),
    "mcap-unchunked": (_mcap(False), "mcap"),
    "ros1-bag": (_ros1, "ros1"),
    "ros2-bag-sqlite3": (_ros2("sqlite3"), "sqlite"),
    "ros2-bag-mcap": (_ros2("mcap"), "mcap"),
}


@pytest.fixture(scope="module")
def tiny_segmenter():
    """A real, tiny HARP-NeXt: the readers are under test here, not the network's speed."""
    import torch

    from harpnext import Segmenter
    from harpnext.presets import NUSCENES

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    tiny = dataclasses.replace(
        NUSCENES,
        height=8,
        width=64,
        channels=16,
        encoder_channels=(8, 16, 16, 16),
        pixel_channels=4,
        stem_channels=(8, 16, 16),
        head_channels=(16, 16, 16, 8),
        se_reduction=4,
    )
    yield Segmenter(preset=tiny, device="cpu")
    torch.set_num_threads(threads)


def _on_alarm(signum, frame):
    raise Hang()


def _run(argv: list[str], capsys) -> tuple[int, str]:
    old = signal.signal(signal.SIGALRM, _on_alarm)
    signal.setitimer(signal.ITIMER_REAL, RUN_LIMIT_S)
    try:
        code = main(argv)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    captured = capsys.readouterr()
    return code, captured.err


def _snapshot(path: Path) -> dict[str, bytes]:
    if path.is_dir():
        return {p.name: p.read_bytes() for p in sorted(path.iterdir())}
    return {path.name: path.read_bytes()}


def test_fuzz_every_container(tmp_path, tiny_segmenter, monkeypatch, capsys):
    from harpnext import Segmenter

    monkeypatch.setattr(Segmenter, "from_weights", classmethod(lambda cls, *a, **k: tiny_segmenter))
    rng = random.Random(SEED)
    peak0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    failures, outcomes = [], {}
    for name, (build, family) in BASES.items():
        base_dir = tmp_path / name / "base"
        base_dir.mkdir(parents=True)
        base = build(base_dir)
        pristine_files = _snapshot(base)
        target = base if base.is_file() else next(p for p in base.iterdir() if p.suffix in (".db3", ".mcap"))
        pristine = target.read_bytes()
        spans = SPANS[family](pristine)
        for i in range(RUNS):
            if base.is_dir() and rng.random() < 0.1:  # now and then the bag's metadata.yaml instead
                meta = base / "metadata.yaml"
                mutated, kind = _mutate(meta.read_bytes(), rng, [])
                meta.write_bytes(mutated)
                kind = f"metadata.yaml {kind}"
            else:
                mutated, kind = _mutate(pristine, rng, spans)
                target.write_bytes(mutated)
            before = _snapshot(base)
            out_dir = tmp_path / name / f"out{i}"
            out_dir.mkdir()
            out = out_dir / ("out.parquet" if i % 5 == 4 else "out.mcap")
            salvage = ["--salvage"] if i % 2 else []
            runs = [["label", str(base), "-o", str(out), "--device", "cpu", "-q", *salvage]]
            if i % 3 == 0:
                runs.append(["info", str(base), *salvage])
            for args in runs:
                try:
                    code, err = _run(args, capsys)
                except Hang:
                    failures.append(f"{name} #{i} ({kind}): {args[0]} ran past {RUN_LIMIT_S} s")
                    continue
                outcomes[code] = outcomes.get(code, 0) + 1
                lines = [line for line in err.splitlines() if line.startswith(("error", "internal error"))]
                if code not in (0, 1) or "Traceback" in err or len(lines) > 1:
                    failures.append(f"{name} #{i} ({kind}): {args[0]} exit {code}: {err.strip()[:300]}")
                    if os.environ.get("FUZZ_KEEP"):  # keep the failing input to rerun it by hand
                        import shutil

                        keep = Path(os.environ["FUZZ_KEEP"]) / f"{name}-{i}"
                        shutil.rmtree(keep, ignore_errors=True)
                        (shutil.copytree if base.is_dir() else shutil.copy)(base, keep)
                if args[0] == "label" and code != 0 and any(out_dir.iterdir()):
                    failures.append(f"{name} #{i} ({kind}): left {sorted(p.name for p in out_dir.iterdir())}")
            if _snapshot(base) != before:
                failures.append(f"{name} #{i} ({kind}): the input was modified")
            for p in list(out_dir.iterdir()):
                p.unlink()
            out_dir.rmdir()
            for fname, content in pristine_files.items():  # back to the intact log
                (base if base.is_dir() else base.parent).joinpath(fname).write_bytes(content)
    elapsed = time.perf_counter() - t0
    growth = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - peak0
    assert not failures, f"{len(failures)} bad runs:\n" + "\n".join(failures[:30])
    assert outcomes.get(0, 0) > 0 and outcomes.get(1, 0) > 0, outcomes  # both outcomes were exercised
    assert growth < PEAK_GROWTH_MB, f"peak RSS grew by {growth:.0f} MB"
    print(f"fuzz: {sum(outcomes.values())} runs over {len(BASES)} containers in {elapsed:.1f} s: {outcomes}")
