"""Train the default wheel detector on synth renders and export it to ONNX (YOLOv5 layout).

    python -m training.train_wheels --out pipeline/models/wheels.onnx

Renders ``--samples`` crops (:func:`training.wheels_data.generate`), trains :class:`WheelNet` on them with
YOLOv5's loss (AdamW, warm-up then cosine learning rate, an EMA of the weights, random horizontal flips),
on one CPU thread, then exports the EMA weights: input ``images [1, 3, H, W]`` (dynamic; the metadata's
``imgsz`` [384, 640] is the size the detector uses), output ``output0 [1, N, 6]`` (cx, cy, w, h in input
px, objectness, wheel score), metadata ``names`` = {0: 'wheel'} as Ultralytics writes it.

The schedule runs on the clock (``--minutes`` of training after the data are rendered) unless ``--iters``
fixes the number of iterations (then the run is deterministic for ``--seed``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from training.wheels_data import INPUT_HW, generate
from training.wheels_model import ExportWrapper, WheelNet, YoloLoss, count_params

OPSET = 17


class EMA:
    """Exponential moving average of a model's weights (YOLOv5's ``ModelEMA``, with a faster ramp)."""

    def __init__(self, net: WheelNet, decay: float = 0.998, tau: float = 300.0):
        self.ema = WheelNet(net.nc, net.width).eval()
        self.ema.load_state_dict(net.state_dict())
        for p in self.ema.parameters():
            p.requires_grad_(False)
        self.decay, self.tau, self.updates = decay, tau, 0

    @torch.no_grad()
    def update(self, net: WheelNet) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.tau))
        src = net.state_dict()
        for k, v in self.ema.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(src[k].detach(), alpha=1 - d)
            else:
                v.copy_(src[k])


def render_dataset(n: int, size: int, seed: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """``n`` crops (n, size, size, 3) RGB uint8 and their boxes (m, 4) xyxy px."""
    images = np.empty((n, size, size, 3), np.uint8)
    boxes: list[np.ndarray] = []
    t0 = time.time()
    for i, (img, b) in enumerate(generate(n, seed, size=size, frames_per_scene=64)):
        images[i] = img[..., ::-1]
        boxes.append(b.astype(np.float32))
        if (i + 1) % 1000 == 0:
            print(f"  rendered {i + 1}/{n} ({time.time() - t0:.0f} s)", file=sys.stderr, flush=True)
    return images, boxes


def batch(
    images: np.ndarray, boxes: list[np.ndarray], idx: np.ndarray, rng: np.random.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """A training batch: images (B, 3, S, S) float 0–1 and targets (n, 5) (image, cx, cy, w, h) px."""
    size = images.shape[1]
    x = images[idx].copy()
    rows = []
    for j, i in enumerate(idx):
        b = boxes[i].copy()
        if rng.random() < 0.5:
            x[j] = x[j, :, ::-1]
            b[:, [0, 2]] = size - b[:, [2, 0]]
        if len(b):
            c = np.c_[np.full(len(b), j), (b[:, :2] + b[:, 2:]) / 2, b[:, 2:] - b[:, :2]]
            rows.append(c)
    t = np.concatenate(rows).astype(np.float32) if rows else np.zeros((0, 5), np.float32)
    xt = torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2))).float().div_(255.0)
    return xt, torch.from_numpy(t)


def export_onnx(net: WheelNet, path: Path, input_hw: tuple[int, int] = INPUT_HW) -> None:
    """Write ``net`` (eval mode) as a YOLOv5-layout ONNX model with Ultralytics-style metadata."""
    import onnx

    path.parent.mkdir(parents=True, exist_ok=True)
    wrapper = ExportWrapper(net.eval()).eval()
    dummy = torch.zeros(1, 3, *input_hw)
    torch.onnx.export(
        wrapper,
        (dummy,),
        str(path),
        dynamo=False,
        opset_version=OPSET,
        input_names=["images"],
        output_names=["output0"],
        dynamic_axes={"images": {2: "height", 3: "width"}, "output0": {1: "anchors"}},
        do_constant_folding=True,
    )
    model = onnx.load(str(path))
    meta = {
        "description": "VBI Vision default wheel detector (trained on pipeline.synth renders)",
        "author": "VBI Vision",
        "task": "detect",
        "stride": "32",  # the deepest level: H and W must be multiples of 32
        "imgsz": repr(list(input_hw)),
        "names": repr({0: "wheel"}),
        "layout": "yolov5",
    }
    del model.metadata_props[:]
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    model.producer_name = "vbi-vision training.train_wheels"
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("pipeline/models/wheels.onnx"), help="ONNX to write")
    ap.add_argument("--samples", type=int, default=7000, help="rendered training crops")
    ap.add_argument("--size", type=int, default=192, help="crop side, px (network input px)")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--minutes", type=float, default=20.0, help="training time (after rendering), min")
    ap.add_argument("--iters", type=int, default=0, help="fixed iteration count instead of --minutes")
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--width", type=int, default=48, help="channels at stride 8")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--checkpoint", type=Path, default=None, help="also save the weights (.pt) here")
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    t_start = time.time()
    print(f"rendering {args.samples} crops of {args.size} px …", file=sys.stderr, flush=True)
    images, boxes = render_dataset(args.samples, args.size, args.seed)
    n_obj = sum(len(b) for b in boxes)
    print(f"  {n_obj} wheels in {time.time() - t_start:.0f} s", file=sys.stderr, flush=True)

    net = WheelNet(width=args.width)
    print(f"WheelNet width {args.width}: {count_params(net)} parameters", file=sys.stderr)
    loss_fn = YoloLoss(net)
    decay, no_decay = [], []
    for name, p in net.named_parameters():
        (no_decay if p.ndim <= 1 or name.endswith(".bias") else decay).append(p)
    opt = torch.optim.AdamW(
        [{"params": decay, "weight_decay": 5e-4}, {"params": no_decay, "weight_decay": 0.0}],
        lr=args.lr,
        betas=(0.937, 0.999),
    )
    ema = EMA(net)
    warmup = 150
    t_train = time.time()
    budget_s = args.minutes * 60.0
    it, running = 0, None
    order = rng.permutation(len(images))
    pos = 0
    while True:
        progress = it / args.iters if args.iters else (time.time() - t_train) / budget_s
        if progress >= 1.0:
            break
        lr = args.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))
        if it < warmup:
            lr *= (it + 1) / warmup
        for g in opt.param_groups:
            g["lr"] = lr
        if pos + args.batch > len(order):
            order, pos = rng.permutation(len(images)), 0
        idx = order[pos : pos + args.batch]
        pos += args.batch
        x, t = batch(images, boxes, idx, rng)
        net.train()
        loss, parts = loss_fn(net(x), t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
        ema.update(net)
        running = parts.numpy() if running is None else 0.98 * running + 0.02 * parts.numpy()
        it += 1
        if it % 100 == 0:
            el = time.time() - t_train
            print(
                f"  it {it} ({el:.0f} s, lr {lr:.2e}) box {running[0]:.4f} obj {running[1]:.4f} "
                f"cls {running[2]:.4f}",
                file=sys.stderr,
                flush=True,
            )
    print(f"trained {it} iterations in {time.time() - t_train:.0f} s", file=sys.stderr)
    if args.checkpoint:
        args.checkpoint.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"width": args.width, "state_dict": ema.ema.state_dict()}, args.checkpoint)
    export_onnx(ema.ema, args.out)
    size_mb = args.out.stat().st_size / 1e6
    print(f"wrote {args.out} ({size_mb:.1f} MB); total {time.time() - t_start:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
