#!/usr/bin/python3
"""AIST++'s kinetic and geometric features and metrics computed by Bailando's own code, as test data for ude2.

  /usr/bin/python3 scripts/bailando_fixtures.py --bailando CHECKOUT --out tests/data/bailando [--seed 1]

CHECKOUT is a clone of lisiyao21/Bailando; its utils/features (extract_kinetic_features, extract_manual_features)
and utils/metrics_new.py (normalize, calc_fid, calculate_avg_distance, the protocol of calc_and_save_feats) are
imported from there, and nothing of them enters the project. Needs numpy and scipy (python3-scipy).

Writes OUT/cases.json and OUT/cases/*.npy:
  clips    four motions of SMPL's 24 joints, 120 frames at 60 fps (a standing pose with moving limbs, a turning
           and travelling root, one clip crouching low), and their kinetic [72] and geometric [32] features after
           the protocol's zero start (every joint minus frame 0's root);
  metrics  random feature sets (100 ground truth, 60 generated) and quantized_metrics of them: FID_k, FID_g
           (Bailando's fid_m), Div_k, Div_g and the ground truth's diversities.
"""
import argparse
import json
import os
import sys

import numpy as np

# SMPL's rest joints (metres, y up, facing +z), roughly: root, hips, spine, knees, ..., hands.
REST = np.array([
    [0.0, 0.93, 0.0], [0.06, 0.84, 0.0], [-0.06, 0.84, 0.0], [0.0, 1.04, -0.01], [0.1, 0.46, 0.0],
    [-0.1, 0.46, 0.0], [0.0, 1.17, 0.01], [0.09, 0.06, -0.04], [-0.09, 0.06, -0.04], [0.0, 1.23, 0.02],
    [0.11, 0.01, 0.08], [-0.11, 0.01, 0.08], [0.0, 1.45, 0.0], [0.08, 1.37, 0.0], [-0.08, 1.37, 0.0],
    [0.0, 1.6, 0.03], [0.19, 1.4, -0.01], [-0.19, 1.4, -0.01], [0.45, 1.39, -0.03], [-0.45, 1.39, -0.03],
    [0.7, 1.4, -0.02], [-0.7, 1.4, -0.02], [0.78, 1.4, -0.02], [-0.78, 1.4, -0.02]])


def clip(rng, frames, crouch):
    t = np.arange(frames) / 60.0
    amp = rng.uniform(0.0, 0.25, size=(24, 3)) * (np.arange(24) >= 13)[:, None]  # arms and head move most
    amp += rng.uniform(0.0, 0.05, size=(24, 3))
    freq = rng.uniform(0.3, 2.5, size=(24, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(24, 3))
    p = REST[None] + amp[None] * np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None])
    if crouch:
        p[:, :, 1] *= 0.6
    yaw = 0.8 * t
    c, s = np.cos(yaw), np.sin(yaw)
    x, z = p[..., 0].copy(), p[..., 2].copy()
    p[..., 0] = c[:, None] * x + s[:, None] * z
    p[..., 2] = -s[:, None] * x + c[:, None] * z
    p[..., 0] += 0.4 * t[:, None] + 1.3
    p[..., 2] += 0.2 * np.sin(t)[:, None] - 0.7
    return p.astype(np.float32)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bailando", required=True, help="a checkout of lisiyao21/Bailando")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    sys.path.insert(0, os.path.join(os.path.abspath(args.bailando), "utils"))
    from features.kinetic import extract_kinetic_features
    from features.manual_new import extract_manual_features
    import metrics_new

    rng = np.random.default_rng(args.seed)
    out = os.path.abspath(args.out)
    os.makedirs(os.path.join(out, "cases"), exist_ok=True)

    def save(name, array):
        np.save(os.path.join(out, "cases", name + ".npy"), np.ascontiguousarray(array))
        return "cases/" + name + ".npy"

    clips = []
    for i in range(4):
        joints = clip(rng, 120, crouch=(i == 3))
        flat = joints.reshape(len(joints), 72)
        zero_start = (flat - np.tile(flat[:1, :3], (1, 24))).reshape(-1, 24, 3)  # calc_and_save_feats
        clips.append({"joints": save(f"clip{i}_joints", joints),
                      "kinetic": save(f"clip{i}_kinetic", extract_kinetic_features(zero_start)),
                      "manual": save(f"clip{i}_manual", extract_manual_features(zero_start))})
    gt_k = rng.normal(size=(100, 72)) * rng.uniform(0.5, 3.0, size=72) + rng.normal(size=72)
    gt_m = rng.uniform(0, 1, size=(100, 32))
    pred_k = rng.normal(size=(60, 72)) * 1.3 + 0.4
    pred_m = rng.uniform(0, 1, size=(60, 32)) ** 1.5
    nk_gt, nk = metrics_new.normalize(gt_k, pred_k)
    nm_gt, nm = metrics_new.normalize(gt_m, pred_m)
    metrics = {"gt_kinetic": save("gt_kinetic", gt_k), "gt_manual": save("gt_manual", gt_m),
               "kinetic": save("pred_kinetic", pred_k), "manual": save("pred_manual", pred_m),
               "fid_k": float(np.real(metrics_new.calc_fid(nk, nk_gt))),
               "fid_g": float(np.real(metrics_new.calc_fid(nm, nm_gt))),
               "div_k": float(metrics_new.calculate_avg_distance(nk)),
               "div_g": float(metrics_new.calculate_avg_distance(nm)),
               "div_k_gt": float(metrics_new.calculate_avg_distance(nk_gt)),
               "div_g_gt": float(metrics_new.calculate_avg_distance(nm_gt))}
    with open(os.path.join(out, "cases.json"), "w") as f:
        json.dump({"seed": args.seed, "clips": clips, "metrics": metrics}, f, indent=1)
        f.write("\n")
    print(f"bailando_fixtures: 4 clips and one metrics case in {out}")


if __name__ == "__main__":
    main()
