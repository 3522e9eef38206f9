"""``con-bench export-minari``: a ``con-bench generate`` dataset as a local Minari dataset.

Offline-RL users load datasets through Farama's Minari. Each trajectory becomes one Minari episode:

- ``observations`` (T+1: ``image``, ``goal``): the shard's T observations, plus the one after the last step;
- ``actions`` (T): ``behaviour_actions``, what the env was stepped with;
- ``rewards`` (T): 1.0 where the step reached the task's goal (the env's reward);
- ``terminations`` / ``truncations`` (T): never / only the last step (the trajectory's length is a cut);
- ``infos`` (T+1): ``label_action`` (the label policy's action for that observation; -1 after the last
  step), ``task_index``, and ``task_success`` / ``task_timeout`` of the step that led to it.

The episode's ``seed`` is the trajectory's train-split scene; the behaviour knobs, the label policy and
the dataset manifest's SHA-256 go in the dataset description. The observation after the last step is
not in the shard: the export replays the behaviour actions from the scene seed (the envs are
deterministic) and checks, on the way, that the replay shows the shard's images, so a corrupt shard is
caught instead of exported.

Nothing is written unless everything succeeds: the dataset is built in a temporary folder under the
Minari root (``--minari-dir``, else ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``) and moved
into place at the end. No hub, no network.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np

from con_bench.errors import InvalidInput, missing_package
from con_bench.files import no_space
from con_bench.training.datasets import DatasetError, load_trajectory, manifest_sha256, read_manifest

MINARI_ID_HELP = "namespace/name-vN, e.g. con-bench/maze-explorer-v0"


class ExportError(InvalidInput):
    """The dataset cannot be exported; nothing was written."""


def minari_root(minari_dir: str | Path | None) -> Path:
    if minari_dir is not None:
        return Path(minari_dir)
    if os.environ.get("MINARI_DATASETS_PATH"):
        return Path(os.environ["MINARI_DATASETS_PATH"])
    return Path.home() / ".minari" / "datasets"


def _replay_final_observation(env: gym.Env, seed: int, arrays: dict, where: str) -> tuple[dict, dict]:
    """Step the behaviour actions from the scene seed; the observation and info after the last step."""
    observation, info = env.reset(seed=seed)
    for t, action in enumerate(arrays["behaviour_actions"]):
        if not np.array_equal(observation["image"], arrays["images"][t]):
            raise ExportError(f"{where}: step {t} of the replay does not show the shard's image (corrupt shard?)")
        observation, _, _, _, info = env.step(int(action))
    return observation, info


def episode_buffer(env: gym.Env, record: dict, arrays: dict, index: int, where: str):
    from minari.data_collector import EpisodeBuffer

    final_observation, final_info = _replay_final_observation(env, record["seed"], arrays, where)
    t_len = len(arrays["behaviour_actions"])
    success = arrays["task_success"].astype(bool)
    timeout = arrays["task_timeout"].astype(bool)
    return EpisodeBuffer(
        id=index,
        seed=int(record["seed"]),
        observations={
            "image": np.concatenate([arrays["images"], final_observation["image"][None]]),
            "goal": np.concatenate([arrays["goals"].astype(np.int64), [int(final_observation["goal"])]]),
        },
        actions=arrays["behaviour_actions"].astype(np.int64),
        rewards=success.astype(np.float64).tolist(),
        terminations=[False] * t_len,
        truncations=[False] * (t_len - 1) + [True],
        infos={
            "label_action": np.concatenate([arrays["label_actions"].astype(np.int64), [-1]]),
            "task_index": np.concatenate([arrays["task_index"].astype(np.int64), [int(final_info["task_index"])]]),
            "task_success": np.concatenate([[False], success]),
            "task_timeout": np.concatenate([[False], timeout]),
        },
    )


def export_minari(
    data_dir: str | Path, dataset_id: str, minari_dir: str | Path | None = None, show_progress: bool = True
) -> Path:
    """Write the dataset in ``data_dir`` as Minari dataset ``dataset_id``; its folder."""
    try:
        import minari
    except ModuleNotFoundError:
        raise missing_package("export-minari", "minari with HDF5", "minari") from None
    data_dir = Path(data_dir)
    manifest, root, final = _checked_export(data_dir, dataset_id, minari_dir)
    env = gym.make(manifest["env_id"], **manifest["env_kwargs"])
    created = [p for p in (root, *root.parents) if not p.exists()]  # removed again if the export fails
    root.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".con-bench-export-", dir=root))
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(work)
    exported = False
    try:
        _write_episodes(minari, env, manifest, data_dir, dataset_id, show_progress)
        final.parent.mkdir(parents=True, exist_ok=True)
        os.replace(work / dataset_id, final)
        exported = True
    except ExportError:
        raise
    except ValueError as error:  # minari's own checks of the id and the data
        raise ExportError(f"cannot export {data_dir} as {dataset_id!r}: {error}") from None
    except OSError as error:
        if no_space(error):  # name the dataset, not the temporary files HDF5 was writing (or no file)
            raise OSError(error.errno, error.strerror, str(final)) from error
        raise
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
        shutil.rmtree(work, ignore_errors=True)
        env.close()
        if not exported:
            for folder in created:  # innermost first: a refused export leaves no folder behind
                if folder.is_dir() and not any(folder.iterdir()):
                    folder.rmdir()
    return final


def _checked_export(data_dir: Path, dataset_id: str, minari_dir: str | Path | None) -> tuple[dict, Path, Path]:
    """The dataset's manifest, the Minari root and the export's folder, once every check has passed
    (before anything is written)."""
    try:
        manifest = read_manifest(data_dir)
    except DatasetError as error:
        raise ExportError(str(error)) from None
    if not manifest["trajectories"]:
        raise ExportError(f"{data_dir} holds no trajectories")
    from minari.dataset.minari_dataset import parse_dataset_id

    parts = dataset_id.split("/")
    if not dataset_id or dataset_id.startswith("/") or ".." in parts or not dataset_id.rsplit("-v", 1)[-1].isdigit():
        raise ExportError(f"dataset id {dataset_id!r} is not of the form {MINARI_ID_HELP}")
    try:
        parse_dataset_id(dataset_id)  # minari's own rule, checked before anything is written
    except ValueError:
        raise ExportError(f"dataset id {dataset_id!r} is not of the form {MINARI_ID_HELP}") from None
    root = minari_root(minari_dir)
    final = root / dataset_id
    if final.exists():
        raise ExportError(f"a Minari dataset {dataset_id!r} already exists at {final}; choose another --dataset-id")
    return manifest, root, final


def _write_episodes(minari, env, manifest: dict, data_dir: Path, dataset_id: str, show_progress: bool) -> None:
    """Each trajectory as one Minari episode, into the dataset under MINARI_DATASETS_PATH."""
    from con_bench.progress import progress_bar

    dataset = None
    records = manifest["trajectories"]
    bar = progress_bar(records, desc=f"exporting {dataset_id}", unit="traj", disable=not show_progress)
    for i, record in enumerate(bar):
        where = f"{data_dir / record['file']}"
        try:
            arrays = load_trajectory(data_dir, record)
        except DatasetError as error:
            raise ExportError(str(error)) from None
        buffer = episode_buffer(env, record, arrays, i, where)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # Minari's reminders of optional metadata
            if dataset is None:
                dataset = minari.create_dataset_from_buffers(
                    dataset_id,
                    [buffer],
                    env=env.spec,  # what recover_environment() makes: the env and its kwargs
                    observation_space=env.observation_space,
                    action_space=env.action_space,
                    algorithm_name=f"con-bench exploring expert (labels: {manifest['label_policy']})",
                    author="con-bench generate",
                    description=_description(manifest, data_dir),
                    data_format="hdf5",
                )
            else:
                dataset.update_dataset_from_buffer([buffer])


def _description(manifest: dict, data_dir: Path) -> str:
    knobs = "; ".join(
        f"scene {r['seed']}: keep_ratio {r['behaviour']['keep_ratio']:.3f}, noise "
        f"{r['behaviour']['noise_start']:.3f}->{r['behaviour']['noise_end']:.3f}"
        for r in manifest["trajectories"][:8]
    )
    return (
        f"con-bench {manifest['env_id']} cross-episode CON trajectories (train split), {manifest['traj_len']} steps "
        f"each: behaviour = the noisy exploring expert, infos['label_action'] = the {manifest['label_policy']} "
        f"label policy. Source manifest SHA-256 {manifest_sha256(data_dir)}. Behaviour knobs (first 8): {knobs}."
    )
