"""On-disk trial shards and the torch Dataset views over them.

Format (why: plain numpy needs no extra dependency, ``.npy`` files memory-map, so training
reads only the rows it touches, and a shard directory is renamed into place atomically,
so a crash never leaves half a shard; a zarr/HDF5 store would add a dependency and a
single file that concurrent writers and crashes can corrupt):

    DIR/dataset.json                      kind, CollectConfig, format version
    DIR/shards/<kind>-<first>-<last>/     trials first..last (inclusive, contiguous)
        meta.jsonl                        one JSON object per trial, in index order
        <array>.npy                       one stacked array per key, rows = valid trials
                                          (meta "row" gives a trial's row, -1 if invalid)

A shard is written under ``shards/.tmp-<name>-<pid>`` and renamed when complete, so
readers only ever see whole shards. Shards never overlap: re-running a collection
computes only the trial indices no shard holds. Datasets from several machines merge by
moving shard directories into one folder (:func:`merge`), which checks that the
configs agree and the index ranges are disjoint.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
MANIFEST = "dataset.json"
SHARDS = "shards"
META = "meta.jsonl"
#: Trial kinds of one pre-grasp action with observations before and after (relay-labelled):
#: kind -> (the module's action space, the meta field holding the action).
PREGRASP_ACTIONS = {"pregrasp": ("push", "displacement"), "pivot": ("pivot", "direction")}


def view_prefix(view: int) -> str:
    """Array-key prefix of a grasp trial's view ``view``: none for the first (0), whose
    keys are the trial's own, ``view<N>_`` for the further ones (CollectConfig.grasp_views)."""
    return f"view{view}_" if view else ""


class DatasetError(ValueError):
    """A dataset directory is missing, foreign, inconsistent or was collected differently."""


@dataclass(frozen=True)
class ShardInfo:
    path: Path
    kind: str
    first: int
    last: int

    @property
    def indices(self) -> range:
        return range(self.first, self.last + 1)


def shard_name(kind: str, first: int, last: int) -> str:
    return f"{kind}-{first:09d}-{last:09d}"


def _parse(path: Path) -> ShardInfo | None:
    parts = path.name.split("-")
    if len(parts) != 3 or path.name.startswith(".") or not (path / META).exists():
        return None
    try:
        return ShardInfo(path, parts[0], int(parts[1]), int(parts[2]))
    except ValueError:
        return None


def init_dataset(
    root: Path, kind: str, config: dict, defaults: dict | None = None, sim: dict | None = None
) -> None:
    """Create ``root`` for a collection, or check an existing one was made the same way.

    ``defaults``: values of config fields added after a dataset may have been written; a
    stored config without such a field counts as having its default (so a dataset from
    before the field existed resumes when the field is left at its default).
    ``sim``: the physics (SimConfig as a dict) the trials run with; a dataset recorded
    with other physics refuses to resume (one written before physics were recorded is
    accepted as it is)."""
    root.mkdir(parents=True, exist_ok=True)
    manifest = root / MANIFEST
    config = json.loads(json.dumps(config))  # tuples -> lists, as read back from disk
    sim = None if sim is None else json.loads(json.dumps(sim))
    record = {"format": FORMAT_VERSION, "kind": kind, "config": config}
    if sim is not None:
        record["sim"] = sim
    if manifest.exists():
        old = read_manifest(root)
        added = json.loads(json.dumps(defaults or {}))
        stored = {**{k: v for k, v in added.items() if k in config}, **old["config"]}
        if old["kind"] != kind or stored != config:
            raise DatasetError(
                f"{root} holds a {old['kind']} dataset collected with a different configuration; "
                "use a new --out directory (or the same options as before to resume)"
            )
        if sim is not None and old.get("sim") is not None and old["sim"] != sim:
            changed = ", ".join(f"{k} {a} != {b}" for k, a, b in _differences(old["sim"], sim)[:5])
            raise DatasetError(
                f"{root} was collected with other physics ({changed}; stored != now); "
                "use a new --out directory or the stored SimConfig to resume"
            )
        return
    tmp = manifest.with_suffix(f".tmp-{os.getpid()}")
    tmp.write_text(json.dumps(record, indent=2, sort_keys=True))
    os.replace(tmp, manifest)
    (root / SHARDS).mkdir(exist_ok=True)


def _differences(a, b, prefix: str = "") -> list[tuple[str, object, object]]:
    """Leaf paths (dotted) where two nested dicts differ, with both values."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _differences(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [(prefix.rstrip("."), a, b)]


def read_manifest(root: Path) -> dict:
    manifest = Path(root) / MANIFEST
    if not manifest.exists():
        raise DatasetError(f"{root} is not a preafford dataset (no {MANIFEST})")
    try:
        record = json.loads(manifest.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{manifest} is corrupt: {exc}") from exc
    if record.get("format") != FORMAT_VERSION:
        raise DatasetError(f"{manifest}: format {record.get('format')} != {FORMAT_VERSION}")
    return record


def list_shards(root: Path) -> list[ShardInfo]:
    d = Path(root) / SHARDS
    if not d.exists():
        return []
    shards = sorted((s for s in map(_parse, d.iterdir()) if s is not None), key=lambda s: s.first)
    for a, b in zip(shards, shards[1:], strict=False):
        if b.first <= a.last:
            raise DatasetError(f"{root}: shards {a.path.name} and {b.path.name} overlap")
    return shards


def missing_indices(root: Path, wanted: Iterable[int]) -> list[int]:
    have = set()
    for s in list_shards(root):
        have.update(s.indices)
    return [i for i in wanted if i not in have]


def contiguous_chunks(indices: list[int], size: int) -> list[list[int]]:
    """Split sorted indices into runs of consecutive integers at most ``size`` long."""
    chunks: list[list[int]] = []
    for i in sorted(indices):
        if chunks and i == chunks[-1][-1] + 1 and len(chunks[-1]) < size:
            chunks[-1].append(i)
        else:
            chunks.append([i])
    return chunks


def write_shard(root: Path, kind: str, trials: list) -> Path:
    """Write trials (objects with ``.arrays`` and ``.meta``, consecutive indices) atomically."""
    first, last = trials[0].meta["index"], trials[-1].meta["index"]
    if [t.meta["index"] for t in trials] != list(range(first, last + 1)):
        raise ValueError("a shard must hold consecutive trial indices")
    name = shard_name(kind, first, last)
    tmp = Path(root) / SHARDS / f".tmp-{name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    valid = [t for t in trials if t.meta.get("valid", False)]
    keys = sorted(valid[0].arrays) if valid else []
    for key in keys:
        np.save(tmp / f"{key}.npy", np.stack([t.arrays[key] for t in valid]))
    row = 0
    with open(tmp / META, "w") as f:
        for t in trials:
            m = dict(t.meta)
            if m.get("valid", False):
                m["row"] = row
                row += 1
            else:
                m["row"] = -1
            f.write(json.dumps(m, sort_keys=True) + "\n")
    final = Path(root) / SHARDS / name
    os.rename(tmp, final)
    return final


class Shard:
    """A shard opened read-only: metadata in memory, arrays memory-mapped on first use."""

    def __init__(self, info: ShardInfo) -> None:
        self.info = info
        self.meta = [json.loads(line) for line in (info.path / META).read_text().splitlines()]
        self._arrays: dict[str, np.ndarray] = {}

    def array(self, key: str) -> np.ndarray:
        if key not in self._arrays:
            path = self.info.path / f"{key}.npy"
            if not path.exists():
                raise DatasetError(f"{self.info.path} has no array {key!r}")
            self._arrays[key] = np.load(path, mmap_mode="r")
        return self._arrays[key]

    def keys(self) -> list[str]:
        return sorted(p.stem for p in self.info.path.glob("*.npy"))


class TrialStore:
    """All trials of one or more dataset directories of the same kind."""

    def __init__(self, roots: Path | str | Iterable[Path | str]) -> None:
        roots = [Path(roots)] if isinstance(roots, str | Path) else [Path(r) for r in roots]
        if not roots:
            raise DatasetError("no dataset directories given")
        kinds = {read_manifest(r)["kind"] for r in roots}
        if len(kinds) != 1:
            raise DatasetError(f"datasets of different kinds cannot be mixed: {sorted(kinds)}")
        self.kind = kinds.pop()
        self.roots = roots
        self.config = read_manifest(roots[0])["config"]
        self.shards = [Shard(s) for r in roots for s in list_shards(r)]
        # (shard, row) of every valid trial, in index order.
        self.rows: list[tuple[int, int]] = []
        self.meta: list[dict] = []
        for si, sh in enumerate(self.shards):
            for m in sh.meta:
                if m.get("valid") and m["row"] >= 0:
                    self.rows.append((si, m["row"]))
                    self.meta.append(m)

    def __len__(self) -> int:
        return len(self.rows)

    def all_meta(self) -> Iterator[dict]:
        for sh in self.shards:
            yield from sh.meta

    def arrays(self, i: int, keys: Iterable[str]) -> dict[str, np.ndarray]:
        si, row = self.rows[i]
        sh = self.shards[si]
        return {k: np.asarray(sh.array(k)[row]) for k in keys}


def merge(sources: list[Path], dest: Path) -> int:
    """Copy the shards of ``sources`` into ``dest`` (configs must match); returns shards copied."""
    records = [read_manifest(s) for s in sources]
    first = records[0]
    for s, r in zip(sources, records, strict=True):
        if (r["kind"], r["config"], r.get("sim")) != (
            first["kind"],
            first["config"],
            first.get("sim"),
        ):
            raise DatasetError(
                f"{s} was collected with a different configuration or physics than {sources[0]}"
            )
    init_dataset(dest, first["kind"], first["config"], sim=first.get("sim"))
    existing = list_shards(dest)
    taken = set()
    for s in existing:
        taken.update(s.indices)
    copied = 0
    for src in sources:
        for sh in list_shards(src):
            if (Path(dest) / SHARDS / sh.path.name).exists():
                continue
            if taken.intersection(sh.indices):
                raise DatasetError(f"{sh.path} overlaps trials already in {dest}")
            tmp = Path(dest) / SHARDS / f".tmp-{sh.path.name}-{os.getpid()}"
            shutil.copytree(sh.path, tmp)
            os.rename(tmp, Path(dest) / SHARDS / sh.path.name)
            taken.update(sh.indices)
            copied += 1
    list_shards(dest)  # re-check for overlaps
    return copied


def stats(roots: list[Path]) -> dict:
    """Counts per category and scene of trials (observed states), actions (the grasps of
    a state, or its one push) and outcomes, and the success share per action."""
    store = TrialStore(roots)
    out: dict = {
        "kind": store.kind,
        "trials": 0,
        "valid": 0,
        "invalid": 0,
        "errors": {},
        "by_category": {},
        "by_scene": {},
        "by_sampler": {},
    }
    outcome_key = "success" if store.kind == "grasp" else "safe"
    for m in store.all_meta():
        out["trials"] += 1
        if not m.get("valid"):
            out["invalid"] += 1
            err = m.get("error", "")[:120]
            out["errors"][err] = out["errors"].get(err, 0) + 1
            continue
        out["valid"] += 1
        # Grasp trials label several grasps of one state; a pre-grasp trial is one push.
        tried = m.get("grasps") or [m]
        hits = sum(bool(g.get(outcome_key)) for g in tried)
        for key, table in (("category", "by_category"), ("scene", "by_scene")):
            row = out[table].setdefault(m[key], {"trials": 0, "actions": 0, outcome_key: 0})
            row["trials"] += 1
            row["actions"] += len(tried)
            row[outcome_key] += hits
        for g in tried:
            # Which sampler drew each action: grasps axis, vertical, hemisphere, proposal
            # (on-policy); pushes mixture, policy, explore (on-policy; older data: mixture).
            row = out["by_sampler"].setdefault(
                g.get("sampler", "?" if store.kind == "grasp" else "mixture"),
                {"actions": 0, outcome_key: 0},
            )
            row["actions"] += 1
            row[outcome_key] += bool(g.get(outcome_key))
    actions = sum(r["actions"] for r in out["by_category"].values())
    total = sum(r[outcome_key] for r in out["by_category"].values())
    out["actions"] = actions
    out[f"{outcome_key}_share"] = total / actions if actions else 0.0
    if store.kind in PREGRASP_ACTIONS:
        metas = [m for m in store.all_meta() if m.get("valid")]
        for flag in ("fell_off", "gripper_collision", "contacted", "preset_direction"):
            out[f"{flag}_share"] = (
                sum(bool(m.get(flag)) for m in metas) / len(metas) if metas else 0.0
            )
    out["target_success_share"] = store.config.get("target_success_share")
    return out
