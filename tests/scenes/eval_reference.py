#!/usr/bin/python3
"""Independent reference for `ssc eval`: SSCNet's evaluation protocol written
straight from sscnet-protocol.md sections 1, 5, 6, 8, 9 and SSCNet's MATLAB
scripts (evaluation_script.m, evaluate_completion.m, evaluate_prediction.m),
in numpy, sharing no code with ssc.

usage: eval_reference.py GT_DIR PRED_DIR CODES_DIR OUT.json
Scores every NAME.bin in GT_DIR against PRED_DIR/NAME.npy (uint8, (60,36,60))
on the regions of CODES_DIR/NAME.npy (float32 (60,36,60) codes)."""
import json, os, struct, sys
import numpy as np

MAP36 = np.array([0, 1, 2, 3, 4, 11, 5, 6, 7, 8, 8, 10, 10, 10, 11, 11, 9, 8, 11, 11, 11, 11, 11, 11, 11,
                  11, 11, 10, 10, 11, 8, 10, 11, 9, 11, 11, 11], np.uint8)


def read_bin(path):
    b = open(path, 'rb').read()
    rle = np.frombuffer(b[76:], '<u4').reshape(-1, 2)
    lab = np.repeat(rle[:, 0], rle[:, 1]).astype(np.int64)
    n = 240 * 144 * 240
    if lab.size == n - 1:  # MATLAB's single-run files
        lab = np.append(lab, lab[-1])
    return lab.reshape(240, 144, 240)  # (z, y, x)


def sscnet_mode(blocks, take):
    """blocks: (N, 64) in SSCNet's loop order. The most frequent taken value wins,
    ties go to the one whose first occurrence comes first; no repeated value -> 0."""
    n = blocks.shape[0]
    best = np.zeros(n, np.int64)
    best_count = np.zeros(n, np.int64)   # count - 1 of the winner
    best_first = np.full(n, 10 ** 9)
    for v in np.unique(blocks):
        if not take(v):
            continue
        eq = blocks == v
        cnt = eq.sum(1) - 1
        first = np.where(eq.any(1), eq.argmax(1), 10 ** 9)
        better = (cnt > best_count) | ((cnt == best_count) & (cnt > 0) & (first < best_first))
        best = np.where(better, v, best)
        best_count = np.where(better, cnt, best_count)
        best_first = np.where(better, first, best_first)
    return best


def downsample(l12):
    # l12: (z, y, x) at 240. Blocks in loop order x outer, y, z inner.
    b = l12.reshape(60, 4, 36, 4, 60, 4)            # z, dz, y, dy, x, dx
    b = b.transpose(0, 2, 4, 5, 3, 1).reshape(-1, 64)  # (z, y, x) blocks; inner order dx, dy, dz
    empty = ((b == 0) | (b == 255)).sum(1) > 0.95 * 64
    all_mode = sscnet_mode(b, lambda v: True)
    occ_mode = sscnet_mode(b, lambda v: 0 < v < 255)
    return np.where(empty, all_mode, occ_mode).reshape(60, 36, 60)


def main():
    gt_dir, pred_dir, codes_dir, out = sys.argv[1:5]
    names = sorted(f[:-4] for f in os.listdir(gt_dir) if f.endswith('.bin'))
    scenes, tp, fp, fn = [], np.zeros(12, np.int64), np.zeros(12, np.int64), np.zeros(12, np.int64)
    for name in names:
        raw = read_bin(os.path.join(gt_dir, name + '.bin'))
        l12 = np.where(raw <= 36, MAP36[np.minimum(raw, 36)], 255)
        gt = downsample(l12)
        gt[gt == 255] = 0
        pred = np.load(os.path.join(pred_dir, name + '.npy')).astype(np.int64)
        vol = np.load(os.path.join(codes_dir, name + '.npy'))
        occ = (vol < 0) & (vol >= -1)
        g, p = gt[occ], pred[occ]
        t = int(((g > 0) & (p > 0)).sum()); f_ = int(((g == 0) & (p > 0)).sum()); n_ = int(((g > 0) & (p == 0)).sum())
        prec = t / (t + f_) if (t + t) > 0 else 0.0
        rec = t / (t + n_) if (t + n_) > 0 else 0.0
        iou = t / (t + f_ + n_) if (t + f_ + n_) > 0 else None
        scenes.append({'name': name, 'precision': prec, 'recall': rec, 'iou': iou})
        ev = (np.abs(vol) < 1) | (vol == -1)
        g, p = gt[ev], pred[ev]
        for c in range(1, 12):
            tp[c] += int(((g == c) & (p == c)).sum())
            fp[c] += int(((g != c) & (p == c)).sum())
            fn[c] += int(((g == c) & (p != c)).sum())
    ious = [float(tp[c]) / (tp[c] + fp[c] + fn[c]) if tp[c] + fp[c] + fn[c] > 0 else None for c in range(1, 12)]
    defined = [v for v in ious if v is not None]
    sc_ious = [s['iou'] for s in scenes if s['iou'] is not None]
    res = {'precision': float(np.mean([s['precision'] for s in scenes])),
           'recall': float(np.mean([s['recall'] for s in scenes])),
           'iou': float(np.mean(sc_ious)) if sc_ious else None,
           'class_iou': ious, 'miou': float(np.mean(defined)) if defined else None,
           'tp': tp[1:].tolist(), 'fp': fp[1:].tolist(), 'fn': fn[1:].tolist()}
    json.dump(res, open(out, 'w'))


if __name__ == '__main__':
    main()
