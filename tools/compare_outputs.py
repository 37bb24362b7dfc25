#!/usr/bin/env python3
"""Compare two output trees written by tools/output_hashes.sh (before and
after a change): every file must be byte-identical, except that timing
fields may differ. Those are masked, and only those: JSON keys that are
timings (*_ms, *_s, *_ms_median, wall_s, median_ms, p90_ms and lists under
timings), CSV columns named so, report.md's Wall time and Table II rows,
and the compute-time plots (miou_vs_time.*), which plot timings.

    tools/compare_outputs.py BEFORE_DIR AFTER_DIR

Prints one line per file and exits non-zero on any other difference.
"""
import csv, io, json, os, re, sys

TIMING_KEY = re.compile(r"(_ms|_s|_ms_median)$|^(median_ms|p90_ms)$")


def mask_json(v, key=""):
    if isinstance(v, dict):
        return {k: ("<t>" if TIMING_KEY.search(k) or k == "timings" else mask_json(x, k)) for k, x in v.items()}
    if isinstance(v, list):
        return [mask_json(x, key) for x in v]
    return v


def mask_csv(text):
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        return rows
    keep = [i for i, h in enumerate(rows[0]) if not TIMING_KEY.search(h)]
    if rows[0][:1] == ["step"]:
        # table_ii.csv: every fractional number is a timing (sample counts
        # are integers).
        return [[re.sub(r"^\d+\.\d+$", "<t>", c) for c in r] for r in rows]
    return [[r[i] for i in keep if i < len(r)] for r in rows]


def mask_report(text):
    out, in_table_ii = [], False
    for line in text.splitlines():
        if line.startswith("## "):
            in_table_ii = line.startswith("## Table II")
        if in_table_ii or "Wall time" in line:
            line = re.sub(r"\d+(\.\d+)?", "<n>", line)
        out.append(line)
    return out


def files(root):
    for d, _, fs in os.walk(root):
        for f in fs:
            p = os.path.join(d, f)
            yield os.path.relpath(p, root)


def main(a, b):
    fa, fb = set(files(a)), set(files(b))
    bad = 0
    for rel in sorted(fa ^ fb):
        print(f"ONLY IN {'BEFORE' if rel in fa else 'AFTER'}: {rel}")
        bad += 1
    same = masked = 0
    for rel in sorted(fa & fb):
        x = open(os.path.join(a, rel), "rb").read()
        y = open(os.path.join(b, rel), "rb").read()
        if x == y:
            same += 1
            continue
        name = os.path.basename(rel)
        ok = False
        if name.startswith("miou_vs_time."):
            ok = True
        elif name.endswith(".json"):
            ok = mask_json(json.loads(x)) == mask_json(json.loads(y))
        elif name.endswith(".csv"):
            ok = mask_csv(x.decode()) == mask_csv(y.decode())
        elif name == "report.md":
            ok = mask_report(x.decode()) == mask_report(y.decode())
        if ok:
            masked += 1
            print(f"timings only: {rel}")
        else:
            bad += 1
            print(f"DIFFERS: {rel}")
    print(f"{same} files byte-identical, {masked} differ in timing fields only, {bad} differ otherwise")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
