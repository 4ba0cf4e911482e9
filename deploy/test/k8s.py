#!/usr/bin/env python3
"""Validates the Kubernetes manifests of deploy/k8s against the Kubernetes API schemas of named versions,
strictly (an unknown or misspelt field is an error), with the schemas the PyPI package
`kubernetes-validate` carries (offline):

    python3 deploy/test/k8s.py                     # versions 1.29 and 1.33
    python3 deploy/test/k8s.py --version 1.31.0    # others

Every manifest file on its own, and every kustomization (the base and any overlay below deploy/k8s)
as `kubectl kustomize` renders it. Before that, a self-check: a manifest with a misspelt field and one
with a wrong type must fail, so that a validator that accepts everything cannot pass. Exit status 1 if
any document fails; without the package it prints "skipped: ..." and exits 0 (and says so too when
kubectl is missing and the kustomizations cannot be rendered).
"""

from __future__ import annotations

import argparse
import copy
import shutil
import subprocess
import sys
from pathlib import Path

K8S = Path(__file__).resolve().parents[1] / "k8s"
VERSIONS = ["1.29.0", "1.33.0"]


def documents(text: str, yaml) -> list[dict]:
    return [d for d in yaml.safe_load_all(text) if d]


def errors(doc: dict, version: str, kv) -> list[str]:
    try:
        kv.validate(doc, version, strict=True)
    except kv.ValidationError as e:
        return [f"{e.message} at {'/'.join(str(p) for p in e.path) or '/'}"]
    except kv.SchemaNotFoundError as e:
        return [f"no schema: {e}"]
    except kv.utils.VersionNotSupportedError:
        raise SystemExit(f"k8s: Kubernetes {version} is not among kubernetes-validate's versions ({', '.join(sorted(set(kv.utils.all_versions()), key=lambda v: tuple(map(int, v.split('.')))))})")
    return []


def self_check(sample: dict, version: str, kv) -> None:
    """The validator must refuse a misspelt field and a wrong type in a real manifest."""
    bad = copy.deepcopy(sample)
    bad["spec"]["template"]["spec"]["containers"][0]["imagePullPolicyy"] = "Never"
    worse = copy.deepcopy(sample)
    worse["spec"]["replicas"] = "two"
    for what, doc in (("a misspelt field", bad), ("a string as replicas", worse)):
        if not errors(doc, version, kv):
            raise SystemExit(f"k8s: the validator accepted {what}: its checks mean nothing")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="append", help=f"Kubernetes version (default: {', '.join(VERSIONS)})")
    args = ap.parse_args()
    try:
        import kubernetes_validate as kv
        import yaml
    except ImportError as e:
        print(f"k8s manifests: skipped: {e.name} is not installed (pip install kubernetes-validate)")
        return 0
    versions = args.version or VERSIONS

    sources: list[tuple[str, str]] = []
    for path in sorted(K8S.rglob("*.yaml")):
        if path.name != "kustomization.yaml":
            sources.append((str(path.relative_to(K8S.parent)), path.read_text()))
    kustomizations = sorted(p.parent for p in K8S.rglob("kustomization.yaml"))
    if shutil.which("kubectl"):
        for d in kustomizations:
            p = subprocess.run(["kubectl", "kustomize", str(d)], capture_output=True, text=True)
            if p.returncode != 0:
                print(f"FAIL kubectl kustomize {d}: {p.stderr.strip()}")
                return 1
            sources.append((f"kustomize {d.relative_to(K8S.parent)}", p.stdout))
    else:
        print(f"k8s manifests: rendering {len(kustomizations)} kustomization(s) skipped: kubectl is not installed")

    docs = [(name, d) for name, text in sources for d in documents(text, yaml)]
    sample = next(d for _, d in docs if d.get("kind") == "Deployment")
    failed = 0
    for version in versions:
        self_check(sample, version, kv)
        for name, doc in docs:
            what = f"{name} {doc.get('kind')}/{doc.get('metadata', {}).get('name')} against {version}"
            errs = errors(doc, version, kv)
            failed += bool(errs)
            print(("FAIL " if errs else "ok   ") + what + "".join(f"\n     {e}" for e in errs))
    print(f"k8s manifests: {len(docs)} documents × {len(versions)} versions, {failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
