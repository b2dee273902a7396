"""Golden data for one architecture: random weights, a random input, PyTorch's outputs.

    /usr/bin/python3 tools/pytorch/make_golden.py --arch cgs-sscnet --ranks 1,2,3 \
        --seed 7 --out DIR [--grid 48,32,40]
    /usr/bin/python3 tools/pytorch/make_golden.py --batch FILE   # one case per line

writes into DIR:
    model.pt           state_dict (torch.save, zip format)
    model.safetensors  the same tensors, written by hand from numpy bytes
    model.npz          the same tensors (numpy.savez)
    tensors/<key>.npy  every float tensor on its own
    input.npy          the input volume, float32 (z, y, x)
    fine.npy           fine logits, float32 (12, z', y', x')
    rank<K>.npy        each chosen rank's logits (cgs-*), occupancy.npy (realtime)
    meta.txt           arch, ranks, seed, grid, parameter count, outputs

Weights are non-trivial: convolutions drawn with a fan-in scale, biases
random, every batch norm given running statistics measured on the input
(one train-mode pass with momentum 1) and then perturbed, and random affine
weight/bias; the model runs in eval mode. --grid defaults to the architecture's
full input grid; smaller grids (z, y, x; multiples of 16 for edgenet-d, 4 for
sscnet, 2 for realtime) keep tests fast.
"""
import argparse
import json
import os
import struct
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import ssc_models  # noqa: E402


def random_input(grid, gen):
    """An F-TSDF-like volume: far free space at 0.001, patches of surface (1.0),
    occluded (-0.001 .. -1) and visible (0.001 .. 1) values."""
    z, y, x = grid
    v = torch.full((z, y, x), 0.001)
    u = torch.rand((z, y, x), generator=gen)
    s = torch.rand((z, y, x), generator=gen) * 2.0 - 1.0
    v = torch.where(u < 0.5, s, v)
    v = torch.where(u > 0.95, torch.ones_like(v), v)
    return v.float()


def randomize(model, x, gen):
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith(".weight") and p.dim() == 5:
                # Conv3d [Cout, Cin, k..]; ConvTranspose3d [Cin, Cout, 2,2,2] (fan-in: Cin * 8 / 8).
                fan_in = p.shape[1] * p[0, 0].numel() if not _is_deconv(model, name) else p.shape[0]
                bound = (3.0 / fan_in) ** 0.5 * 1.2
                p.copy_((torch.rand(p.shape, generator=gen) * 2 - 1) * bound)
            elif name.endswith(".bias"):
                p.copy_((torch.rand(p.shape, generator=gen) * 2 - 1) * 0.1)
        bns = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm3d)]
        for m in bns:
            m.momentum = 1.0  # running stats := this pass's batch statistics
            m.weight.copy_(torch.rand(m.weight.shape, generator=gen) + 0.5)
            m.bias.copy_((torch.rand(m.bias.shape, generator=gen) * 2 - 1) * 0.2)
        model.train()
        model(x)
        for m in bns:
            std = m.running_var.sqrt()
            m.running_mean.add_(torch.randn(m.running_mean.shape, generator=gen) * 0.1 * std)
            m.running_var.mul_(torch.rand(m.running_var.shape, generator=gen) * 0.8 + 0.6)
            m.momentum = 0.1
            m.num_batches_tracked.fill_(int(torch.randint(1, 1000, (1,), generator=gen)))
        model.eval()


def _is_deconv(model, pname):
    mod = model.get_submodule(pname.rsplit(".", 1)[0])
    return isinstance(mod, torch.nn.ConvTranspose3d)


def write_safetensors(path, tensors):
    dt = {np.dtype("float32"): "F32", np.dtype("int64"): "I64"}
    header, blobs, off = {}, [], 0
    for k, a in tensors.items():
        a = np.ascontiguousarray(a)
        b = a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()
        header[k] = {"dtype": dt[a.dtype], "shape": list(a.shape), "data_offsets": [off, off + len(b)]}
        blobs.append(b)
        off += len(b)
    header["__metadata__"] = {"format": "pt"}
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path + ".tmp", "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)
    os.replace(path + ".tmp", path)


def save_npy(path, a):
    np.save(path + ".tmp.npy", a)
    os.replace(path + ".tmp.npy", path)


def main(argv):
    if argv and argv[0] == "--batch":
        # One golden case per line of the file (the arguments above), all in one
        # interpreter: importing torch is the slow part.
        if len(argv) != 2:
            raise SystemExit("usage: make_golden.py --batch FILE")
        with open(argv[1]) as f:
            for line in f:
                if line.strip():
                    one(line.split())
        return
    one(argv)


def one(argv):
    ap = argparse.ArgumentParser(description="Golden data for one architecture")
    ap.add_argument("--arch", required=True, choices=ssc_models.ARCHITECTURES)
    ap.add_argument("--ranks", default="1,2,3")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--grid", help="input grid z,y,x (default: the architecture's full grid)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    ranks = ssc_models.parse_ranks(args.ranks)
    grid = tuple(int(t) for t in args.grid.split(",")) if args.grid else ssc_models.input_grid(args.arch)
    if len(grid) != 3 or min(grid) <= 0:
        raise SystemExit("--grid: give three positive sizes z,y,x")
    os.makedirs(args.out, exist_ok=True)

    gen = torch.Generator().manual_seed(args.seed)
    torch.manual_seed(args.seed)
    model = ssc_models.build(args.arch, ranks)
    vol = random_input(grid, gen)
    x = vol[None, None]
    randomize(model, x, gen)
    with torch.no_grad():
        out = model(x)

    sd = model.state_dict()
    torch.save(sd, os.path.join(args.out, "model.pt"))
    arrays = {k: v.detach().cpu().numpy() for k, v in sd.items()}
    np.savez(os.path.join(args.out, "model.npz"), **arrays)
    write_safetensors(os.path.join(args.out, "model.safetensors"), arrays)
    # Plain .npy per tensor too, for readers that know .npy but no archive.
    os.makedirs(os.path.join(args.out, "tensors"), exist_ok=True)
    for k, a in arrays.items():
        if a.dtype == np.float32:
            save_npy(os.path.join(args.out, "tensors", k + ".npy"), a)
    save_npy(os.path.join(args.out, "input.npy"), vol.numpy().astype(np.float32))
    lines = [
        "arch %s" % args.arch,
        "ranks %s" % ",".join(str(r) for r in sorted(ranks)) if args.arch.startswith("cgs-") else "ranks -",
        "seed %d" % args.seed,
        "grid %d,%d,%d" % grid,
        "params %d" % ssc_models.parameter_count(model),
    ]
    for role, t in out.items():
        a = t[0].detach().cpu().numpy().astype(np.float32)
        save_npy(os.path.join(args.out, role + ".npy"), a)
        lines.append("output %s %s scale %.6g" % (role, ",".join(str(s) for s in a.shape), float(np.abs(a).max())))
    with open(os.path.join(args.out, "meta.txt"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
