#!/usr/bin/env python3
"""Cross-checks every container the deployment files start against the binaries' actual flags.

For each container of deploy/docker-compose.yml and deploy/k8s/*.yaml: its command must be one
of the image's binaries; every PAPRL_* variable it sets must be one that binary reads (as its
`--help` lists: `[env: PAPRL_…]`); every `--flag` in its arguments must be one the (sub)command
accepts. The flags come from running the binaries, so a renamed flag breaks this check, not the
deployment. Usage: check-manifests.py BIN_DIR  (the folder holding paprl, paprl-env, …).
Needs PyYAML (kubernetes-validate, which .ci/run installs, brings it).
"""

import re
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
BINARIES = {"paprl", "paprl-env", "paprl-agent", "paprl-registry"}
# Read by the logging set-up, not by clap.
ALWAYS_ALLOWED = {"RUST_LOG"}


def help_text(bin_dir, argv):
    out = subprocess.run([str(bin_dir / argv[0]), *argv[1:], "--help"], capture_output=True, text=True, check=True)
    return out.stdout


def known(bin_dir, argv):
    """(env names, long flags) the command `argv` accepts."""
    text = help_text(bin_dir, argv)
    envs = set(re.findall(r"\[env: (PAPRL_[A-Z0-9_]+)", text))
    flags = set(re.findall(r"--([a-z0-9][a-z0-9-]*)", text))
    return envs, flags


def containers():
    """(file, name, command argv, env dict) of every container in the deployment files."""
    compose = yaml.safe_load((ROOT / "deploy/docker-compose.yml").read_text())
    for name, svc in compose["services"].items():
        yield "deploy/docker-compose.yml", name, list(svc["command"]), dict(svc.get("environment") or {})
    for path in sorted((ROOT / "deploy/k8s").glob("*.yaml")):
        for doc in yaml.safe_load_all(path.read_text()):
            if not doc or doc.get("kind") not in {"Deployment", "StatefulSet", "Job", "DaemonSet"}:
                continue
            for c in doc["spec"]["template"]["spec"]["containers"]:
                env = {e["name"]: e.get("value") for e in c.get("env", [])}
                argv = list(c.get("command", [])) + [str(a) for a in c.get("args", [])]
                yield str(path.relative_to(ROOT)), f'{doc["metadata"]["name"]}/{c["name"]}', argv, env


def main():
    bin_dir = Path(sys.argv[1])
    problems, checked = [], 0
    for where, name, argv, env in containers():
        checked += 1
        if not argv or argv[0] not in BINARIES:
            problems.append(f"{where} {name}: command {argv[:1]} is not one of {sorted(BINARIES)}")
            continue
        # The subcommand path: leading words that are not flags or values (`paprl experiment`).
        sub = [argv[0]]
        if argv[0] == "paprl" and len(argv) > 1 and not argv[1].startswith("-"):
            sub.append(argv[1])
        envs, flags = known(bin_dir, sub)
        for var in env:
            if var.startswith("PAPRL_") and var not in envs and var not in ALWAYS_ALLOWED:
                problems.append(f"{where} {name}: {' '.join(sub)} reads no variable {var}")
        for a in argv[len(sub):]:
            if a.startswith("--"):
                flag = a[2:].split("=", 1)[0]
                if flag not in flags:
                    problems.append(f"{where} {name}: {' '.join(sub)} has no flag --{flag}")
    for p in problems:
        print("error:", p)
    if checked == 0:
        print("error: no containers found in the deployment files")
        return 1
    print(f"checked {checked} containers' commands, variables and flags against the binaries in {bin_dir}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
