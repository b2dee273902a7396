"""The PyTorch twin of ssc's training step (tests/trainer/test_train_step.cpp).

Reads from DIR: names.txt (one state_dict key per line, in the order of the
p<i>.npy files), p<i>.npy, input.npy [n,1,D,H,W] float32, labels.npy [n,D,H,W]
uint8 (fine ids, 255 ignored), weights.npy [n,D,H,W] float32, config.txt
("arch A", "ranks 1,2,3", "lr L", "momentum M", "wd W", "steps S",
"rank_weights a,b,c,d", "cast" tables, optional "float64 1", "perturbed 1"). Runs S SGD
steps in training mode with ssc's loss (weighted cross-entropy per rank, eq.
3-4) and writes loss<k>.txt per step and out<i>.npy (every state_dict tensor
after the last step, float32). With "float64 1" it also runs the same steps in
float64 and writes out64_<i>.npy (float64). With "perturbed 1" it also runs the same steps
on the input times (1 + 1e-6 * standard normal noise) and writes outp<i>.npy:
how far the result moves under a change of the order of float32 rounding, i.e.
how closely any float32 implementation can be expected to agree.
"""
import os
import sys

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "tools", "pytorch"))
import ssc_models  # noqa: E402


def run(d, cfg, dtype, input_file="input.npy"):
    """S SGD steps from the saved weights in `dtype`; returns the losses and the state_dict."""
    arch = cfg["arch"]
    ranks = [int(r) for r in cfg.get("ranks", "1,2,3").split(",") if r.strip()]
    lr, mom, wd, steps = float(cfg["lr"]), float(cfg["momentum"]), float(cfg["wd"]), int(cfg["steps"])
    rw = [float(v) for v in cfg["rank_weights"].split(",")]
    cast = np.array([[int(v) for v in row.split(",")] for row in cfg["cast"].split(";")], dtype=np.int64)
    torch.manual_seed(0)
    net = ssc_models.build(arch, ranks)
    names = open(os.path.join(d, "names.txt")).read().split()
    sd = net.state_dict()
    for i, n in enumerate(names):
        sd[n] = torch.from_numpy(np.load(os.path.join(d, "p%d.npy" % i)).copy())
    net.load_state_dict(sd)
    net = net.to(dtype)
    net.train()
    x = torch.from_numpy(np.load(os.path.join(d, input_file))).to(dtype)
    labels = np.load(os.path.join(d, "labels.npy")).astype(np.int64)
    w = torch.from_numpy(np.load(os.path.join(d, "weights.npy"))).to(dtype)
    opt = torch.optim.SGD(net.parameters(), lr=lr, momentum=mom, weight_decay=wd)
    losses = []
    for k in range(steps):
        opt.zero_grad()
        out = net(x)
        total = 0.0
        for role, t in out.items():
            if role == "fine":
                rank, weight = 4, rw[3]
            elif role.startswith("rank"):
                rank = int(role[4:])
                weight = rw[rank - 1]
            elif role == "occupancy":
                rank, weight = 1, rw[0]
            else:
                continue
            lab = cast[rank][np.minimum(labels, 255)]
            valid = lab != 255
            lab_t = torch.from_numpy(np.where(valid, lab, 0))
            wt = w * torch.from_numpy(valid.astype(np.float32)).to(dtype)
            ce = F.cross_entropy(t, lab_t, reduction="none")
            total = total + weight * (ce * wt).sum() / wt.sum()
        total.backward()
        opt.step()
        losses.append(total.item())
    return losses, names, net.state_dict()


def main(d):
    cfg = dict(line.split(" ", 1) for line in open(os.path.join(d, "config.txt")).read().splitlines() if line)
    losses, names, sd = run(d, cfg, torch.float32)
    for k, loss in enumerate(losses):
        with open(os.path.join(d, "loss%d.txt" % k), "w") as f:
            f.write("%.10g\n" % loss)
    for i, n in enumerate(names):
        np.save(os.path.join(d, "out%d.npy" % i), sd[n].detach().numpy().astype(np.float32))
    if cfg.get("float64", "0") == "1":
        # The same steps in float64: how far float32 rounding alone takes a
        # float32 result (batch norm over few values, e.g. EdgeNet-D's innermost
        # level on a small grid, amplifies it).
        _, _, sd64 = run(d, cfg, torch.float64)
        for i, n in enumerate(names):
            np.save(os.path.join(d, "out64_%d.npy" % i), sd64[n].detach().numpy().astype(np.float64))
    if cfg.get("perturbed", "0") == "1":
        # The same steps on the input times (1 + 1e-6 noise): how much a float32
        # result of this model and batch is determined at all. Where a ReLU or
        # batch-norm input sits within rounding of a kink, a change at the level
        # of float32 rounding moves the updated weights by far more than 1e-6.
        x = np.load(os.path.join(d, "input.npy"))
        noise = np.random.default_rng(12345).standard_normal(x.shape)
        np.save(os.path.join(d, "input_perturbed.npy"), (x * (1 + 1e-6 * noise)).astype(np.float32))
        _, _, sdp = run(d, cfg, torch.float32, "input_perturbed.npy")
        for i, n in enumerate(names):
            np.save(os.path.join(d, "outp%d.npy" % i), sdp[n].detach().numpy().astype(np.float32))


if __name__ == "__main__":
    main(sys.argv[1])
