"""Which code a run's numbers come from when its checkout had uncommitted changes.

A run records ``git rev-parse HEAD`` and whether tracked files differ from it (``main_job``).  That names the
code only for a clean checkout: a device machine, for one, may carry the current working tree over an older
``.git``, so its reports read "commit X (uncommitted changes)" although the tree is a later commit's.  The
*source digest* names the code itself: a SHA-256 over the relative path and contents of every ``*.py`` file
under ``eventvla_jax/`` and ``experiments/`` and of ``pyproject.toml``, as they are on disk
(:func:`source_digest`) or as a commit holds them (:func:`commit_digest`), so a report's digest can be matched
to the commits whose code it ran:

    python -m eventvla_jax.pipeline.provenance find 1a2b3c4d5e6f [--rev main] [--max-count 200]

prints each commit on ``--rev``'s history (newest first) whose source digest starts with the given prefix.
Campaign files, docs and results are not part of the digest: they do not change what the code computes.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
from typing import Iterable, Optional

from eventvla_jax.pipeline.paths import ROOT

SOURCE_DIRS = ("eventvla_jax", "experiments")
SOURCE_FILES = ("pyproject.toml",)
DIGEST_CHARS = 12  # how many hex digits a report shows


def is_source(path: str) -> bool:
    """Whether the repository-relative POSIX ``path`` is part of the source digest."""
    if path in SOURCE_FILES:
        return True
    top = path.split("/", 1)[0]
    return top in SOURCE_DIRS and path.endswith(".py") and "/__pycache__/" not in path


def digest_of(files: Iterable[tuple[str, bytes]]) -> str:
    """The source digest (64 hex digits) of ``(relative path, contents)`` pairs, in any order."""
    h = hashlib.sha256()
    for path, data in sorted(files):
        h.update(path.encode() + b"\0" + hashlib.sha256(data).digest() + b"\n")
    return h.hexdigest()


def _disk_files(root: str):
    for top in SOURCE_DIRS:
        for dirpath, dirnames, filenames in os.walk(os.path.join(root, top)):
            dirnames[:] = sorted(d for d in dirnames if d != "__pycache__" and not d.startswith("."))
            for name in filenames:
                full = os.path.join(dirpath, name)
                rel = os.path.relpath(full, root).replace(os.sep, "/")
                if is_source(rel) and os.path.isfile(full) and not os.path.islink(full):  # as commit_digest
                    with open(full, "rb") as f:
                        yield rel, f.read()
    for rel in SOURCE_FILES:
        full = os.path.join(root, rel)
        if os.path.isfile(full) and not os.path.islink(full):
            with open(full, "rb") as f:
                yield rel, f.read()


def source_digest(root: str = ROOT) -> str:
    """The source digest of the files on disk under ``root`` (untracked source files included: they run too)."""
    return digest_of(_disk_files(root))


def code_tag(code: Optional[dict]) -> str:
    """A run's code record (``{"commit", "dirty", "source"}``, :func:`main_job._git_commit`) in words:
    ``commit``, ``commit (uncommitted changes; source DIGEST)`` (the digest where the record has one) or
    ``?`` (no record)."""
    if not code:
        return "?"
    if not code.get("dirty"):
        return code["commit"][:10]
    src = code.get("source")
    return code["commit"][:10] + (f" (uncommitted changes; source {src[:DIGEST_CHARS]})" if src
                                  else " (uncommitted changes)")


def _git(root: str, *args: str, data: Optional[bytes] = None) -> bytes:
    res = subprocess.run(["git", *args], cwd=root, input=data, capture_output=True, timeout=120)
    if res.returncode != 0:
        raise ValueError(f"git {' '.join(args[:2])} in {root}: {res.stderr.decode(errors='replace').strip()}")
    return res.stdout


def commit_digest(commit: str, root: str = ROOT) -> str:
    """The source digest of ``commit``'s tree (ValueError naming it if git does not know it)."""
    listing = _git(root, "ls-tree", "-r", "-z", commit, "--", *SOURCE_DIRS, *SOURCE_FILES).split(b"\0")
    blobs = []
    for entry in listing:
        if not entry:
            continue
        meta, path = entry.split(b"\t", 1)
        mode, kind, sha = meta.split()
        rel = path.decode()
        if kind == b"blob" and mode != b"120000" and is_source(rel):
            blobs.append((rel, sha.decode()))
    if not blobs:
        return digest_of([])
    out = _git(root, "cat-file", "--batch", data="".join(sha + "\n" for _, sha in blobs).encode())
    files, pos = [], 0
    for rel, sha in blobs:
        header_end = out.index(b"\n", pos)
        size = int(out[pos:header_end].split()[2])
        start = header_end + 1
        files.append((rel, out[start:start + size]))
        pos = start + size + 1  # the newline after each object
    return digest_of(files)


def find_commits(prefix: str, rev: str = "HEAD", max_count: int = 200, root: str = ROOT) -> list[str]:
    """The commits on ``rev``'s history (newest first, at most ``max_count`` looked at) whose source digest
    starts with ``prefix`` (ValueError for a prefix that is not hex or shorter than 6 digits)."""
    p = prefix.strip().lower()
    if len(p) < 6 or any(c not in "0123456789abcdef" for c in p):
        raise ValueError(f"digest prefix {prefix!r}: give at least 6 hex digits (a report shows {DIGEST_CHARS})")
    if max_count < 1:
        raise ValueError(f"max_count must be >= 1, got {max_count}")
    commits = _git(root, "rev-list", f"--max-count={max_count}", rev).decode().split()
    return [c for c in commits if commit_digest(c, root).startswith(p)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eventvla_jax.pipeline.provenance", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("find", help="the commits whose source digest starts with DIGEST")
    f.add_argument("digest")
    f.add_argument("--rev", default="HEAD")
    f.add_argument("--max-count", type=int, default=200)
    sub.add_parser("digest", help="the source digest of the files on disk")
    a = ap.parse_args(argv)
    if a.cmd == "digest":
        print(source_digest()[:DIGEST_CHARS])
        return 0
    try:
        hits = find_commits(a.digest, a.rev, a.max_count)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not hits:
        print(f"no commit among the last {a.max_count} of {a.rev} has source digest {a.digest}", file=sys.stderr)
        return 1
    for c in hits:
        print(c)
    return 0


if __name__ == "__main__":
    sys.exit(main())
