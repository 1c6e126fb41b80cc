#!/usr/bin/env python3
"""The length of every function body in C++ sources, from its signature's first line to its closing brace.

    python3 scripts/function_lengths.py [PATH ...]             the longest functions and the percentiles
    python3 scripts/function_lengths.py --max 60 src/generator  exit 1 naming each function over 60 lines

PATH: files or folders (default src/). Comments, strings, character literals and preprocessor lines are blanked first; a function is
a brace block whose head (the text since the last ';', '{' or '}') has a parameter list and is not a control
statement, directly inside a namespace or a class. Lambdas and local classes count toward the function they are
in. A heuristic, not a parser: it is right on this tree's style (one definition per head, no macros that open
braces).
"""
import argparse
import os
import re
import sys

CONTROL = re.compile(r"^\s*(if|for|while|switch|catch|do|else|try|return|case)\b")
SCOPE = re.compile(r"\b(namespace|class|struct|union|enum)\b[^()]*$")


def blank(text):
    """Comments, string and char literals replaced by spaces (newlines kept, so line numbers hold)."""
    out, i, n = [], 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            out.append(" " * (j - i))
            i = j
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            j = n if j < 0 else j + 2
            out.append(re.sub(r"[^\n]", " ", text[i:j]))
            i = j
        elif text.startswith('R"', i) and (i == 0 or not (text[i - 1].isalnum() or text[i - 1] == "_")):
            m = re.match(r'R"([^(]*)\(', text[i:])
            end = text.find(")" + m.group(1) + '"', i) if m else -1
            j = n if end < 0 else end + len(m.group(1)) + 2
            out.append(re.sub(r"[^\n]", " ", text[i:j]))
            i = j
        elif c in "\"'":
            j = i + 1
            while j < n and text[j] != c and text[j] != "\n":
                j += 2 if text[j] == "\\" else 1
            out.append(c + " " * (j - i - 1) + c)
            i = j + 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def functions(path):
    """(name, first line, last line) of every function body in one file."""
    text = blank(open(path, encoding="utf-8").read())
    text = re.sub(r"(?m)^[ \t]*#.*$", lambda m: " " * len(m.group(0)), text)  # preprocessor lines
    found, stack, head_start = [], [], 0
    for i, c in enumerate(text):
        if c in ";{}":
            if c == "{":
                head = text[head_start:i]
                in_scope = all(kind == "scope" for kind, _, _ in stack)
                is_function = (in_scope and "(" in head and not CONTROL.match(head) and not SCOPE.search(head)
                               and not re.search(r"=\s*$", head))
                if is_function:
                    sig = head.strip()
                    name = re.findall(r"([~A-Za-z_][A-Za-z0-9_:<>~]*|operator\S+)\s*\(", sig.split(")")[0] + ")")
                    first = text.count("\n", 0, head_start + len(head) - len(head.lstrip())) + 1
                    stack.append(("function", name[0] if name else "?", first))
                elif SCOPE.search(head) and in_scope:
                    stack.append(("scope", "", 0))
                else:
                    stack.append(("block", "", 0))
            elif c == "}" and stack:
                kind, name, first = stack.pop()
                if kind == "function":
                    found.append((name, first, text.count("\n", 0, i) + 1))
            head_start = i + 1
    return found


def sources(paths):
    for p in paths:
        if os.path.isfile(p):
            yield p
            continue
        for root, _, files in os.walk(p):
            for f in sorted(files):
                if f.endswith((".h", ".cpp", ".inc")):
                    yield os.path.join(root, f)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="*", default=["src"])
    ap.add_argument("--max", type=int, default=0, help="exit 1 naming every function longer than this")
    ap.add_argument("--top", type=int, default=10, help="how many of the longest to list")
    args = ap.parse_args()
    rows = []
    for path in sources(args.paths):
        for name, first, last in functions(path):
            rows.append((last - first + 1, f"{os.path.relpath(path)}:{first}", name))
    if not rows:
        print("no functions found")
        return 1
    lengths = sorted(r[0] for r in rows)
    pick = lambda q: lengths[min(len(lengths) - 1, int(q * len(lengths)))]
    print(f"{len(rows)} functions: median {pick(0.5)} lines, p95 {pick(0.95)}, longest {lengths[-1]}")
    for n, where, name in sorted(rows, reverse=True)[: args.top]:
        print(f"  {n:4d}  {name}  {where}")
    if args.max:
        over = [r for r in rows if r[0] > args.max]
        for n, where, name in sorted(over, reverse=True):
            print(f"{where}: {name} is {n} lines, over {args.max}")
        return 1 if over else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
