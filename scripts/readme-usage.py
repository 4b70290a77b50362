#!/usr/bin/env python3
"""The README's usage blocks, written from the programs' own `--help`.

Each block in README.md between `<!-- usage: PROGRAM [SUBCOMMAND] -->` and the end of the
```text block after it is the synopsis of that command: its arguments and every option of
its `-h`, with the default as the value where there is one, the possible values as `a|b`,
`...` after an option the program takes more than once (it is asked: given twice before
`-h`, an option that does not repeat is refused). `--check` (the default) fails if a block differs from what
the programs say; `--write` rewrites the blocks.

Usage: scripts/readme-usage.py [--check | --write] [BIN_DIR]
(BIN_DIR: where fleet-agent, fleet-aggregator and fleet-sim are built; default
$CARGO_TARGET_DIR/debug, or target/debug.)
"""

import os
import re
import subprocess
import sys

WIDTH = 100
MARK = re.compile(r"^<!-- usage: (?P<cmd>[a-z -]+?) -->$")


def help_text(bin_dir, cmd):
    argv = [os.path.join(bin_dir, cmd[0])] + cmd[1:] + ["-h"]
    try:
        out = subprocess.run(argv, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError) as e:
        sys.exit(f"cannot run {' '.join(argv)}: {e}")
    return out.stdout


def entries(text, section):
    """The entries of a section of clap's `-h` ("Arguments:" or "Options:"), each one text."""
    lines = text.splitlines()
    try:
        start = lines.index(section) + 1
    except ValueError:
        return []
    out = []
    for line in lines[start:]:
        if not line.strip() or not line.startswith(" "):
            break
        if re.match(r"^  (-\w, )?(--[\w-]+|<|\[)|^      --", line):
            out.append(line.strip())
        elif out:
            out[-1] += " " + line.strip()
    return out


def repeatable(bin_dir, cmd, name, probe):
    """Whether the option may be given more than once: clap refuses a second one otherwise.
    `probe` is the value to give it (None for a flag); a value it refuses, then 1, are tried."""
    errors = []
    for value in [probe] if probe is None else [probe, "1"]:
        argv = [os.path.join(bin_dir, cmd[0])] + cmd[1:]
        argv += ([name] if value is None else [name, value]) * 2 + ["-h"]
        out = subprocess.run(argv, capture_output=True, text=True)
        if out.returncode == 0:
            return True
        if "cannot be used multiple times" in out.stderr:
            return False
        errors.append(out.stderr.strip())
    sys.exit(f"cannot tell whether {' '.join(cmd)} {name} repeats: {errors}")


def value_of(entry, value):
    default = re.search(r"\[default: ([^\]]*)\]", entry)
    possible = re.search(r"\[possible values: ([^\]]*)\]", entry)
    if possible:
        return "|".join(v.strip() for v in possible.group(1).split(","))
    if default and re.fullmatch(r"[\w.,/:-]+", default.group(1)):
        return default.group(1)
    return value


def synopsis(bin_dir, cmd, text):
    words = []
    for entry in entries(text, "Arguments:"):
        m = re.match(r"^(<([^>]+)>|\[([^\]]+)\])(\.\.\.)?", entry)
        if not m:
            sys.exit(f"{' '.join(cmd)}: cannot read the argument {entry!r}")
        name = m.group(2) or m.group(3)
        word = name + ("..." if m.group(4) else "")
        words.append(word if m.group(2) else f"[{word}]")
    required = re.search(r"^Usage: .*$", text, re.M).group(0)
    for entry in entries(text, "Options:"):
        m = re.match(r"^(?:-\w, )?(--[\w-]+)(?: <([^>]+)>)?(\.\.\.)?", entry)
        if not m:
            continue  # a short option alone
        name, value = m.group(1), m.group(2)
        if name in ("--help", "--version"):
            continue
        shown = None if value is None else value_of(entry, value)
        word = name if value is None else f"{name} {shown}"
        probe = None if value is None else shown.split("|")[0]
        repeat = "..." if repeatable(bin_dir, cmd, name, probe) else ""
        if value is not None and re.search(rf" {re.escape(name)} <", required):
            words.append(word + repeat)
        else:
            words.append(f"[{word}]{repeat}")
    head = " ".join(cmd)
    lines, line = [], head
    for word in words:
        if len(line) + 1 + len(word) > WIDTH and line.strip():
            lines.append(line)
            line = " " * len(head) + " " + word
        else:
            line += " " + word
    lines.append(line)
    return lines


def main():
    args = sys.argv[1:]
    mode = "--check"
    if args and args[0] in ("--check", "--write"):
        mode = args.pop(0)
    target = os.environ.get("CARGO_TARGET_DIR", "target")
    bin_dir = args[0] if args else os.path.join(target, "debug")
    readme = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "README.md")
    with open(readme, encoding="utf-8") as f:
        lines = f.read().split("\n")
    out, k, differ = [], 0, []
    while k < len(lines):
        out.append(lines[k])
        m = MARK.match(lines[k])
        k += 1
        if not m:
            continue
        if k >= len(lines) or lines[k] != "```text":
            sys.exit(f"README.md line {k}: a usage mark not followed by a ```text block")
        end = lines.index("```", k + 1)
        cmd = m.group("cmd").split()
        want = synopsis(bin_dir, cmd, help_text(bin_dir, cmd))
        if lines[k + 1 : end] != want:
            differ.append(" ".join(cmd))
        out.append("```text")
        out.extend(want)
        k = end
    if mode == "--write":
        with open(readme, "w", encoding="utf-8") as f:
            f.write("\n".join(out))
    elif differ:
        sys.exit(
            "README.md's usage differs from --help for: "
            + ", ".join(differ)
            + " (scripts/readme-usage.py --write rewrites it)"
        )


if __name__ == "__main__":
    main()
