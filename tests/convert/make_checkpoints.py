"""Writes the checkpoint fixtures for tests/convert with real torch and numpy.

Usage: /usr/bin/python3 make_checkpoints.py OUT_DIR
Every file a reader should accept has a twin "<file>.expected" listing, per
tensor, "name|d0,d1,...|v0 v1 ..." with the fp32 values ssc must produce.
"""
import collections
import json
import os
import pickle
import struct
import sys
import zipfile

import numpy as np
import torch

out = sys.argv[1]
torch.manual_seed(1234)


def expected(path, tensors):
    with open(path + ".expected", "w") as f:
        for name, t in tensors.items():
            if not t.is_floating_point():
                continue
            a = t.detach().float().contiguous().numpy()
            vals = " ".join(repr(float(x)) for x in a.reshape(-1))
            f.write("%s|%s|%s\n" % (name, ",".join(str(d) for d in a.shape), vals))


# A state_dict with every supported dtype, non-contiguous views and shared storages.
base = torch.randn(4, 6)
sd = collections.OrderedDict()
sd["conv.weight"] = torch.randn(3, 2, 3, 3, 3)
sd["conv.bias"] = torch.randn(3)
sd["half"] = torch.randn(2, 3).half()
sd["bf16"] = torch.randn(5).bfloat16()
sd["double"] = torch.randn(3, 2).double()
sd["transposed"] = base.t()          # strides (1, 6)
sd["window"] = base[1:3, 2:5]        # storage offset 8, strides (6, 1); shares base's storage
sd["scalar"] = torch.tensor(2.5)
sd["bn.running_mean"] = torch.randn(3)
sd["bn.num_batches_tracked"] = torch.tensor(7)
torch.save(sd, os.path.join(out, "mixed.pt"))
expected(os.path.join(out, "mixed.pt"), sd)

# nn.Parameter objects (pickled through _rebuild_parameter) inside a training checkpoint.
params = collections.OrderedDict(w=torch.nn.Parameter(torch.randn(2, 2)), b=torch.nn.Parameter(torch.randn(2)))
torch.save({"epoch": 3, "state_dict": params}, os.path.join(out, "training.pt"))
expected(os.path.join(out, "training.pt"), params)

# Integer weights are refused.
torch.save({"index": torch.arange(4)}, os.path.join(out, "int.pt"))

# Legacy (pre-1.6) and TorchScript files are refused with a message.
m = torch.nn.Conv3d(1, 2, 3)
torch.save(m.state_dict(), os.path.join(out, "legacy.pt"), _use_new_zipfile_serialization=False)
torch.jit.save(torch.jit.script(m), os.path.join(out, "script.pt"))


# Pickles naming other globals, inside an otherwise valid .pt zip.
def pt_with_pickle(name, payload):
    with zipfile.ZipFile(os.path.join(out, name), "w") as z:
        z.writestr("evil/data.pkl", payload)
        z.writestr("evil/version", "3\n")


pt_with_pickle("os_system.pt", b"\x80\x02cos\nsystem\nq\x00X\x02\x00\x00\x00idq\x01\x85q\x02Rq\x03.")


class Evil:
    def __reduce__(self):
        return (eval, ("1+1",))


pt_with_pickle("eval.pt", pickle.dumps({"x": Evil()}, protocol=2))
pt_with_pickle("proto4.pt", pickle.dumps(collections.OrderedDict(a=Evil()), protocol=4))

# .npz, stored and deflated.
arrays = collections.OrderedDict(
    [("enc.weight", sd["conv.weight"]), ("enc.bias", sd["conv.bias"]), ("h", sd["half"]), ("d", sd["double"])])
np.savez(os.path.join(out, "stored.npz"), **{k: v.numpy() for k, v in arrays.items()})
expected(os.path.join(out, "stored.npz"), arrays)
np.savez_compressed(os.path.join(out, "deflated.npz"), **{k: v.numpy() for k, v in arrays.items()})
expected(os.path.join(out, "deflated.npz"), arrays)
np.savez(os.path.join(out, "int.npz"), idx=np.arange(3))


# safetensors, written to the spec (no safetensors package in Debian 12).
def safetensors_file(path, tensors, metadata=None):
    header, blobs, offset = {}, [], 0
    for name, t in tensors.items():
        t = t.contiguous()
        code = {torch.float32: "F32", torch.float16: "F16", torch.bfloat16: "BF16", torch.float64: "F64",
                torch.int64: "I64"}[t.dtype]
        raw = t.view(torch.int16).numpy().tobytes() if t.dtype == torch.bfloat16 else t.numpy().tobytes()
        header[name] = {"dtype": code, "shape": list(t.shape), "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    if metadata:
        header["__metadata__"] = metadata
    h = json.dumps(header).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + b"".join(blobs))


st = collections.OrderedDict(
    [("a.weight", torch.randn(2, 3)), ("a.bias", torch.randn(2).half()), ("b", torch.randn(3).bfloat16()),
     ("c", torch.randn(2, 2).double()), ("bn.num_batches_tracked", torch.tensor(5))])
safetensors_file(os.path.join(out, "model.safetensors"), st, {"format": "pt"})
expected(os.path.join(out, "model.safetensors"), st)
safetensors_file(os.path.join(out, "int.safetensors"), {"i": torch.arange(3)})

# A real architecture from the reference definitions, for `ssc convert`.
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "tools", "pytorch"))
import ssc_models  # noqa: E402

net = ssc_models.build("realtime")
for mod in net.modules():  # non-trivial batch-norm statistics, so folding is exercised
    if isinstance(mod, torch.nn.BatchNorm3d):
        mod.running_mean.uniform_(-0.5, 0.5)
        mod.running_var.uniform_(0.5, 2.0)
rt = net.state_dict()
torch.save(rt, os.path.join(out, "realtime.pt"))
np.savez_compressed(os.path.join(out, "realtime.npz"), **{k: v.numpy() for k, v in rt.items()})
safetensors_file(os.path.join(out, "realtime.safetensors"), rt)
first = next(k for k, v in rt.items() if v.dim() == 5)
bad = collections.OrderedDict(rt)
bad[first] = rt[first].reshape(rt[first].shape[0], -1)
torch.save(bad, os.path.join(out, "realtime_misshaped.pt"))
bad = collections.OrderedDict(rt)
del bad[first]
bad["stray.weight"] = torch.zeros(3)
torch.save(bad, os.path.join(out, "realtime_missing_extra.pt"))
bad = collections.OrderedDict(rt)
bad[first] = rt[first].clone()
bad[first].view(-1)[5] = float("nan")
torch.save(bad, os.path.join(out, "realtime_nan.pt"))
with open(os.path.join(out, "realtime.first"), "w") as f:
    f.write("%s|%s\n" % (first, ",".join(str(d) for d in rt[first].shape)))
