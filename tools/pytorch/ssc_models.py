"""PyTorch reference definitions of ssc's six architectures.

These modules compute exactly what the graphs of engine/src/models_*.cpp mean
(same padding, residual structure and concatenation order) and their
state_dict keys and shapes are exactly the graph's parameter names
(docs/models.md), so a state_dict saved from them converts with
`ssc convert --arch A [--ranks ...]`.

    import ssc_models
    net = ssc_models.build("cgs-sscnet", ranks=[1, 2, 3]).eval()
    out = net(tsdf)        # tsdf: N x 1 x D x H x W (z, y, x)
    out["fine"], out["rank1"], ...

Runs with Debian's python3-torch (/usr/bin/python3). As a script:
    python3 ssc_models.py describe [--arch A]... [--ranks 1,2,3]...
prints, per architecture, the parameter count and every state_dict tensor.
"""
import argparse
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F

ARCHITECTURES = ["sscnet", "edgenet-d", "realtime", "cgs-sscnet", "cgs-edgenet-d", "cgs-realtime"]
RANK_CLASSES = {1: 2, 2: 3, 3: 6}  # coarse rank -> number of classes
CGS_CHANNELS = 16
BN_EPS = 1e-5  # PyTorch's default, as in the graphs


def conv(cin, cout, k=3, stride=1, dilation=1, padding=None, bias=True):
    """Zero-padded 'same' 3D convolution unless padding is given."""
    if padding is None:
        padding = dilation * (k - 1) // 2
    return nn.Conv3d(cin, cout, k, stride=stride, padding=padding, dilation=dilation, bias=bias)


def bn(c):
    return nn.BatchNorm3d(c, eps=BN_EPS)


class PreActResBlock(nn.Module):
    """BN-ReLU-conv-BN-ReLU-conv + skip; first_bn=False starts with a bare ReLU
    (EdgeNet's second centre block)."""

    def __init__(self, c, dilation=1, first_bn=True):
        super().__init__()
        self.first_bn = first_bn
        if first_bn:
            self.bn1 = bn(c)
        self.conv1 = conv(c, c, 3, dilation=dilation)
        self.bn2 = bn(c)
        self.conv2 = conv(c, c, 3, dilation=dilation)

    def forward(self, x):
        h = self.bn1(x) if self.first_bn else x
        h = self.conv1(F.relu(h))
        h = self.conv2(F.relu(self.bn2(h)))
        return x + h


class CGSBranch(nn.Module):
    """top conv, two dilated pre-activation residual blocks, BN-ReLU, bottom 1x1 conv."""

    def __init__(self, classes):
        super().__init__()
        self.top = conv(CGS_CHANNELS, CGS_CHANNELS, 3)
        self.res1 = PreActResBlock(CGS_CHANNELS, 2)
        self.res2 = PreActResBlock(CGS_CHANNELS, 2)
        self.bn = bn(CGS_CHANNELS)
        self.out = conv(CGS_CHANNELS, classes, 1)

    def forward(self, x):
        return self.out(F.relu(self.bn(self.res2(self.res1(self.top(x))))))


class CGS(nn.Module):
    """The CGS module: reshape conv (k3 + ReLU) to 16 channels, one branch per
    rank (attributes r1, r2, r3); returns the rank logits in ascending order."""

    def __init__(self, cin, ranks):
        super().__init__()
        self.ranks = sorted(ranks)
        self.reshape = conv(cin, CGS_CHANNELS, 3)
        for r in self.ranks:
            setattr(self, "r%d" % r, CGSBranch(RANK_CLASSES[r]))

    def forward(self, x):
        s = F.relu(self.reshape(x))
        return [getattr(self, "r%d" % r)(s) for r in self.ranks]

    @property
    def extra_channels(self):
        return sum(RANK_CLASSES[r] for r in self.ranks)


def _check_ranks(ranks):
    if ranks is None:
        return None
    ranks = sorted(ranks)
    if not ranks or any(r not in RANK_CLASSES for r in ranks) or len(set(ranks)) != len(ranks):
        raise ValueError("CGS ranks must be a non-empty subset of 1, 2, 3, got %r" % (ranks,))
    return ranks


def _with_cgs(module, features, out):
    """Runs the CGS module (if any) and returns the final layers' input."""
    if module.cgs is None:
        return features
    logits = module.cgs(features)
    for r, t in zip(module.cgs.ranks, logits):
        out["rank%d" % r] = t
    return torch.cat([features] + logits, dim=1)


class SSCNet(nn.Module):
    """SSCNet with the Caffe prototxt's layers and names; 930,508 parameters."""

    def __init__(self, cgs_ranks=None):
        super().__init__()
        cgs_ranks = _check_ranks(cgs_ranks)
        self.conv1_1 = conv(1, 16, 7, stride=2, padding=3)
        self.reduction2_1 = conv(16, 32, 1, bias=False)
        self.conv2_1 = conv(16, 32)
        self.conv2_2 = conv(32, 32)
        self.pool2 = nn.MaxPool3d(2, 2)
        self.reduction3_1 = conv(32, 64, 1, bias=False)
        self.conv3_1 = conv(32, 64)
        self.conv3_2 = conv(64, 64)
        self.conv3_3 = conv(64, 64)
        self.conv3_4 = conv(64, 64)
        self.conv3_5 = conv(64, 64, dilation=2)
        self.conv3_6 = conv(64, 64, dilation=2)
        self.conv3_7 = conv(64, 64, dilation=2)
        self.conv3_8 = conv(64, 64, dilation=2)
        self.cgs = CGS(256, cgs_ranks) if cgs_ranks else None
        cin = 256 + (self.cgs.extra_channels if self.cgs else 0)
        self.conv4_1 = conv(cin, 128, 1)
        self.conv4_2 = conv(128, 128, 1)
        self.fc12 = conv(128, 12, 1)

    def forward(self, x):
        out = {}
        x = F.relu(self.conv1_1(x))
        red = self.reduction2_1(x)
        x = self.conv2_2(F.relu(self.conv2_1(x)))
        x = self.pool2(F.relu(red + x))
        red = self.reduction3_1(x)
        x = self.conv3_2(F.relu(self.conv3_1(x)))
        res3_2 = F.relu(red + x)
        res3_4 = F.relu(res3_2 + self.conv3_4(F.relu(self.conv3_3(res3_2))))
        res3_6 = F.relu(res3_4 + self.conv3_6(F.relu(self.conv3_5(res3_4))))
        res3_8 = F.relu(res3_6 + self.conv3_8(F.relu(self.conv3_7(res3_6))))
        features = F.relu(torch.cat([res3_2, res3_4, res3_6, res3_8], dim=1))
        x = _with_cgs(self, features, out)
        x = F.relu(self.conv4_1(x))
        x = F.relu(self.conv4_2(x))
        out["fine"] = self.fc12(x)
        return out


class EdgeNetD(nn.Module):
    """EdgeNet-D (depth-only EdgeNet, "USSCNet"): residual U-Net."""

    def __init__(self, cgs_ranks=None):
        super().__init__()
        cgs_ranks = _check_ranks(cgs_ranks)
        self.conv1 = conv(1, 8)
        self.res1 = PreActResBlock(8)
        self.conv2 = conv(8, 16)
        self.res2 = PreActResBlock(16)
        self.conv3 = conv(16, 32)
        self.res3 = PreActResBlock(32)
        self.conv4 = conv(32, 64)
        self.res4_1 = PreActResBlock(64, 2)
        self.res4_2 = PreActResBlock(64, 2)
        self.conv5 = conv(64, 128)
        self.res5_1 = PreActResBlock(128, 2)
        self.res5_2 = PreActResBlock(128, 2, first_bn=False)
        self.up4 = nn.ConvTranspose3d(128, 64, 2, stride=2)
        self.conv6 = conv(128, 64)
        self.res6_1 = PreActResBlock(64)
        self.res6_2 = PreActResBlock(64)
        self.up3 = nn.ConvTranspose3d(64, 32, 2, stride=2)
        self.conv7 = conv(64, 32)
        self.res7 = PreActResBlock(32)
        self.cgs = CGS(48, cgs_ranks) if cgs_ranks else None
        cin = 48 + (self.cgs.extra_channels if self.cgs else 0)
        self.fin_1 = conv(cin, 16, 1)
        self.fin_2 = conv(16, 16, 1)
        self.fin_3 = conv(16, 12, 1)

    def forward(self, x):
        out = {}
        x = F.max_pool3d(self.res1(self.conv1(x)), 2, 2)
        y = F.max_pool3d(self.res2(self.conv2(x)), 2, 2)
        down3 = self.res3(self.conv3(y))
        x = F.max_pool3d(down3, 2, 2)
        down4 = self.res4_2(self.res4_1(self.conv4(x)))
        x = F.max_pool3d(down4, 2, 2)
        x = self.res5_2(self.res5_1(self.conv5(x)))
        x = torch.cat([down4, self.up4(x)], dim=1)
        x = self.res6_2(self.res6_1(self.conv6(x)))
        x = torch.cat([down3, self.up3(x)], dim=1)
        x = self.res7(self.conv7(x))
        features = torch.cat([y, x], dim=1)
        x = _with_cgs(self, features, out)
        x = F.relu(self.fin_1(x))
        x = F.relu(self.fin_2(x))
        out["fine"] = self.fin_3(x)
        return out


class Aggregation(nn.Module):
    """Parallel k3 branches with dilations 1, 2, 3, concatenated, BN-ReLU, fused
    by a 1x1 conv to the input width, residual add and ReLU."""

    def __init__(self, c, branch):
        super().__init__()
        self.b1 = conv(c, branch, 3, dilation=1, bias=False)
        self.b2 = conv(c, branch, 3, dilation=2, bias=False)
        self.b3 = conv(c, branch, 3, dilation=3, bias=False)
        self.bn = bn(3 * branch)
        self.fuse = conv(3 * branch, c, 1)

    def forward(self, x):
        h = torch.cat([self.b1(x), self.b2(x), self.b3(x)], dim=1)
        return F.relu(x + self.fuse(F.relu(self.bn(h))))


class RealTime(nn.Module):
    """ssc's Real-Time: 60x36x60 input, aggregation at 30x18x30, conditioned
    prediction (occupancy softmax concatenated before the semantic head); with
    CGS the rank streams replace the conditioned prediction."""

    def __init__(self, cgs_ranks=None):
        super().__init__()
        cgs_ranks = _check_ranks(cgs_ranks)
        self.conv1 = conv(1, 16, bias=False)
        self.bn1 = bn(16)
        self.down = conv(16, 32, 3, stride=2, padding=1, bias=False)
        self.bn_down = bn(32)
        self.agg1 = Aggregation(32, 16)
        self.agg2 = Aggregation(32, 8)
        self.up = nn.ConvTranspose3d(32, 16, 2, stride=2, bias=False)
        self.bn_up = bn(16)
        if cgs_ranks:
            self.cgs = CGS(16, cgs_ranks)
            cin = 16 + self.cgs.extra_channels
        else:
            self.cgs = None
            self.occ = conv(16, 2, 1)
            cin = 18
        self.final1 = conv(cin, 16, 1)
        self.final2 = conv(16, 12, 1)

    def forward(self, x):
        out = {}
        s1 = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn_down(self.down(s1)))
        x = self.agg2(self.agg1(x))
        features = F.relu(self.bn_up(self.up(x)) + s1)
        if self.cgs is None:
            occ = self.occ(features)
            out["occupancy"] = occ
            x = torch.cat([features, F.softmax(occ, dim=1)], dim=1)
        else:
            x = _with_cgs(self, features, out)
        x = F.relu(self.final1(x))
        out["fine"] = self.final2(x)
        return out


# Input grid (z, y, x) of each base architecture.
INPUT_GRID = {"sscnet": (240, 144, 240), "edgenet-d": (240, 144, 240), "realtime": (60, 36, 60)}


def build(arch, ranks=(1, 2, 3)):
    """The module for `arch`; `ranks` is used by the cgs-* architectures only."""
    if arch not in ARCHITECTURES:
        raise ValueError("unknown architecture %r (known: %s)" % (arch, ", ".join(ARCHITECTURES)))
    cgs = arch.startswith("cgs-")
    base = arch[4:] if cgs else arch
    cls = {"sscnet": SSCNet, "edgenet-d": EdgeNetD, "realtime": RealTime}[base]
    return cls(list(ranks) if cgs else None)


def input_grid(arch):
    return INPUT_GRID[arch[4:] if arch.startswith("cgs-") else arch]


def parameter_count(module):
    return sum(p.numel() for p in module.parameters())


def parse_ranks(text):
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise SystemExit("--ranks: %r is not a comma-separated list of ranks" % text)


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("describe", help="parameter count and state_dict tensors per architecture")
    d.add_argument("--arch", choices=ARCHITECTURES, action="append")
    d.add_argument("--ranks", action="append", help="CGS ranks, e.g. 1,3 (repeatable; default 1,2,3)")
    args = ap.parse_args(argv)
    for rank_text in args.ranks or ["1,2,3"]:
        ranks = parse_ranks(rank_text)
        for arch in args.arch or ARCHITECTURES:
            m = build(arch, ranks)
            print("arch %s ranks %s params %d" % (arch, rank_text, parameter_count(m)))
            for k, v in m.state_dict().items():
                print("tensor %s %s %s" % (k, str(v.dtype).replace("torch.", ""), ",".join(str(s) for s in v.shape) or "-"))


if __name__ == "__main__":
    main(sys.argv[1:])
