"""A small YOLO-style wheel detector in PyTorch: the network, its YOLOv5 loss and the ONNX export wrapper.

Backbone of strided 3×3 convolutions and C3 blocks (CSP bottlenecks, as in YOLOv5), a two-level FPN/PAN
neck, and anchor-based heads at strides 8 and 16 (two anchors each): wheels are 8–80 px in the network
input. Raw head output per level: ``(B, A, H, W, 5 + nc)`` logits; decoding (YOLOv5): centre
``(2σ(t) − 0.5 + cell) · stride``, size ``(2σ(t))² · anchor``, objectness and class scores ``σ(t)``, all
in letterboxed input px.
"""

from __future__ import annotations

import math

import torch
from torch import nn

STRIDES = (8, 16)
ANCHORS_PX = ((12.0, 13.0), (20.0, 22.0)), ((32.0, 35.0), (54.0, 58.0))
"""Anchor (w, h) in input px, per level (stride 8, stride 16)."""


class Conv(nn.Module):
    """Conv2d (no bias) + BatchNorm + SiLU."""

    def __init__(self, c_in: int, c_out: int, k: int = 1, s: int = 1):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, k, s, k // 2, bias=False)
        self.bn = nn.BatchNorm2d(c_out, eps=1e-3, momentum=0.03)
        self.act = nn.SiLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class Bottleneck(nn.Module):
    def __init__(self, c: int, shortcut: bool = True):
        super().__init__()
        self.cv1 = Conv(c, c, 1)
        self.cv2 = Conv(c, c, 3)
        self.add = shortcut

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C3(nn.Module):
    """YOLOv5's CSP block: two 1×1 branches, n bottlenecks on one, concatenated and fused by a 1×1."""

    def __init__(self, c_in: int, c_out: int, n: int = 1, shortcut: bool = True):
        super().__init__()
        c_ = c_out // 2
        self.cv1 = Conv(c_in, c_, 1)
        self.cv2 = Conv(c_in, c_, 1)
        self.cv3 = Conv(2 * c_, c_out, 1)
        self.m = nn.Sequential(*(Bottleneck(c_, shortcut) for _ in range(n)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.cv3(torch.cat([self.m(self.cv1(x)), self.cv2(x)], 1))


class SPPF(nn.Module):
    """Spatial pyramid pooling (fast): three chained 5×5 max-pools, concatenated."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        c_ = c_in // 2
        self.cv1 = Conv(c_in, c_, 1)
        self.cv2 = Conv(4 * c_, c_out, 1)
        self.m = nn.MaxPool2d(5, 1, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.cv1(x)
        y1 = self.m(x)
        y2 = self.m(y1)
        return self.cv2(torch.cat([x, y1, y2, self.m(y2)], 1))


class WheelNet(nn.Module):
    """The detector. ``width``: channels at stride 8 (stride 16 has 2×, stride 32 has 3×)."""

    def __init__(self, nc: int = 1, width: int = 48):
        super().__init__()
        self.nc, self.na, self.width = nc, len(ANCHORS_PX[0]), width
        w8, w16, w32 = width, 2 * width, 3 * width
        self.stem = nn.Sequential(Conv(3, 16, 3, 2), Conv(16, 24, 3, 2), C3(24, 24, 1))  # /4
        self.down8 = nn.Sequential(Conv(24, w8, 3, 2), C3(w8, w8, 2))  # /8
        self.down16 = nn.Sequential(Conv(w8, w16, 3, 2), C3(w16, w16, 2))  # /16
        self.down32 = nn.Sequential(Conv(w16, w32, 3, 2), C3(w32, w32, 1), SPPF(w32, w32))  # /32
        self.lat32 = Conv(w32, w16, 1)
        self.up = nn.Upsample(scale_factor=2.0, mode="nearest")
        self.td16 = C3(2 * w16, w16, 1, shortcut=False)
        self.lat16 = Conv(w16, w8, 1)
        self.td8 = C3(2 * w8, w8, 1, shortcut=False)  # P3 out
        self.bu8 = Conv(w8, w8, 3, 2)
        self.bu16 = C3(2 * w8, w16, 1, shortcut=False)  # P4 out
        no = self.na * (5 + nc)
        self.heads = nn.ModuleList([nn.Conv2d(w8, no, 1), nn.Conv2d(w16, no, 1)])
        self.register_buffer("anchors", torch.tensor(ANCHORS_PX, dtype=torch.float32))  # (levels, A, 2)
        self._init_biases()

    def _init_biases(self) -> None:
        """YOLOv5's prior: ~8 objects per 640² image, class prior 0.6."""
        for head, s in zip(self.heads, STRIDES, strict=True):
            b = head.bias.view(self.na, -1)
            with torch.no_grad():
                b[:, 4] = math.log(8 / (640 / s) ** 2)
                b[:, 5:] = math.log(0.6 / max(self.nc - 0.99, 0.01))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Raw logits per level, each ``(B, A, H/stride, W/stride, 5 + nc)``."""
        x4 = self.stem(x)
        p8 = self.down8(x4)
        p16 = self.down16(p8)
        p32 = self.lat32(self.down32(p16))
        t16 = self.td16(torch.cat([self.up(p32), p16], 1))
        l16 = self.lat16(t16)
        o8 = self.td8(torch.cat([self.up(l16), p8], 1))
        o16 = self.bu16(torch.cat([self.bu8(o8), l16], 1))
        outs = []
        for head, f in zip(self.heads, (o8, o16), strict=True):
            y = head(f)
            b, _, h, w = y.shape
            outs.append(y.view(b, self.na, 5 + self.nc, h, w).permute(0, 1, 3, 4, 2).contiguous())
        return outs


class ExportWrapper(nn.Module):
    """``images [1, 3, H, W]`` (RGB 0–1) → ``output0 [1, N, 5 + nc]``: the YOLOv5 raw layout (cx, cy, w, h
    in input px, objectness, class scores), no NMS."""

    def __init__(self, net: WheelNet):
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = []
        for i, p in enumerate(self.net(x)):
            _, na, h, w, no = p.shape
            s = STRIDES[i]
            gy = torch.arange(h, dtype=torch.float32).view(1, 1, h, 1).expand(1, na, h, w)
            gx = torch.arange(w, dtype=torch.float32).view(1, 1, 1, w).expand(1, na, h, w)
            y = p.sigmoid()
            cx = (y[..., 0] * 2 - 0.5 + gx) * s
            cy = (y[..., 1] * 2 - 0.5 + gy) * s
            anc = self.net.anchors[i].view(1, na, 1, 1, 2)
            wh = (y[..., 2:4] * 2) ** 2 * anc
            dec = torch.cat([cx.unsqueeze(-1), cy.unsqueeze(-1), wh, y[..., 4:]], -1)
            out.append(dec.reshape(1, -1, no))
        return torch.cat(out, 1)


# -- loss ------------------------------------------------------------------------------------------------


def bbox_ciou(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Complete IoU of boxes (…, 4) as (cx, cy, w, h), same units."""
    a1, a2 = a[..., :2] - a[..., 2:] / 2, a[..., :2] + a[..., 2:] / 2
    b1, b2 = b[..., :2] - b[..., 2:] / 2, b[..., :2] + b[..., 2:] / 2
    inter = (torch.minimum(a2, b2) - torch.maximum(a1, b1)).clamp(0).prod(-1)
    union = a[..., 2:].prod(-1) + b[..., 2:].prod(-1) - inter + eps
    iou = inter / union
    cw = torch.maximum(a2, b2) - torch.minimum(a1, b1)
    c2 = (cw**2).sum(-1) + eps
    rho2 = ((a[..., :2] - b[..., :2]) ** 2).sum(-1)
    v = (4 / math.pi**2) * (
        torch.atan(b[..., 2] / (b[..., 3] + eps)) - torch.atan(a[..., 2] / (a[..., 3] + eps))
    ) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + (1 + eps))
    return iou - (rho2 / c2 + v * alpha)


class YoloLoss:
    """YOLOv5's loss: CIoU box loss and class BCE on the assigned anchors (anchor ratio < 4, the cell of the
    centre and its two nearest neighbours), objectness BCE everywhere with the IoU as target."""

    def __init__(self, net: WheelNet, box_w: float = 0.05, obj_w: float = 0.7, cls_w: float = 0.05):
        self.anchors = net.anchors
        self.nc = net.nc
        self.w = (box_w, obj_w, cls_w)
        self.balance = (4.0, 1.0)
        self.bce = nn.BCEWithLogitsLoss()
        self.anchor_t = 4.0

    def __call__(self, preds: list[torch.Tensor], targets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``targets``: (n, 5) rows (image index, cx, cy, w, h), input px. Returns (loss, parts)."""
        lbox = torch.zeros(())
        lobj = torch.zeros(())
        lcls = torch.zeros(())
        for i, p in enumerate(preds):
            s = STRIDES[i]
            h, w = p.shape[2:4]
            tobj = torch.zeros(p.shape[:4])
            if len(targets):
                anc = self.anchors[i] / s  # grid units
                g = targets[:, 1:5] / s
                r = g[None, :, 2:4] / anc[:, None]  # (A, n, 2)
                ok = torch.maximum(r, 1 / r).amax(-1) < self.anchor_t  # (A, n)
                ai, ti = ok.nonzero(as_tuple=True)
                gxy = g[ti, :2]
                fr = gxy % 1.0
                offs = [torch.zeros_like(gxy)]
                masks = [torch.ones(len(ti), dtype=torch.bool)]
                for d, m in (
                    ((1.0, 0.0), (fr[:, 0] < 0.5) & (gxy[:, 0] > 1)),
                    ((0.0, 1.0), (fr[:, 1] < 0.5) & (gxy[:, 1] > 1)),
                    ((-1.0, 0.0), (fr[:, 0] > 0.5) & (gxy[:, 0] < w - 1)),
                    ((0.0, -1.0), (fr[:, 1] > 0.5) & (gxy[:, 1] < h - 1)),
                ):
                    offs.append(torch.tensor(d).expand_as(gxy))
                    masks.append(m)
                off = torch.cat([o[m] for o, m in zip(offs, masks, strict=True)])
                sel = torch.cat([torch.nonzero(m).view(-1) for m in masks])
                ai, ti, gxy = ai[sel], ti[sel], gxy[sel]
                gij = (gxy - off).long()
                gi, gj = gij[:, 0].clamp(0, w - 1), gij[:, 1].clamp(0, h - 1)
                bi = targets[ti, 0].long()
                ps = p[bi, ai, gj, gi]
                pxy = ps[:, :2].sigmoid() * 2 - 0.5
                pwh = (ps[:, 2:4].sigmoid() * 2) ** 2 * anc[ai]
                tbox = torch.cat([gxy - torch.stack([gi, gj], 1).float(), g[ti, 2:4]], 1)
                iou = bbox_ciou(torch.cat([pxy, pwh], 1), tbox)
                lbox = lbox + (1.0 - iou).mean()
                order = iou.detach().argsort()
                tobj[bi[order], ai[order], gj[order], gi[order]] = iou.detach()[order].clamp(0).to(tobj.dtype)
                lcls = lcls + self.bce(ps[:, 5:], torch.ones_like(ps[:, 5:]))
            lobj = lobj + self.balance[i] * self.bce(p[..., 4], tobj)
        bw, ow, cw = self.w
        bs = preds[0].shape[0]
        parts = torch.stack([lbox * bw, lobj * ow, lcls * cw]).detach()
        return (lbox * bw + lobj * ow + lcls * cw) * bs, parts


def count_params(net: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)
