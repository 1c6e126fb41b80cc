#!/usr/bin/python3
"""HumanML3D's 263-D vectors computed by HumanML3D's own code, as test data for ude2's humanml3d_features.

  /usr/bin/python3 scripts/humanml3d_fixtures.py --humanml3d CHECKOUT --out tests/data/humanml3d \
      [--joints ../shared/data/humanml3d/new_joints/012314.npy] [--frames 100]

CHECKOUT is a clone of EricGuo5513/HumanML3D. Its motion_representation.ipynb defines process_file (the 263-D
vectors of joint positions) and uniform_skeleton; they are run from the notebook's cells, with the notebook's
settings (t2m chain, face joints 2, 1, 17, 16, feet 7, 10 / 8, 11, threshold 0.002), and nothing of them enters
the project. Needs numpy, torch and scipy (Debian: python3-numpy, python3-torch, python3-scipy). HumanML3D's
common/quaternion.py uses np.float, which NumPy 1.24 removed: the script sets it to float before the import.

The target skeleton is frame 0 of the given joints (a processed HumanML3D clip carries the target bone lengths;
HumanML3D itself takes frame 0 of its clip 000021). Cases, each [frames, 22, 3] in, [frames - 1, 263] out:
  sample       the first `frames` frames of the joints;
  transformed  the same turned 0.7 rad about y, moved by (1.5, 0.3, -2.0) and scaled by 1.12 (the uniform
               skeleton, the floor, the origin and the facing undo these);
  reversed     the same played backwards (other velocities, rotations and contacts).
Writes OUT/cases.json and OUT/cases/*.npy.
"""
import argparse
import json
import os
import sys

import numpy as np
import torch


def load_reference(checkout):
    np.float = float  # common/quaternion.py predates NumPy 1.24
    if "tqdm" not in sys.modules:  # the notebook imports it for its progress bar only
        import types
        stub = types.ModuleType("tqdm")
        stub.tqdm = lambda x, **kwargs: x
        sys.modules["tqdm"] = stub
    sys.path.insert(0, os.path.abspath(checkout))
    from common.skeleton import Skeleton
    import paramUtil
    with open(os.path.join(checkout, "motion_representation.ipynb")) as f:
        cells = [c for c in json.load(f)["cells"] if c["cell_type"] == "code"]
    scope = {}
    exec("".join(cells[0]["source"]), scope)  # the notebook's imports
    for cell in cells[1:4]:  # uniform_skeleton, process_file, the recovery functions
        exec("".join(cell["source"]), scope)
    scope.update(l_idx1=5, l_idx2=8, fid_r=[8, 11], fid_l=[7, 10], face_joint_indx=[2, 1, 17, 16], r_hip=2,
                 l_hip=1, joints_num=22, n_raw_offsets=torch.from_numpy(paramUtil.t2m_raw_offsets),
                 kinematic_chain=paramUtil.t2m_kinematic_chain)
    return scope, Skeleton


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--humanml3d", required=True, help="a checkout of EricGuo5513/HumanML3D")
    ap.add_argument("--out", required=True)
    ap.add_argument("--joints", default=os.path.join(here, "..", "..", "shared", "data", "humanml3d", "new_joints",
                                                     "012314.npy"))
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args()
    scope, Skeleton = load_reference(args.humanml3d)
    joints = np.load(args.joints)[: args.frames, :22].astype(np.float32)
    target = Skeleton(scope["n_raw_offsets"], scope["kinematic_chain"], "cpu")
    scope["tgt_offsets"] = target.get_offsets_joints(torch.from_numpy(joints[0]))

    c, s = np.cos(0.7), np.sin(0.7)
    turn = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float32)
    transformed = (joints @ turn.T * 1.12 + np.array([1.5, 0.3, -2.0], dtype=np.float32)).astype(np.float32)
    inputs = {"sample": joints, "transformed": transformed, "reversed": joints[::-1].copy()}

    out = os.path.abspath(args.out)
    os.makedirs(os.path.join(out, "cases"), exist_ok=True)
    np.save(os.path.join(out, "cases", "target_frame.npy"), joints[0])
    cases = []
    for name, positions in inputs.items():
        data, _, _, _ = scope["process_file"](positions.copy(), 0.002)
        np.save(os.path.join(out, "cases", name + "_joints.npy"), positions)
        np.save(os.path.join(out, "cases", name + "_vectors.npy"), data.astype(np.float32))
        cases.append({"name": name, "joints": "cases/" + name + "_joints.npy",
                      "vectors": "cases/" + name + "_vectors.npy"})
    with open(os.path.join(out, "cases.json"), "w") as f:
        json.dump({"source": os.path.relpath(args.joints, os.path.join(here, "..")), "frames": args.frames,
                   "target_frame": "cases/target_frame.npy", "feet_threshold": 0.002, "cases": cases}, f, indent=1)
        f.write("\n")
    print(f"humanml3d_fixtures: {len(cases)} cases in {out}")


if __name__ == "__main__":
    main()
