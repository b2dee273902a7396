"""Golden cases for the engine's op tests: PyTorch's own conv3d, conv_transpose3d
and max_pool3d on small random inputs. Usage: pytorch_golden_ops.py OUT_DIR.

Writes, per case NAME: NAME_x.npy (1, C, D, H, W), NAME_w.npy, NAME_b.npy (if any),
NAME_y.npy, all float32, and cases.txt with one line per case:
  NAME OP CIN COUT KERNEL STRIDE DILATION PADDING BIAS
"""
import os
import sys

import numpy as np
import torch
import torch.nn.functional as F


def main(out):
    os.makedirs(out, exist_ok=True)
    torch.manual_seed(1234)
    lines = []

    def save(name, **arrays):
        for k, v in arrays.items():
            np.save(os.path.join(out, f"{name}_{k}.npy"), v.detach().numpy().astype(np.float32))

    conv_cases = [  # name, cin, cout, k, s, d, grid (D, H, W), bias
        ("conv_k3_d2", 3, 5, 3, 1, 2, (9, 5, 7), True),
        ("conv_k7_s2", 1, 16, 7, 2, 1, (11, 7, 9), True),
        ("conv_k5_s2_d3", 13, 4, 5, 2, 3, (9, 9, 11), False),
        ("conv_k1", 17, 13, 1, 1, 1, (5, 3, 7), True),
    ]
    for name, cin, cout, k, s, d, grid, bias in conv_cases:
        p = d * (k - 1) // 2
        x = torch.randn(1, cin, *grid)
        w = torch.randn(cout, cin, k, k, k) / (cin * k ** 3) ** 0.5
        b = torch.randn(cout) if bias else None
        y = F.conv3d(x, w, b, stride=s, padding=p, dilation=d)
        save(name, x=x, w=w, y=y, **({"b": b} if bias else {}))
        lines.append(f"{name} conv3d {cin} {cout} {k} {s} {d} {p} {int(bias)}")
    for name, cin, cout, grid in [("deconv_a", 4, 3, (5, 3, 4)), ("deconv_b", 16, 17, (3, 2, 3))]:
        x = torch.randn(1, cin, *grid)
        w = torch.randn(cin, cout, 2, 2, 2) / (cin * 8) ** 0.5
        b = torch.randn(cout)
        y = F.conv_transpose3d(x, w, b, stride=2)
        save(name, x=x, w=w, b=b, y=y)
        lines.append(f"{name} deconv3d {cin} {cout} 2 2 1 0 1")
    x = torch.randn(1, 13, 9, 5, 7)
    y = F.max_pool3d(x, 2, 2)
    save("pool", x=x, y=y)
    lines.append("pool maxpool3d 13 13 2 2 1 0 0")
    with open(os.path.join(out, "cases.txt"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main(sys.argv[1])
