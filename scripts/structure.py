#!/usr/bin/env python3
"""Structure figures of the tree (issue 26): CLI lines, files over 500 lines before their tests, module
import circles per crate, string literals that name milestones or stop reasons.

    python3 scripts/structure.py [REPO]
"""
import os, re, sys, subprocess
root = sys.argv[1] if len(sys.argv) > 1 else "."
os.chdir(root)
def files(ext):
    out = subprocess.check_output(["git", "ls-files", "-co", "--exclude-standard", f"*.{ext}"], text=True).split()
    return [f for f in out if os.path.exists(f)]
def code_lines(f):
    text = open(f, errors="replace").read().split("\n")
    if f.endswith(".rs"):
        for i, l in enumerate(text):
            if l.startswith("#[cfg(test)]"):
                return i
    return len(text)
rs = [f for f in files("rs") if not f.startswith(("tests/", "fuzz/", "target/")) and not f.endswith("/tests.rs")]
# deploy/test/ holds the container fault tests.
py = [f for f in files("py") if "_pb2" not in f and "/tests/" not in f and "/test/" not in f and not f.startswith("tests/")]
cli = sum(len(open(f).read().split("\n")) - 1 for f in rs if f.startswith(("cli/src/", "src/")))
print("cli lines (cli/src + src):", cli)
long = sorted(((code_lines(f), f) for f in rs + py), reverse=True)
print("files over 500 lines (before their tests):", [(f, n) for n, f in long if n > 500])
# module import circles per crate
crates = sorted({f.split("/src/")[0] for f in rs if "/src/" in f})
circles = []
for c in crates:
    mods = {}
    for f in rs:
        if f.startswith(c + "/src/"):
            rel = f[len(c) + 5:]
            top = rel.split("/")[0].removesuffix(".rs")
            if top in ("lib", "main"):
                continue
            text = open(f).read()
            text = text.split("#[cfg(test)]")[0]
            text = "\n".join(l for l in text.split("\n") if not l.lstrip().startswith("//"))
            deps = set(re.findall(r"crate::([a-z_0-9]+)", text)) | set(re.findall(r"use crate::\{([a-z_0-9]+)", text)) - {top}
            mods.setdefault(top, set()).update(deps)
    # cycles: pairs and longer via DFS
    def reach(a, b, seen):
        for d in mods.get(a, ()):
            if d == b:
                return True
            if d not in seen and d in mods:
                seen.add(d)
                if reach(d, b, seen):
                    return True
        return False
    for m in mods:
        for d in mods[m]:
            if d in mods and m < d and reach(d, m, {d}):
                circles.append(f"{c}: {m} <-> {d}")
print("module import circles:", circles)
lit = subprocess.run(["git", "grep", "-nE", r'"(converged|discriminated|qualified|time_limit|shutdown|error)"', "--", "*.rs"],
                     capture_output=True, text=True).stdout.split("\n")
lit = [l for l in lit if l and not l.startswith(("tests/", "fuzz/")) and "milestone.rs" not in l and "summary.rs" not in l and "run.rs" not in l]
print("string literals naming milestones/stop reasons outside their enum files:", len(lit))
for l in lit[:40]:
    print("   ", l[:160])
