"""Export a run folder's finished work into a few bounded files, and import it elsewhere.

A GPU machine here lives for minutes and returns at most 8 files of 16 MiB, so a long job is a
chain of short calls.  :func:`export_run` packs a ``run_all`` output folder -- stage records
(``stage.json`` / ``done.json``), the newest checkpoint of each stage (of a finished stage the model
parameters only: nothing resumes a finished stage, and its optimiser moments are two thirds of its size),
metrics, evaluation counts and reports -- into
``<name>.part00.tgz``, ``<name>.part01.tgz``, ... (one gzip'd tar stream cut into parts of at most
``part_bytes``), plus ``<name>.manifest.json`` (the parts' sizes and SHA-256, the files inside and
the run's stage records).  The demo shards are left out: they are regenerated from their seeds by
the next call (the demos stage keeps its record, so nothing downstream is redone).

:func:`import_run` checks the manifest (every part present, sizes and hashes equal: a missing or
truncated part is a ``TransferError`` naming the file), refuses a destination that already holds
stage folders (nothing finished is overwritten), and unpacks.  Whether the imported folder fits
the run config (settings, policy variant, checkpoint layout) is then checked by ``run_all``'s
plan, which names the differing fields.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import tarfile
from pathlib import Path
from typing import Optional

from .jsonio import write_json_atomic

FORMAT = "eventvla-run-export/1"
PART_BYTES = 15 * 2 ** 20  # under the 16 MiB a device call returns per file
MAX_PARTS = 6  # + the manifest and a log: the 8 files a device call returns
STAGE_RECORDS = ("stage.json", "done.json")


class TransferError(ValueError):
    """An export that cannot be written (too large) or read (missing, truncated, foreign)."""


def _excluded(rel: Path) -> bool:
    """Demo shards (regenerated from seeds; a ``demos`` folder anywhere, so a folder of several runs
    exports too), temporary and lock files stay behind."""
    parts = rel.parts
    if "demos" in parts[:-1] and rel.name not in STAGE_RECORDS:
        return True
    return any(p.endswith(".lock") or ".tmp" in p for p in parts)


def _older_checkpoint(rel: Path, latest: dict) -> bool:
    """A file of a ``checkpoints/<step>/`` folder other than that folder's newest step (only the newest is
    needed to continue a stage or to evaluate it)."""
    parts = rel.parts
    for i, p in enumerate(parts[:-1]):
        if p == "checkpoints" and i + 1 < len(parts) - 1 and parts[i + 1].isdigit():
            return int(parts[i + 1]) != latest[Path(*parts[:i + 1])]
    return False


def run_files(run_dir) -> list[Path]:
    """Relative paths of the files :func:`export_run` packs (sorted): all but the demo shards, temporary
    files and every checkpoint step but the newest of each ``checkpoints`` folder."""
    root = Path(run_dir)
    latest: dict = {}
    for d in root.rglob("checkpoints"):
        if d.is_dir():
            steps = [int(c.name) for c in d.iterdir() if c.is_dir() and c.name.isdigit()]
            if steps:
                latest[d.relative_to(root)] = max(steps)
    out = []
    for p in sorted(root.rglob("*")):
        if p.is_file() and not p.is_symlink():
            rel = p.relative_to(root)
            if not _excluded(rel) and not _older_checkpoint(rel, latest):
                out.append(rel)
    return out


def done_stage_checkpoints(root, files) -> list[Path]:
    """The ``checkpoints`` folders (relative to ``root``) among ``files`` that belong to a finished stage: the
    nearest folder above one that holds a ``stage.json`` also holds its ``done.json`` (a stage's own
    ``checkpoints`` and nested ones such as ``train_*/init/checkpoints``)."""
    root = Path(root)
    dirs = {Path(*r.parts[:r.parts.index("checkpoints") + 1]) for r in files if "checkpoints" in r.parts[:-1]}
    out = []
    for d in sorted(dirs):
        for anc in d.parents:
            if (root / anc / "stage.json").is_file():
                if (root / anc / "done.json").is_file():
                    out.append(d)
                break
    return out


def _under(rel: Path, folder: Path) -> bool:
    return rel.parts[:len(folder.parts)] == folder.parts


def _slim_sources(root: Path, files: list, tmp: Path) -> tuple[dict, list]:
    """``({relative path: file to pack}, [slimmed checkpoints folders])``: every file of ``files`` from ``root``,
    but each finished stage's checkpoint re-saved under ``tmp`` with the parameters only
    (:func:`_params_only_checkpoint`; one that holds them only already, e.g. imported from an earlier export,
    is packed as it is).  Folders that are hard links of one another (variants sharing a stage,
    ``run_all --reuse``) are re-saved once and linked, so the export packs them once."""
    from ..train.checkpoint import params_only, read_meta

    sources = {rel: root / rel for rel in files}
    slimmed, made = [], {}
    for d in done_stage_checkpoints(root, files):
        mine = sorted(r for r in sources if _under(r, d))
        if not mine:
            continue
        if params_only(read_meta(root / d)):
            slimmed.append(str(d))
            continue
        st = os.stat(root / mine[0])
        key = (st.st_dev, st.st_ino)
        dst = tmp / d
        if key in made:  # the same checkpoint, reached through another variant's hard links
            for f in sorted(made[key].rglob("*")):
                if f.is_file():
                    (dst / f.relative_to(made[key])).parent.mkdir(parents=True, exist_ok=True)
                    os.link(f, dst / f.relative_to(made[key]))
        else:
            _params_only_checkpoint(root / d, dst)
            made[key] = dst
        for r in mine:
            del sources[r]
        for f in sorted(dst.rglob("*")):
            if f.is_file():
                sources[f.relative_to(tmp)] = f
        slimmed.append(str(d))
    return sources, slimmed


def export_run(run_dir, out_dir, name: Optional[str] = None, *, part_bytes: int = PART_BYTES,
               max_parts: int = MAX_PARTS, params_only_done: bool = True) -> dict:
    """Pack ``run_dir`` (module doc) into ``out_dir``; returns the manifest (also written as JSON).

    params_only_done: each finished stage's checkpoint goes with the model parameters only (``run_dir`` itself
    is not changed; the manifest's ``params_only`` lists those folders); False packs every newest checkpoint
    as it is.  Raises :class:`TransferError` if the packed run needs more than ``max_parts`` parts."""
    import tempfile

    root = Path(run_dir)
    if not root.is_dir():
        raise TransferError(f"{root}: no run folder to export")
    name = name or root.name
    buf = io.BytesIO()
    with tempfile.TemporaryDirectory() as tmp:
        files = run_files(root)
        if params_only_done:
            sources, slimmed = _slim_sources(root, files, Path(tmp))
        else:
            sources, slimmed = {rel: root / rel for rel in files}, []
        files = sorted(sources)
        with tarfile.open(fileobj=buf, mode="w:gz", compresslevel=6) as tar:
            for rel in files:
                tar.add(sources[rel], arcname=str(rel), recursive=False)
    data = buf.getvalue()
    n = max(1, -(-len(data) // part_bytes))
    if n > max_parts:
        raise TransferError(f"{root}: the export is {len(data) / 2 ** 20:.1f} MiB, more than {max_parts} parts of "
                            f"{part_bytes / 2 ** 20:.1f} MiB; keep fewer checkpoints (TrainConfig.keep) or a smaller model")
    os.makedirs(out_dir, exist_ok=True)
    parts = []
    for i in range(n):
        chunk = data[i * part_bytes:(i + 1) * part_bytes]
        fn = f"{name}.part{i:02d}.tgz"
        with open(os.path.join(out_dir, fn), "wb") as f:
            f.write(chunk)
        parts.append({"file": fn, "bytes": len(chunk), "sha256": hashlib.sha256(chunk).hexdigest()})
    stages = {}
    for rel in files:
        if rel.name == "done.json" and len(rel.parts) == 2:
            stages[rel.parts[0]] = "done"
        elif rel.name == "stage.json" and len(rel.parts) == 2:
            stages.setdefault(rel.parts[0], "started")
    manifest = {"format": FORMAT, "name": name, "parts": parts, "files": [str(r) for r in files],
                "stages": stages, "total_bytes": len(data), "params_only": slimmed}
    write_json_atomic(os.path.join(out_dir, f"{name}.manifest.json"), manifest)
    return manifest


def read_manifest(path) -> dict:
    """The manifest at ``path`` (a ``*.manifest.json``), checked for its format."""
    try:
        with open(path) as f:
            man = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise TransferError(f"{path}: not a readable export manifest ({e})") from e
    if not isinstance(man, dict) or man.get("format") != FORMAT:
        raise TransferError(f"{path}: not an export of this version (format {man.get('format') if isinstance(man, dict) else None!r}, "
                            f"expected {FORMAT!r})")
    return man


def import_run(manifest_path, run_dir) -> dict:
    """Unpack the export described by ``manifest_path`` into ``run_dir`` (module doc); returns the manifest."""
    man = read_manifest(manifest_path)
    base = os.path.dirname(os.path.abspath(manifest_path))
    chunks = []
    for p in man["parts"]:
        fp = os.path.join(base, p["file"])
        if not os.path.isfile(fp):
            raise TransferError(f"{fp}: part of the export {manifest_path} is missing")
        with open(fp, "rb") as f:
            chunk = f.read()
        if len(chunk) != p["bytes"] or hashlib.sha256(chunk).hexdigest() != p["sha256"]:
            raise TransferError(f"{fp}: truncated or altered ({len(chunk)} bytes, expected {p['bytes']} with "
                                f"sha256 {p['sha256'][:12]}...)")
        chunks.append(chunk)
    root = Path(run_dir)
    clash = [f for f in man["files"] if Path(f).name in STAGE_RECORDS and (root / f).exists()]
    if clash:
        raise TransferError(f"{root} already holds stage folders ({clash[0]}, ...); import into a new folder "
                            "(nothing was overwritten)")
    root.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(b"".join(chunks)), mode="r:gz") as tar:
        members = tar.getmembers()
        seen = set()
        for m in members:
            dest = (root / m.name).resolve()
            # files, and hard links to a file packed before them (variants sharing a stage: run_all --reuse)
            ok = m.isfile() or (m.islnk() and m.linkname in seen)
            if not ok or root.resolve() not in dest.parents:
                raise TransferError(f"{manifest_path}: unexpected entry {m.name!r} in the export")
            seen.add(m.name)
        tar.extractall(root, members=members, filter="data")
    return man


RELEASE_DROP = ("eval", "latency", "results")  # redone by whoever evaluates a release


def _params_only_checkpoint(src_ckpts: Path, dst_ckpts: Path, released: bool = False) -> int:
    """Re-save the newest checkpoint of ``src_ckpts`` with the model parameters only (no optimiser state,
    no RNG; ``params/...`` and ``rest/...`` leaves), same step and side-car meta (``released``: plus
    ``released_from``); returns the step."""
    import numpy as np

    from ..train.checkpoint import Checkpointer, read_leaves
    from ..train.loop import existing_steps

    if not existing_steps(src_ckpts):
        raise TransferError(f"{src_ckpts}: no checkpoint to release")
    side, _, leaves = read_leaves(src_ckpts)
    step = int(side["step"])
    tree = {p: np.asarray(x) for p, x in leaves.items() if p.split("/", 1)[0] in ("params", "rest")}
    if not tree:
        raise TransferError(f"{src_ckpts}: step {step} holds no model parameters")
    out = Checkpointer(dst_ckpts, keep=1)
    try:
        meta = dict(side.get("meta") or {})
        if released:
            meta["released_from"] = str(src_ckpts)
        out.save(tree, step=step, meta=meta, force=True)
        out.wait()
    finally:
        out.close()
    return step


def read_release(path) -> dict:
    """The manifest of a release (:func:`release_run`), checked: an ordinary export or a foreign file is a
    :class:`TransferError` naming it."""
    man = read_manifest(path)
    ra = man.get("run_all")
    if not isinstance(ra, dict) or not isinstance(ra.get("config"), str) or not isinstance(ra.get("sets"), list):
        raise TransferError(f"{path}: not a release of trained policies (no run_all config); make one with "
                            "`python -m eventvla_jax.pipeline.transfer release`")
    return man


def release_sets(man: dict) -> list:
    """The ``--set`` items that rebuild a release's stage settings (``run_all --from``): its recorded ones, led by
    ``run.collisions=<the model its demos were made on>`` unless they name it (``run_all.collisions``; a
    release made before the coarse collision model became the default records none and was ``full``)."""
    sets = list(man["run_all"]["sets"])
    if any(str(s).split("=", 1)[0].strip() in ("run.collisions", "collisions") for s in sets):
        return sets
    return [f"run.collisions={man['run_all'].get('collisions', 'full')}"] + sets


def release_run(run_dir, out_dir, name: str, *, config: str, sets=(), note: str = "") -> dict:
    """Pack the *trained policies* of a finished ``run_all`` folder for others to evaluate: every stage's record
    (so the stages count as done), each ``train_*`` stage's metrics and its final checkpoint re-saved with the
    parameters only (a few MB for the tiny policy), no demos, no stage-1/2 checkpoints and no evaluation
    (``eval``, ``latency`` and ``results`` are redone by whoever evaluates it).  The manifest records the
    ``run_all`` config and ``--set`` overrides the run was made with, so ``run_all --from MANIFEST`` rebuilds the
    same stage settings.  Returns the manifest."""
    import shutil
    import tempfile

    root = Path(run_dir)
    if not root.is_dir():
        raise TransferError(f"{root}: no run folder to release")
    trained = sorted(d.name for d in root.iterdir() if d.is_dir() and d.name.startswith("train_"))
    undone = [t for t in trained if not (root / t / "done.json").is_file()]
    if not trained or undone:
        raise TransferError(f"{root}: a release needs finished train_* stages (unfinished: {undone or 'none found'})")
    with tempfile.TemporaryDirectory() as tmp:
        stage = Path(tmp) / name
        for rel in run_files(root):
            top = rel.parts[0]
            if top in RELEASE_DROP or len(rel.parts) < 2:
                continue
            keep = rel.name in STAGE_RECORDS or (top in trained and len(rel.parts) == 2)
            if keep:
                (stage / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(root / rel, stage / rel)
        for t in trained:
            _params_only_checkpoint(root / t / "checkpoints", stage / t / "checkpoints", released=True)
        man = export_run(stage, out_dir, name, params_only_done=False)  # already params only
    demos = root / "demos" / "stage.json"
    env_rec = (json.loads(demos.read_text()).get("settings") or {}).get("env_cfg") or {} if demos.is_file() else {}
    man["run_all"] = {"config": config, "sets": list(sets), "collisions": env_rec.get("collisions", "full")}
    man["released_stages"] = trained
    man["note"] = note
    write_json_atomic(os.path.join(out_dir, f"{name}.manifest.json"), man)
    return man


__all__ = ["done_stage_checkpoints", "export_run", "release_sets", "import_run", "read_manifest", "read_release", "release_run", "run_files", "TransferError", "PART_BYTES",
           "MAX_PARTS"]


def main(argv=None) -> int:
    """``python -m eventvla_jax.pipeline.transfer export RUN_DIR OUT_DIR [NAME]`` |
    ``... import MANIFEST RUN_DIR`` | ``... release RUN_DIR OUT_DIR NAME --config C [--set ...]``."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m eventvla_jax.pipeline.transfer", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export", help="pack RUN_DIR into OUT_DIR")
    e.add_argument("run_dir")
    e.add_argument("out_dir")
    e.add_argument("name", nargs="?", default=None)
    i = sub.add_parser("import", help="unpack MANIFEST into RUN_DIR")
    i.add_argument("manifest")
    i.add_argument("run_dir")
    r = sub.add_parser("release", help="pack RUN_DIR's trained policies (params only) for run_all --from")
    r.add_argument("run_dir")
    r.add_argument("out_dir")
    r.add_argument("name")
    r.add_argument("--config", required=True, help="the run_all --config the run was made with")
    r.add_argument("--set", action="append", default=[], dest="sets", help="a --set override it was made with")
    r.add_argument("--note", default="", help="provenance: card, date, commit, command")
    a = ap.parse_args(argv)
    try:
        if a.cmd == "release":
            man = release_run(a.run_dir, a.out_dir, a.name, config=a.config, sets=a.sets, note=a.note)
            print(f"released {', '.join(man['released_stages'])} of {a.run_dir}: {len(man['files'])} files, "
                  f"{man['total_bytes'] / 2 ** 20:.1f} MiB in {a.out_dir}")
        elif a.cmd == "export":
            man = export_run(a.run_dir, a.out_dir, a.name)
            print(f"exported {len(man['files'])} files of {a.run_dir} into {len(man['parts'])} part(s) "
                  f"({man['total_bytes'] / 2 ** 20:.1f} MiB) in {a.out_dir}")
        else:
            man = import_run(a.manifest, a.run_dir)
            print(f"imported {len(man['files'])} files into {a.run_dir}")
    except TransferError as err:
        print(f"transfer: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
