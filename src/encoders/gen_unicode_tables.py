# Generates src/encoders/unicode_tables.inc (python3 gen_unicode_tables.py > unicode_tables.inc): the code-point
# (\p{L}, \p{N}, \s of the Python `regex` module) and the one-to-one part of Python's str.lower().
import sys, regex, unicodedata
def ranges(pred):
    out = []; start = None
    for cp in range(0x110000):
        ok = pred(cp)
        if ok and start is None: start = cp
        if not ok and start is not None: out.append((start, cp - 1)); start = None
    if start is not None: out.append((start, 0x10FFFF))
    return out
L = regex.compile(r'\p{L}'); N = regex.compile(r'\p{N}'); S = regex.compile(r'\s')
def chk(rx):
    return lambda cp: (0xD800 > cp or cp > 0xDFFF) and rx.match(chr(cp)) is not None
lower = []
for cp in range(0x110000):
    if 0xD800 <= cp <= 0xDFFF: continue
    lo = chr(cp).lower()
    if lo != chr(cp) and len(lo) == 1: lower.append((cp, ord(lo)))
# Compress runs: (first, last, delta, stride)
runs = []
for cp, lo in lower:
    d = lo - cp
    if runs:
        f, l, dd, st = runs[-1]
        if dd == d and (st == 0 or cp - l == st) and cp - l in (1, 2):
            runs[-1] = (f, cp, d, cp - l); continue
    runs.append((cp, cp, d, 0))
def emit(name, rs):
    print(f"constexpr CodeRange {name}[] = {{")
    line = " "
    for a, b in rs:
        item = f" {{0x{a:X}, 0x{b:X}}},"
        if len(line) + len(item) > 118: print(line); line = " "
        line += item
    print(line); print("};")
print("// Generated from Python", sys.version.split()[0], "with the `regex` module", regex.__version__,
      "(Unicode", unicodedata.unidata_version + ") ")
print("// by src/encoders/gen_unicode_tables.py. Do not edit by hand.")
emit("kLetterRanges", ranges(chk(L)))
emit("kNumberRanges", ranges(chk(N)))
emit("kSpaceRanges", ranges(chk(S)))
# Final sigma (Python's str.lower): "cased" and "case-ignorable" as CPython's unicodedata-derived tests
# approximate them: cased = has a different lower or upper case form; case-ignorable = Mn, Me, Cf, Lm, Sk
# or a word-internal punctuation mark (Word_Break MidLetter / MidNumLet / Single_Quote).
mid = set(map(ord, "'.:\u00b7\u0387\u05f4\u2018\u2019\u2024\u2027\ufe13\ufe52\ufe55\uff07\uff0e\uff1a"))
def cased(cp):
    if 0xD800 <= cp <= 0xDFFF: return False
    ch = chr(cp)
    return ch.lower() != ch or ch.upper() != ch or unicodedata.category(ch) == 'Lt'
def ignorable(cp):
    if 0xD800 <= cp <= 0xDFFF: return False
    return cp in mid or unicodedata.category(chr(cp)) in ('Mn', 'Me', 'Cf', 'Lm', 'Sk')
emit("kCasedRanges", ranges(cased))
emit("kCaseIgnorableRanges", ranges(ignorable))
print("constexpr LowerRun kLowerRuns[] = {")
line = " "
for f, l, d, st in runs:
    item = f" {{0x{f:X}, 0x{l:X}, {d}, {max(st,1)}}},"
    if len(line) + len(item) > 118: print(line); line = " "
    line += item
print(line); print("};")
