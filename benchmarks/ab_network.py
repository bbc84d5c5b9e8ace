"""Side-by-side A/B of the inference network: an older checkout's model code against this one.

    git worktree add /tmp/harpnext-base <commit>
    PYTHONPATH=. python benchmarks/ab_network.py --base /tmp/harpnext-base [--preset nuscenes]
                                                 [--precision fp32|bf16] [--reps 5]

Both networks get the same weights (the official checkpoint of the reference case) and the same
scan, and run interleaved in one process (ABAB..., then BABA...), so a loaded machine slows both
alike. Prints the median process CPU time and wall time of each and their ratio per repetition,
and each network's logits against the official ones. The base runs bf16 under autocast when its
``fold_batchnorm`` takes no dtype (the code before the bf16 change); this checkout runs its bf16
folded copy.

``--train`` times a fine-tuning step instead: the unfolded networks in training mode, forward and
backward of a batch of two copies of the scan (what ``--finetune`` steps over), fp32; prints how far
this checkout's gradients are from the base's.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import inspect
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch


def load_base(checkout: Path):
    """The base checkout's ``harpnext/model`` as a separate package ``basemodel``."""
    root = Path(tempfile.mkdtemp(prefix="ab-base-"))
    shutil.copytree(checkout / "harpnext" / "model", root / "basemodel")
    for f in (root / "basemodel").glob("*.py"):
        f.write_text(re.sub(r"harpnext\.model\.", "basemodel.", f.read_text()))
    sys.path.insert(0, str(root))
    import basemodel.bn_folding as folding
    import basemodel.network as network
    import basemodel.preprocess as pre

    return network, folding, pre


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", type=Path, required=True, help="an older checkout of this repository")
    ap.add_argument("--preset", default="nuscenes")
    ap.add_argument("--precision", choices=["fp32", "bf16"], default="fp32")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument(
        "--reference", type=Path, default=Path(__file__).resolve().parents[1] / "../shared/reference"
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--train", action="store_true", help="time a training step (forward + backward)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from harpnext.inference.allocator import retain_freed_memory

    retain_freed_memory()  # as the harpnext command line does (harpnext/inference/allocator.py)

    from harpnext.inference.official_import import convert_official_state, read_official_checkpoint
    from harpnext.model.bn_folding import fold_batchnorm
    from harpnext.model.network import HARPNeXt
    from harpnext.model.preprocess import preprocess

    b_net, b_fold, b_pre = load_base(args.base)
    folder = args.reference / args.preset
    data = np.load(folder / "case.npz")
    new = HARPNeXt(args.preset).eval()
    state = convert_official_state(
        read_official_checkpoint(folder / "official_state_dict.pt"), new.state_dict()
    )
    new.load_state_dict(state)
    old = b_net.HARPNeXt(args.preset).eval()
    old.load_state_dict(state)
    if args.train:
        pts = torch.from_numpy(data["points"])
        batches = (
            b_pre.preprocess(torch.cat([pts, pts]), [len(pts)] * 2, old.preset),
            preprocess(torch.cat([pts, pts]), [len(pts)] * 2, new.preset),
        )
        target = torch.from_numpy(data["logits"]).argmax(1).repeat(2)
        time_train((old, new), batches, target, args.reps, args.preset)
        return
    bf16 = args.precision == "bf16"
    f_new = fold_batchnorm(new, torch.bfloat16) if bf16 else fold_batchnorm(new)
    base_takes_dtype = "dtype" in inspect.signature(b_fold.fold_batchnorm).parameters
    f_old = (
        b_fold.fold_batchnorm(old, torch.bfloat16)
        if bf16 and base_takes_dtype
        else b_fold.fold_batchnorm(old)
    )
    old_autocast = bf16 and not base_takes_dtype
    pts = torch.from_numpy(data["points"])
    batch_new = preprocess(pts, [len(pts)], new.preset)
    batch_old = b_pre.preprocess(pts, [len(pts)], old.preset)

    def run(which: int) -> torch.Tensor:
        if which == 0:
            ctx = torch.autocast("cpu", dtype=torch.bfloat16) if old_autocast else contextlib.nullcontext()
            with ctx:
                return f_old(batch_old, with_aux=False)["logits"].float()
        return f_new(batch_new, with_aux=False)["logits"].float()

    ref = data["logits"]
    cpu: list[list[float]] = [[], []]
    wall: list[list[float]] = [[], []]
    with torch.inference_mode():
        for which, name in ((0, "base"), (1, "this checkout")):
            out = run(which).numpy()
            rel = np.abs(out - ref).max() / np.abs(ref).max()
            agree = (out.argmax(1) == ref.argmax(1)).mean()
            print(f"{name}: max |logits - official| / max |official| = {rel:.2e}, labels agree {agree:.4f}")
        for r in range(args.reps):
            for which in (0, 1) if r % 2 == 0 else (1, 0):
                c0, t0 = time.process_time(), time.perf_counter()
                run(which)
                cpu[which].append(time.process_time() - c0)
                wall[which].append(time.perf_counter() - t0)
    report(cpu, wall, f"{args.preset} {args.precision}")


def train_step(net: torch.nn.Module, batch: Any, target: torch.Tensor) -> list[torch.Tensor]:
    """One forward and backward in training mode; the parameters' gradients."""
    net.train()
    net.zero_grad(set_to_none=True)
    out = net(batch, with_aux=True)
    loss = torch.nn.functional.cross_entropy(out["logits"], target)
    loss = loss + sum(a.float().square().mean() for a in out["aux"])
    loss.backward()
    return [p.grad for p in net.parameters() if p.grad is not None]


def time_train(
    nets: tuple[torch.nn.Module, torch.nn.Module],
    batches: tuple[Any, Any],
    target: torch.Tensor,
    reps: int,
    preset: str,
) -> None:
    """Interleaved training steps of the base (0) and this checkout (1); gradients compared first."""
    states = [copy.deepcopy(n.state_dict()) for n in nets]  # BatchNorm statistics move each step
    grads = [train_step(n, b, target) for n, b in zip(nets, batches, strict=True)]
    for n, st in zip(nets, states, strict=True):
        n.load_state_dict(st)
    diff = sum(float((a - b).square().sum()) for a, b in zip(grads[1], grads[0], strict=True))
    norm = sum(float(b.square().sum()) for b in grads[0])
    print(f"gradients: |this - base| / |base| over all parameters = {(diff / norm) ** 0.5:.2e}")
    cpu: list[list[float]] = [[], []]
    wall: list[list[float]] = [[], []]
    for r in range(reps):
        for which in (0, 1) if r % 2 == 0 else (1, 0):
            c0, t0 = time.process_time(), time.perf_counter()
            train_step(nets[which], batches[which], target)
            cpu[which].append(time.process_time() - c0)
            wall[which].append(time.perf_counter() - t0)
    report(cpu, wall, f"{preset} training step")


def report(cpu: list[list[float]], wall: list[list[float]], what: str) -> None:
    """Median CPU and wall time of each side and their per-repetition ratios."""
    for label, t in (("CPU time", cpu), ("wall", wall)):
        a, b = np.median(t[0]), np.median(t[1])
        reps = [round(x / y, 2) for x, y in zip(t[0], t[1], strict=True)]
        print(
            f"{what} {label}: base {a * 1e3:.0f} ms, this {b * 1e3:.0f} ms, "
            f"base/this {a / b:.2f} (per repetition {reps})"
        )


if __name__ == "__main__":
    main()
