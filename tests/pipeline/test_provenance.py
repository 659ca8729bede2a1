"""The source digest: the same for a commit's tree and the files on disk, blind to docs and caches, changed by any
source edit (tracked or not), found again by ``provenance find``; its failure paths and the report's code tag."""
import hashlib
import io
import os
import shutil
import subprocess
from contextlib import redirect_stderr, redirect_stdout

import pytest

from eventvla_jax.pipeline import main_job
from eventvla_jax.pipeline import provenance as P

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")


def _git(root, *args):
    return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=root, check=True,
                          capture_output=True, text=True).stdout.strip()


def _write(root, rel, text):
    path = os.path.join(root, rel)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write(text)


def _reference(files: dict) -> str:
    """The documented digest, written out: sorted paths, each path, NUL, SHA-256 of its bytes, newline."""
    blob = b"".join(p.encode() + b"\0" + hashlib.sha256(files[p].encode()).digest() + b"\n" for p in sorted(files))
    return hashlib.sha256(blob).hexdigest()


@pytest.fixture()
def repo(tmp_path):
    root = str(tmp_path)
    _git(root, "init", "-q")
    _write(root, "eventvla_jax/__init__.py", "")
    _write(root, "eventvla_jax/sim/env.py", "X = 1\n")
    _write(root, "experiments/run.py", "print('run')\n")
    _write(root, "pyproject.toml", "[project]\nname = 'x'\n")
    _write(root, "docs/env.md", "# env\n")
    _write(root, "experiments/device/campaigns/a.txt", "a --config tiny\n")
    _git(root, "add", "-A")
    _git(root, "commit", "-q", "-m", "first")
    return root


def test_disk_and_commit_digests_agree_and_match_the_documented_formula(repo):
    first = _git(repo, "rev-parse", "HEAD")
    files = {"eventvla_jax/__init__.py": "", "eventvla_jax/sim/env.py": "X = 1\n",
             "experiments/run.py": "print('run')\n", "pyproject.toml": "[project]\nname = 'x'\n"}
    assert P.source_digest(repo) == P.commit_digest(first, repo) == _reference(files)
    # caches, docs and campaign files are not source
    _write(repo, "eventvla_jax/__pycache__/env.cpython-312.pyc", "junk")
    _write(repo, "docs/env.md", "# changed\n")
    _write(repo, "experiments/device/campaigns/a.txt", "a --config small\n")
    assert P.source_digest(repo) == _reference(files)
    # an edit of a tracked source file, or an untracked one that would be imported, changes it
    _write(repo, "eventvla_jax/sim/env.py", "X = 2\n")
    assert P.source_digest(repo) == _reference({**files, "eventvla_jax/sim/env.py": "X = 2\n"})
    _write(repo, "eventvla_jax/sim/env.py", "X = 1\n")
    _write(repo, "eventvla_jax/extra.py", "Y = 0\n")
    assert P.source_digest(repo) == _reference({**files, "eventvla_jax/extra.py": "Y = 0\n"})
    pairs = [(k, v.encode()) for k, v in sorted(files.items())]
    assert P.digest_of(reversed(pairs)) == P.digest_of(pairs) == _reference(files)  # order-free


def test_find_names_every_commit_with_that_source(repo):
    first = _git(repo, "rev-parse", "HEAD")
    _write(repo, "docs/env.md", "# docs only\n")
    _git(repo, "commit", "-q", "-am", "docs")
    docs = _git(repo, "rev-parse", "HEAD")
    _write(repo, "eventvla_jax/sim/env.py", "X = 3\n")
    _git(repo, "commit", "-q", "-am", "code")
    code = _git(repo, "rev-parse", "HEAD")
    d_first = P.commit_digest(first, repo)
    assert P.commit_digest(docs, repo) == d_first != P.commit_digest(code, repo)
    assert P.find_commits(d_first[:P.DIGEST_CHARS], root=repo) == [docs, first]  # newest first
    assert P.find_commits(P.commit_digest(code, repo)[:8].upper(), root=repo) == [code]
    assert P.find_commits(d_first[:12], max_count=1, root=repo) == []  # only HEAD looked at


def test_bad_input_is_refused_with_a_clear_error(repo):
    for bad in ("abc", "zzzzzzzz", ""):
        with pytest.raises(ValueError, match="at least 6 hex digits"):
            P.find_commits(bad, root=repo)
    with pytest.raises(ValueError, match="max_count"):
        P.find_commits("abcdef", max_count=0, root=repo)
    with pytest.raises(ValueError, match="git ls-tree"):
        P.commit_digest("0" * 40, repo)
    err = io.StringIO()
    with redirect_stderr(err):
        assert P.main(["find", "xyz"]) == 2
    assert "at least 6 hex digits" in err.getvalue()


def test_cli_on_this_checkout():
    if not os.path.isdir(os.path.join(P.ROOT, ".git")) and not os.path.isfile(os.path.join(P.ROOT, ".git")):
        pytest.skip("not a git checkout")
    out = io.StringIO()
    with redirect_stdout(out):
        assert P.main(["digest"]) == 0
    assert out.getvalue().strip() == P.source_digest()[:P.DIGEST_CHARS]
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=P.ROOT, capture_output=True, text=True).stdout.strip()
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = P.main(["find", P.commit_digest(head)[:12], "--max-count", "1"])
    assert rc == 0 and out.getvalue().split() == [head]
    code = main_job._git_commit()
    assert code["commit"] == head and code["source"] == P.source_digest()


def test_code_tag():
    c = "a" * 40
    assert P.code_tag(None) == "?"
    assert P.code_tag({"commit": c, "dirty": False, "source": "f" * 64}) == "a" * 10
    assert P.code_tag({"commit": c, "dirty": True}) == "a" * 10 + " (uncommitted changes)"
    assert P.code_tag({"commit": c, "dirty": True, "source": "0123456789abcdef" * 4}) == \
        "a" * 10 + " (uncommitted changes; source 0123456789ab)"
