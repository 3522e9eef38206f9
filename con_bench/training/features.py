"""``con-bench encode``: a dataset's frames encoded once by a frozen pretrained backbone, so training
reads feature vectors instead of decoding and encoding pixels at every step.

A feature folder belongs to one dataset and one encoder. ``manifest.json`` records both: the
dataset's manifest SHA-256 (``datasets.manifest_sha256``) and what ``FrozenBackbone.describe`` says
of the encoder (its name, its weights' SHA-256, input size and feature shape). Per trajectory,
``feat_<index>.npz`` holds

| array | shape, dtype | meaning |
|---|---|---|
| ``features`` | (U, dim) float16 | the backbone's features of the trajectory's U distinct frames |
| ``frame_index`` | (T,) int32 | which row of ``features`` step t's frame is |

Distinct frames are encoded once: a ConMaze view depends only on the pose, so a 2000-step trajectory
holds a few hundred of them; ConRoom's continuous poses rarely repeat. Each shard's record
(``feat_<index>.json``: the dataset shard's SHA-256 it was made from, its own, its frame counts) is
written beside it as soon as it is done, and shards and manifest are replaced atomically, so an
interrupted run resumes with the same command and loses at most the trajectory in progress. A
folder made for another dataset or encoder is refused with a message naming which differs.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

import con_bench
from con_bench.errors import InvalidInput
from con_bench.files import (
    FileFormatError,
    bytes_sha256,
    check_output_folder,
    claim_output_folder,
    holding_output_folder,
    read_json,
    write_bytes_atomic,
    write_json_atomic,
)
from con_bench.models.backbone import BACKBONES, FrozenBackbone, check_backbone
from con_bench.models.encoders import encoder_for
from con_bench.training.datasets import frame_shape, load_trajectory, manifest_sha256, read_manifest

FEATURES_FORMAT = "con-bench-features"
FEATURES_FORMAT_VERSION = 1


class FeaturesError(FileFormatError):
    """A feature folder is missing, damaged, or made for another dataset or encoder; the message says which."""


@dataclass(frozen=True)
class EncodeSettings:
    data_dir: Path
    out_dir: Path
    backbone: str = BACKBONES[0]
    # The frame size the backbone sees; None: the size the reference models' CNN sees for these
    # frames (``encoders.encoder_for``: ConRoom's 394x224 become 128x73, ConMaze's 64x64 stay).
    input_size: tuple[int, int] | None = None
    device: str = "cpu"

    def __post_init__(self):
        check_backbone(self.backbone)
        if self.input_size is not None and (len(self.input_size) != 2 or min(self.input_size) < 8):
            raise InvalidInput(f"input size must be (height, width), each >= 8 pixels, got {self.input_size!r}")


def default_input_size(data_dir: Path, manifest: dict) -> tuple[int, int]:
    shape = frame_shape(data_dir, manifest["trajectories"][0])
    size = encoder_for(shape, 1, 1).input_size
    return tuple(size) if size is not None else (int(shape[0]), int(shape[1]))


def distinct_frames(images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows of ``images`` that are the first of their kind, index (T,) of each frame's row among them)."""
    first: dict[bytes, int] = {}
    index = np.empty(len(images), dtype=np.int32)
    keep = []
    for t, frame in enumerate(images):
        digest = hashlib.blake2b(frame.tobytes(), digest_size=16).digest()
        row = first.get(digest)
        if row is None:
            row = first[digest] = len(keep)
            keep.append(t)
        index[t] = row
    return np.asarray(keep, dtype=np.int64), index


def encode_trajectory(backbone: FrozenBackbone, images: np.ndarray) -> dict[str, np.ndarray]:
    keep, index = distinct_frames(images)
    features = backbone(torch.from_numpy(images[keep])).cpu().numpy()
    return {"features": features, "frame_index": index}


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # float16 features barely compress: stored, they load at disk speed
    return buffer.getvalue()


def _header(settings: EncodeSettings, data_dir: Path, backbone: FrozenBackbone) -> dict:
    return {
        "format": FEATURES_FORMAT,
        "format_version": FEATURES_FORMAT_VERSION,
        "con_bench_version": con_bench.__version__,
        "dataset_manifest_sha256": manifest_sha256(data_dir),
        "encoder": backbone.describe(),
    }


def _lock_folder(settings: EncodeSettings, *args, **kwargs) -> Path:
    return settings.out_dir


@holding_output_folder(_lock_folder)
def encode(settings: EncodeSettings, show_progress: bool = True) -> dict:
    """Write (or complete) the feature folder of a dataset; returns its manifest."""
    from con_bench.progress import progress_bar

    data_dir, out = Path(settings.data_dir), check_output_folder(settings.out_dir)
    manifest = read_manifest(data_dir)
    if not manifest["trajectories"]:
        raise FeaturesError(f"dataset {data_dir} holds no trajectories: there is nothing to encode")
    input_size = tuple(settings.input_size) if settings.input_size else default_input_size(data_dir, manifest)
    backbone = FrozenBackbone(settings.backbone, input_size, settings.device)
    header = _header(settings, data_dir, backbone)
    if (out / "manifest.json").exists():
        existing = read_json(out / "manifest.json", "feature manifest", FeaturesError)
        claim_output_folder(out / "manifest.json", existing, header, "features", ("con_bench_version",), FeaturesError)
    out.mkdir(parents=True, exist_ok=True)
    wanted = {r["index"]: r for r in manifest["trajectories"]}
    records = {}
    for index, shard in wanted.items():
        record = _read_record(out / f"feat_{index}.json")
        if record is not None and record["dataset_shard_sha256"] == shard["sha256"]:
            path = out / record["file"]
            if path.is_file() and bytes_sha256(path.read_bytes()) == record["sha256"]:
                records[index] = record
    write_json_atomic(out / "manifest.json", _manifest(header, records, len(wanted)))
    todo = [i for i in wanted if i not in records]
    frames = sum(wanted[i]["length"] for i in todo)
    bar = progress_bar(total=frames, unit="frame", desc=f"encoding {data_dir.name}", disable=not show_progress)
    try:
        for index in todo:
            shard = wanted[index]
            images = load_trajectory(data_dir, shard, ("images",))["images"]
            arrays = encode_trajectory(backbone, images)
            data = _npz_bytes(arrays)
            record = {
                "index": index,
                "file": f"feat_{index}.npz",
                "dataset_shard_sha256": shard["sha256"],
                "frames": len(images),
                "distinct_frames": len(arrays["features"]),
                "sha256": bytes_sha256(data),
            }
            write_bytes_atomic(out / record["file"], data)
            write_json_atomic(out / f"feat_{index}.json", record)
            records[index] = record
            bar.update(len(images))
    finally:
        bar.close()
        result = _manifest(header, records, len(wanted))
        write_json_atomic(out / "manifest.json", result)
    return result


def _read_record(path: Path) -> dict | None:
    try:
        record = json.loads(path.read_text())
        fields = {"file", "sha256", "dataset_shard_sha256"}
        return record if isinstance(record, dict) and fields <= set(record) else None
    except (OSError, ValueError):  # absent, torn or foreign: that trajectory is encoded again
        return None


def _manifest(header: dict, records: dict[int, dict], wanted: int) -> dict:
    return {**header, "complete": len(records) == wanted, "shards": [records[i] for i in sorted(records)]}


def read_features_manifest(directory: str | Path, data_dir: str | Path) -> dict:
    """The manifest of a complete feature folder made for the dataset at ``data_dir``; a clear error
    otherwise (missing, incomplete, another dataset's)."""
    directory, data_dir = Path(directory), Path(data_dir)
    if not (directory / "manifest.json").is_file():
        raise FeaturesError(f"{directory} is not a feature folder (no manifest.json): make it with con-bench encode")
    manifest = read_json(directory / "manifest.json", "feature manifest", FeaturesError)
    if not isinstance(manifest, dict) or manifest.get("format") != FEATURES_FORMAT:
        raise FeaturesError(f"{directory}/manifest.json is not a con-bench feature manifest (field 'format')")
    if manifest.get("format_version") != FEATURES_FORMAT_VERSION:
        raise FeaturesError(f"{directory}: unsupported feature format_version {manifest.get('format_version')!r}")
    if manifest["dataset_manifest_sha256"] != manifest_sha256(data_dir):
        raise FeaturesError(
            f"{directory} holds the features of another dataset than {data_dir} (dataset manifest SHA-256 "
            f"{manifest['dataset_manifest_sha256'][:12]}..., {data_dir}: {manifest_sha256(data_dir)[:12]}...); "
            f"encode this one with con-bench encode --data {data_dir} --out NEW_FOLDER"
        )
    if not manifest["complete"]:
        raise FeaturesError(
            f"{directory} is incomplete ({len(manifest['shards'])} trajectories encoded): run the same "
            f"con-bench encode command again to finish it"
        )
    return manifest


def load_features(directory: str | Path, record: dict) -> np.ndarray:
    """float16 (T, dim): step t's feature vector, for one trajectory of a feature folder."""
    path = Path(directory) / record["file"]
    try:
        data = path.read_bytes()
    except OSError as error:
        raise FeaturesError(f"feature shard {path} is unreadable ({error.strerror})") from None
    if bytes_sha256(data) != record["sha256"]:
        raise FeaturesError(
            f"feature shard {path} is damaged (its SHA-256 is not the manifest's): run con-bench encode again "
            "with the same --data and --out to redo it"
        )
    with np.load(io.BytesIO(data), allow_pickle=False) as arrays:
        return arrays["features"][arrays["frame_index"]]


__all__ = ["EncodeSettings", "FeaturesError", "encode", "load_features", "read_features_manifest"]
