#!/usr/bin/env python3
"""The include graph of src/ by folder, and the house's one rule: no folder includes a folder above it.

    python3 scripts/layers.py           print the graph (each folder, the folders it includes, how often)
    python3 scripts/layers.py --check   the same, and exit 1 naming every include that goes up a layer,
                                        every cycle, and every folder missing from LAYERS (CTest entry "layers")

The layers, lowest first (docs/architecture.md explains each). A folder may include its own files and any
folder listed before it.
"""
import os
import re
import sys

LAYERS = [
    "core",        # errors, config, logging, checkpoints, file system, progress, runtime
    "motion",      # skeletons, clips, rotations, forward kinematics, body parts
    "io",          # file formats: BVH, npy/npz, pickle, audio (decode, resample, beats), TextGrid, motion files
    "train",       # the Trainer, its options, schedules, the Task interface and plan_kind
    "metrics",     # the paper's metrics and figures, pure functions of tensors; `ude2-eval metric`
    "render",      # the shaded figure renderer, mp4 videos with sound (FFmpeg), the PNG pose strip
    "synth",       # the synthetic world: motion, music, speech, gestures, dances, the world on disk
    "data",        # datasets and their loaders, splits, windows, conditions
    "encoders",    # condition encoders: text (CLIP BPE, built-in), audio front ends, TorchScript, adapters
    "tokenizers",  # per-part VQ-VAE tokenizers and their model kind
    "evaluators",  # evaluator models (motion AE, text-motion, MDSC, speaker ID) and their kinds
    "generator",   # the unified generator, sampling, synthesis, its model kind
    "eval",        # the paper's tables
    "cli",         # what the programs share (experiments, the kinds, needs) and the four mains
]

INCLUDE = re.compile(r'^\s*#\s*include\s+"([A-Za-z0-9_]+)/[^"]+"', re.M)


def graph(src):
    edges = {}  # folder -> {included folder: [file:line, ...]}
    folders = sorted(d for d in os.listdir(src) if os.path.isdir(os.path.join(src, d)))
    for folder in folders:
        edges[folder] = {}
        for root, _, files in os.walk(os.path.join(src, folder)):
            for name in sorted(files):
                if not name.endswith((".h", ".cpp", ".inc")):
                    continue
                path = os.path.join(root, name)
                text = open(path, encoding="utf-8").read()
                for m in INCLUDE.finditer(text):
                    target = m.group(1)
                    if target == folder or not os.path.isdir(os.path.join(src, target)):
                        continue
                    line = text.count("\n", 0, m.start()) + 1
                    edges[folder].setdefault(target, []).append(f"{os.path.relpath(path)}:{line}")
    return folders, edges


def cycles(edges):
    found, state, stack = [], {}, []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(edges.get(n, {})):
            if state.get(m) == 1:
                found.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(edges):
        if n not in state:
            visit(n)
    return found


def main():
    check = "--check" in sys.argv[1:]
    src = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src")
    folders, edges = graph(src)
    rank = {f: i for i, f in enumerate(LAYERS)}
    print("src/ by folder, lowest layer first: folder -> the folders it includes (include lines)")
    for f in sorted(folders, key=lambda f: (rank.get(f, len(LAYERS)), f)):
        deps = sorted(edges[f], key=lambda d: (rank.get(d, len(LAYERS)), d))
        print(f"  {f:<11} -> " + (", ".join(f"{d} ({len(edges[f][d])})" for d in deps) or "(nothing)"))
    problems = []
    for f in folders:
        if f not in rank:
            problems.append(f"src/{f}: not in LAYERS of scripts/layers.py; give it its place in the order")
    for f in folders:
        for d, where in sorted(edges[f].items()):
            if f in rank and d in rank and rank[d] > rank[f]:
                for w in where:
                    problems.append(f"{w}: {f} includes {d}, a layer above it")
    for c in cycles(edges):
        problems.append("cycle: " + " -> ".join(c))
    if problems:
        print(f"\n{len(problems)} problem(s):")
        for p in problems:
            print("  " + p)
    else:
        print("\nno folder includes a folder above it; no cycles")
    return 1 if check and problems else 0


if __name__ == "__main__":
    sys.exit(main())
