#!/usr/bin/env python3
"""The include graph of src/ by folder, checked against an explicit table of the includes each folder may make.

    python3 scripts/layers.py                  print the graph (each folder, the folders it includes, how often)
    python3 scripts/layers.py --check          the same, and exit 1 naming every include the table does not allow
                                               (file:line), every cycle, every folder of src/ missing from the
                                               table, every allowance nothing uses, and a stale layers block in
                                               docs/architecture.md (CTest entry "layers", run from the repo root)
    python3 scripts/layers.py --diagram        print the layers block of docs/architecture.md (Mermaid + table)
    python3 scripts/layers.py --write-diagram  rewrite that block in docs/architecture.md in place
    options: --src DIR (default: the repo's src/), --doc FILE (default: the repo's docs/architecture.md)

ALLOWED is the rule: a folder may include its own files and the folders listed for it, nothing else. It holds
only edges the tree uses (an unused allowance fails --check, so the table cannot drift looser than the code),
and its edges form no cycle. PENDING lists single files allowed one edge more, because they are about to move to
a folder where that edge is allowed; each entry goes when its file moves (an entry whose file no longer makes
that include fails --check too).
"""
import argparse
import os
import re
import sys

# folder -> (the folders it may include, what it is and why it needs them). Lowest layer first.
ALLOWED = {
    "core": ((), "errors, config, logging, checkpoints, fs, threads, progress, runtime: the bottom, it includes "
                 "no other folder"),
    "motion": (("core",), "skeletons, clips, rotations, forward kinematics, body parts; core's errors and config"),
    "io": (("core", "motion"), "file formats: BVH, npy/npz, pickle and torch.save files, audio (decode, resample, "
                               "beats), TextGrid, motion files; BVH and the motion files read and write MotionClips "
                               "(motion)"),
    "train": (("core",), "the Trainer, its options, schedules, data parallelism, the Task interface and plan_kind; "
                         "models and data reach it through Task, so core only"),
    "metrics": (("core",), "the paper's metrics, pure functions of tensors (no file, no figure, no command); core's "
                           "errors and thread pool only"),
    "render": (("core", "motion", "io"), "the shaded actor renderer, the PNG pose strip, mp4 videos with sound, "
                                         "the paper's plots (Fig. 11, 12); draws MotionClips (motion), reads the "
                                         "sound track (io)"),
    "synth": (("core", "motion", "io", "render"), "the synthetic world; builds clips (motion), writes audio and "
                                                  "npz (io), draws its clips' pose strips (render)"),
    "data": (("core", "motion", "io", "synth"), "datasets, loaders, splits, windows, conditions; reads the formats "
                                                "(io) into clips (motion), makes a missing synthetic world (synth)"),
    "encoders": (("core", "io", "data"), "condition encoders: text (CLIP BPE, words), audio front ends, "
                                         "TorchScript, adapters; reads audio and vocabularies (io), encodes data's "
                                         "Conditions (data)"),
    "tokenizers": (("core", "motion", "train", "metrics", "render", "data"),
                   "per-part VQ-VAE tokenizers, tokenizer sets, the vqvae kind; encodes clips (motion), trains as a "
                   "Task (train), scores reconstructions (metrics), draws Fig. 12 (render), loads its split (data)"),
    "evaluators": (("core", "motion", "io", "train", "metrics", "data", "encoders"),
                   "evaluator models (motion AE, text-motion, MDSC, speaker ID) and their kinds; motion features "
                   "(motion), audio (io), training (train), validation scores (metrics), splits (data), condition "
                   "encoders (encoders)"),
    "generator": (("core", "motion", "io", "train", "data", "encoders", "tokenizers", "evaluators"),
                  "the unified generator, sampling, synthesis, its kind; encodes conditions (data, encoders), decodes "
                  "tokens (tokenizers) into clips and files (motion, io), trains (train) against the motion AE "
                  "prior (evaluators)"),
    "official": (("core", "motion", "io", "tokenizers", "evaluators", "generator"),
                 "the released UDE-2 model imported: reads its YAML config and .pth files (io), maps their tensors "
                 "onto ude2's modules (tokenizers, the motion prior of evaluators, generator) on SMPL / SMPL-X "
                 "skeletons (motion)"),
    "eval": (("core", "motion", "io", "metrics", "render", "data", "tokenizers", "evaluators", "generator"),
             "the paper's tables; produces rows (generator, tokenizers) on the test split (data, io, motion), "
             "scores them (evaluators, metrics), draws Fig. 11 and videos (render)"),
    "serve": (("core", "motion", "io", "render", "data", "generator"),
              "ude2-serve's requests, jobs and server (HTTP, WebSocket): runs the generator (generator) on requests' "
              "conditions (data, io's audio), writes the jobs' files and videos (io, render), sends frames as "
              "quaternions (motion)"),
    "cli": (("core", "io", "train", "metrics", "render", "synth", "data", "encoders", "tokenizers", "evaluators",
             "generator", "official", "eval", "serve"),
            "what the programs share (experiments, the table of kinds, needs, streaming) and the five mains; "
            "reaches every folder but motion"),
}

# (file under src/, folder it may include beyond its folder's allowance, why). Delete an entry when its file moves.
PENDING = []

INCLUDE = re.compile(r'^\s*#\s*include\s+"([A-Za-z0-9_]+)/[^"]+"', re.M)
BEGIN = "<!-- layers:begin (generated by scripts/layers.py --diagram; do not edit) -->"
BEGIN_PREFIX = "<!-- layers:begin"
END = "<!-- layers:end -->"
REPO = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def shown(path):
    """A path as messages show it: relative to the working directory when under it, else absolute."""
    rel = os.path.relpath(path)
    return path if rel.startswith("..") else rel


def graph(src):
    """folders of src/, and edges: folder -> {included folder: [(file under src/, line), ...]}."""
    folders = sorted(d for d in os.listdir(src) if os.path.isdir(os.path.join(src, d)))
    edges = {}
    for folder in folders:
        edges[folder] = {}
        for root, dirs, files in os.walk(os.path.join(src, folder)):
            dirs.sort()
            for name in sorted(files):
                if not name.endswith((".h", ".cpp", ".inc")):
                    continue
                path = os.path.join(root, name)
                with open(path, encoding="utf-8") as f:
                    text = f.read()
                for m in INCLUDE.finditer(text):
                    target = m.group(1)
                    if target == folder or not os.path.isdir(os.path.join(src, target)):
                        continue
                    line = text.count("\n", 0, m.start()) + 1
                    rel = os.path.relpath(path, src).replace(os.sep, "/")
                    edges[folder].setdefault(target, []).append((rel, line))
    return folders, edges


def knots(adjacency):
    """The strongly connected components of more than one folder (Tarjan), each sorted; none in a DAG."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(n):
        index[n] = low[n] = len(index)
        stack.append(n)
        on.add(n)
        for m in sorted(adjacency.get(n, ())):
            if m not in index:
                visit(m)
                low[n] = min(low[n], low[m])
            elif m in on:
                low[n] = min(low[n], index[m])
        if low[n] == index[n]:
            component = []
            while True:
                m = stack.pop()
                on.discard(m)
                component.append(m)
                if m == n:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for n in sorted(adjacency):
        if n not in index:
            visit(n)
    return sorted(found)


def cycles(adjacency, first=()):
    """Cycles that show each knot of the graph: for every edge of `first` (e.g. the includes the table does not
    allow) inside a knot, the shortest cycle through it; for a knot without such an edge, the shortest cycle
    through its first folder. Each cycle is [a, b, ..., a]; the knot's folders come with it."""
    def path(start, goal, members):  # shortest path start -> ... -> goal inside the knot (breadth first)
        before, todo = {start: None}, [start]
        while todo:
            nxt = []
            for n in todo:
                for m in sorted(adjacency.get(n, ())):
                    if m in members and m not in before:
                        before[m] = n
                        nxt.append(m)
            todo = nxt
        if goal not in before:
            return None
        out = [goal]
        while out[-1] != start:
            out.append(before[out[-1]])
        return out[::-1]

    found = []
    for knot in knots(adjacency):
        members = set(knot)
        starts = sorted((u, v) for u, v in first if u in members and v in members) or \
            [(knot[0], m) for m in sorted(adjacency[knot[0]]) if m in members][:1]
        for u, v in starts:
            back = path(v, u, members)
            if back:
                found.append(([u] + back, knot))
    return found


def order(folders):
    """The folders lowest layer first: a topological order of ALLOWED, ties in the table's order; folders not
    in the table last (by name)."""
    names = [f for f in ALLOWED]
    index = {f: i for i, f in enumerate(names)}
    placed, result = set(), []
    while len(result) < len(names):
        ready = [f for f in names if f not in placed and all(d in placed or d not in index for d in ALLOWED[f][0])]
        if not ready:  # a cycle in the table: keep the table's order for the rest
            ready = [f for f in names if f not in placed]
        result.append(ready[0])
        placed.add(ready[0])
    return [f for f in result if f in folders or not folders] + sorted(f for f in folders if f not in index)


def reduced_edges():
    """The table's edges less those implied by a longer path (a -> c dropped when a -> b -> ... -> c exists)."""
    def reachable(start, skip):
        seen, todo = set(), [d for d in ALLOWED[start][0] if d != skip]
        while todo:
            n = todo.pop()
            if n in seen or n not in ALLOWED:
                continue
            seen.add(n)
            todo.extend(ALLOWED[n][0])
        return seen

    return [(f, d) for f in ALLOWED for d in ALLOWED[f][0] if d not in reachable(f, d)]


def diagram():
    """The layers block of docs/architecture.md, markers included (ends with a newline)."""
    rank = {f: i for i, f in enumerate(order([]))}
    top_first = sorted(ALLOWED, key=lambda f: -rank[f])
    lines = [BEGIN, "```mermaid", "flowchart TD",
             "  %% an arrow a --> b: a may include b. Transitively reduced: an edge a --> c that a --> b --> c",
             "  %% implies is left out; the table below lists every allowed edge.",
             "  %% (TD, not BT: with arrows from includer to included, TD is what puts core at the bottom.)"]
    edges = reduced_edges()
    for f in top_first:
        if not any(f in e for e in edges):  # a folder without edges is drawn all the same
            lines.append(f"  {f}")
    for f in top_first:
        for d in sorted((d for a, d in edges if a == f), key=lambda d: -rank[d]):
            lines.append(f"  {f} --> {d}")
    lines += ["```", "", "| folder | may include | what it is |", "|---|---|---|"]
    for f in top_first:
        deps = ", ".join(f"`{d}`" for d in sorted(ALLOWED[f][0], key=lambda d: -rank[d])) or "(nothing)"
        lines.append(f"| `{f}` | {deps} | {ALLOWED[f][1]} |")
    if PENDING:
        lines += ["", "Pending exceptions (single files allowed one include more until they move; "
                  "`PENDING` in `scripts/layers.py`):", ""]
        for file, d, why in PENDING:
            lines.append(f"- `src/{file}` may include `{d}`: {why}")
    lines.append(END)
    return "\n".join(lines) + "\n"


def doc_block(text):
    """(start, end) of the layers block in the doc's text, markers included, or None."""
    start = text.find(BEGIN_PREFIX)
    if start < 0:
        return None
    start = text.rfind("\n", 0, start) + 1
    end = text.find(END, start)
    if end < 0:
        return None
    end += len(END)
    if text[end:end + 1] == "\n":
        end += 1
    return start, end


def problems_of(src, doc, folders, edges):
    problems = []
    pending = {}
    for file, d, why in PENDING:
        pending.setdefault((file, d), why)
    for f in folders:
        if f not in ALLOWED:
            problems.append(f"{shown(os.path.join(src, f))}: a folder of src/ missing from ALLOWED in scripts/layers.py; give it its "
                            "allowed includes and a one-line reason")
    for f in ALLOWED:
        if f not in folders:
            problems.append(f"scripts/layers.py: ALLOWED has {f}, which is no folder of {shown(src)}; remove it")
        for d in ALLOWED[f][0]:
            if d not in ALLOWED:
                problems.append(f"scripts/layers.py: ALLOWED lets {f} include {d}, which is not in ALLOWED")
    for f in folders:
        allowed = ALLOWED.get(f, ((), ""))[0]
        bad = sorted((file, line, d) for d, where in edges[f].items() for file, line in where
                     if d not in allowed and (file, d) not in pending)
        for file, line, d in bad:
            problems.append(f"{shown(os.path.join(src, file))}:{line}: {f} includes {d}, which the table does not "
                            f"allow ({f} may include: {', '.join(allowed) or 'nothing'})")
    for f in ALLOWED:
        if f not in folders:
            continue
        for d in ALLOWED[f][0]:
            if d not in edges[f]:
                problems.append(f"scripts/layers.py: ALLOWED lets {f} include {d}, but no file of src/{f} does: "
                                "the allowance is unused; remove it")
    for (file, d), why in pending.items():
        f = file.split("/", 1)[0]
        path = os.path.join(src, file)
        if not os.path.isfile(path):
            problems.append(f"scripts/layers.py: PENDING names src/{file}, which does not exist (moved? then "
                            "remove the entry)")
        elif d in ALLOWED.get(f, ((), ""))[0]:
            problems.append(f"scripts/layers.py: PENDING lets src/{file} include {d}, which ALLOWED already "
                            f"allows {f}; remove the entry")
        elif not any(w == file for w, _ in edges.get(f, {}).get(d, [])):
            problems.append(f"scripts/layers.py: PENDING lets src/{file} include {d}, but it does not: the "
                            "exception is unused; remove it")
    disallowed = {(f, d) for f in folders for d, where in edges[f].items()
                  if d not in ALLOWED.get(f, ((), ""))[0] and any((file, d) not in pending for file, _ in where)}
    for c, knot in cycles({f: set(edges[f]) for f in folders}, disallowed):
        steps = []
        for a, b in zip(c, c[1:]):
            file, line = edges[a][b][0]
            steps.append(f"{shown(os.path.join(src, file))}:{line} ({a} includes {b})")
        problems.append("cycle: " + " -> ".join(c) + "; " + ", ".join(steps) +
                        f" (folders in this knot: {', '.join(knot)})")
    table = {f: set(ALLOWED[f][0]) for f in ALLOWED}
    for file, d, _ in PENDING:
        table.setdefault(file.split("/", 1)[0], set()).add(d)
    for c, knot in cycles(table):
        problems.append("scripts/layers.py: the table allows a cycle: " + " -> ".join(c) +
                        f" (folders in this knot: {', '.join(knot)})")
    try:
        with open(doc, encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        problems.append(f"{shown(doc)}: cannot read it ({e.strerror})")
    else:
        span = doc_block(text)
        if span is None:
            problems.append(f"{shown(doc)}: no layers block ({BEGIN} ... {END}); put the two marker lines where "
                            "it goes and run python3 scripts/layers.py --write-diagram")
        elif text[span[0]:span[1]].rstrip("\n") != diagram().rstrip("\n"):
            problems.append(f"{shown(doc)}: the layers diagram is stale; run python3 scripts/layers.py "
                            "--write-diagram")
    return problems


def write_diagram(doc):
    with open(doc, encoding="utf-8") as f:
        text = f.read()
    span = doc_block(text)
    if span is None:
        print(f"{shown(doc)}: no layers block ({BEGIN} ... {END}); put the two marker lines where it goes first",
              file=sys.stderr)
        return 1
    new = text[:span[0]] + diagram() + text[span[1]:]
    if new == text:
        print(f"{shown(doc)}: the layers diagram is up to date")
        return 0
    tmp = doc + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(new)
    os.replace(tmp, doc)
    print(f"{shown(doc)}: the layers diagram rewritten")
    return 0


def main():
    parser = argparse.ArgumentParser(description="The include graph of src/ by folder and its table of allowed "
                                                 "includes (see the top of this file).")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true", help="exit 1 on any problem (CTest entry 'layers')")
    mode.add_argument("--diagram", action="store_true", help="print the layers block of docs/architecture.md")
    mode.add_argument("--write-diagram", action="store_true", help="rewrite that block in docs/architecture.md")
    parser.add_argument("--src", default=os.path.join(REPO, "src"), help="the source tree (default: the repo's)")
    parser.add_argument("--doc", default=os.path.join(REPO, "docs", "architecture.md"),
                        help="the document holding the layers block (default: the repo's docs/architecture.md)")
    args = parser.parse_args()
    if args.diagram:
        sys.stdout.write(diagram())
        return 0
    if args.write_diagram:
        return write_diagram(args.doc)
    if not os.path.isdir(args.src):
        print(f"{args.src}: no such folder", file=sys.stderr)
        return 1
    folders, edges = graph(args.src)
    rank = {f: i for i, f in enumerate(order(folders))}
    print("src/ by folder, lowest layer first: folder -> the folders it includes (include lines; pending: allowed only "
          "by PENDING)")
    for f in sorted(folders, key=lambda f: rank[f]):
        deps = sorted(edges[f], key=lambda d: (rank.get(d, len(rank)), d))
        pending = {(file, d) for file, d, _ in PENDING}

        def count(d):
            n = len(edges[f][d])
            k = sum((file, d) in pending for file, _ in edges[f][d])
            return f"{d} ({n}{', pending' if k == n else f', {k} pending' if k else ''})"

        print(f"  {f:<11} -> " + (", ".join(count(d) for d in deps) or "(nothing)"))
    problems = problems_of(args.src, args.doc, folders, edges)
    if problems:
        print(f"\n{len(problems)} problem(s):")
        for p in problems:
            print("  " + p)
    else:
        print(f"\nevery include is in the table ({len(PENDING)} pending exception(s)), every allowance is used, "
              "no cycles, the diagram is current")
    return 1 if args.check and problems else 0


if __name__ == "__main__":
    sys.exit(main())
