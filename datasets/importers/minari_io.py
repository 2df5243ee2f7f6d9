"""Export a demo file as a Minari dataset (Farama's offline-RL format), and import one back.

The export is written with Minari's own API (`create_dataset_from_buffers`), so
`minari.load_dataset(dataset_id)` reads it. Per episode: `observations` (N+1 rows; for Atari
84x84 uint8 grey frames stored raw, `jpeg_encoding=False`, so lossless), `actions`, `rewards`
(raw, unclipped game points), `terminations`, `truncations`, and `infos["lives"]` (N+1 rows:
dqfd does not record lives at reset, so row 0 repeats row 1). The episode's seed is Minari's
episode `seed` when it is known (not for imported data). dqfd's other episode fields (source,
end_reason, meta, start_time, duration_s, speed, seed) are episode metadata `dqfd_*`, and the
file's `EnvSettings` is the dataset metadata key `dqfd_settings`, so an import restores them.

`env_spec` names an entry point here, `make_minari_env`, with the settings as its one keyword:
`dataset.recover_environment()` then rebuilds the environment factory's env (the dqfd package
must be installed). Minari's default `eval_env` (the same spec) applies.

The dataset is built in a temporary folder in the datasets root and moved into place at the end,
so a failed export leaves no partial dataset behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from datasets.env import EnvSettings, make_env, settings_for
from datasets.episode import end_reason_of
from datasets.format import EPISODE_ATTRS, Episode, EpisodeAttr, record_fields, record_value
from datasets.importers.common import (
    FLOAT32_MAX,
    UNKNOWN_SEED,
    ImportFormatError,
    imported_line,
    write_atomically,
)
from datasets.reader import DemoFile
from datasets.validate import validate

SOURCE = "import:minari"
ENTRY_POINT = "datasets.importers.minari_io:make_minari_env"
PREFIX = "dqfd_"  # of the episode metadata that carries an episode's attributes
STAGING = ".dqfd-export-"  # an export is built in <root>/.dqfd-export-<pid>-<random>/


def _minari() -> Any:
    try:
        import minari
    except ImportError:
        raise ImportFormatError(
            "the minari package is not installed (pip install 'dqfd[minari]')"
        ) from None
    return minari


def make_minari_env(settings: str, **_: Any) -> Any:
    """Gymnasium entry point: the environment factory's env for settings given as JSON."""
    return make_env(EnvSettings.from_json(settings))


def datasets_root(root: str | os.PathLike | None) -> Path:
    """Where Minari keeps datasets: `root`, else $MINARI_DATASETS_PATH, else ~/.minari/datasets;
    always absolute (Minari joins a relative root onto paths that already hold it)."""
    if root is None:
        env = os.environ.get("MINARI_DATASETS_PATH")
        root = env if env else Path.home() / ".minari" / "datasets"
    return Path(root).expanduser().absolute()


def _data_file(root: Path, dataset_id: str) -> Path:
    """Where Minari keeps a dataset's episodes."""
    return root / dataset_id / "data" / "main_data.hdf5"


@contextlib.contextmanager
def _minari_root(root: Path) -> Iterator[None]:
    """Point Minari at `root` for the duration (it reads MINARI_DATASETS_PATH on each call)."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def check_dataset_id(dataset_id: str) -> tuple[str | None, str, int]:
    """(namespace, name, version) of a Minari dataset id such as `dqfd/breakout-human-v0`."""
    from minari.dataset.minari_dataset import parse_dataset_id

    try:  # an id without -v<N> fails inside parse_dataset_id with a TypeError
        return parse_dataset_id(dataset_id)
    except (ValueError, TypeError):
        raise ImportFormatError(
            f"dataset id {dataset_id!r} is not of the form namespace/name-v<version> "
            "(e.g. dqfd/breakout-human-v0)"
        ) from None


def _env_spec(settings: EnvSettings) -> Any:
    from gymnasium.envs.registration import EnvSpec

    name = settings.display_name.replace("-", "").replace("/", "")
    return EnvSpec(
        id=f"dqfd/{name}-v0", entry_point=ENTRY_POINT, kwargs={"settings": settings.to_json()}
    )


def _description(demos: DemoFile, path: Path) -> str:
    s = demos.settings
    sources = sorted({e.source for e in demos.episodes})
    if s.kind == "atari":
        obs = (
            f"{s.frame_size}x{s.frame_size} uint8 greyscale frames (max over the last two of "
            f"{s.frame_skip} emulator frames, single frames: stack them yourself)"
        )
    else:
        obs = "vector observations (float32)"
    return (
        f"{s.display_name} demonstrations exported by dqfd from {path.name}: "
        f"{len(demos)} episodes, {demos.num_transitions} steps, sources {', '.join(sources)}. "
        f"Observations are {obs}; actions are the {len(s.action_names)}-action set; rewards are "
        f"raw game points (dqfd trains on sign(r)*log(1+|r|)). Environment settings: "
        f"{s.to_json()}."
    )


def export_minari(
    path: str | os.PathLike,
    dataset_id: str,
    root: str | os.PathLike | None = None,
    author: str | None = None,
    author_email: str | None = None,
    description: str | None = None,
    code_permalink: str | None = None,
    on_episode: Callable[[int, int], None] | None = None,
) -> Path:
    """Write the demo file `path` as the Minari dataset `dataset_id` under the datasets root;
    returns the dataset's folder. Refuses an id that already exists."""
    minari = _minari()
    from minari.data_collector.episode_buffer import EpisodeBuffer

    namespace, _, _ = check_dataset_id(dataset_id)
    root = datasets_root(root)
    target = root / dataset_id
    if target.exists():
        raise ImportFormatError(f"{target}: a Minari dataset {dataset_id} already exists")
    path = Path(path)
    report = validate(path, frames=True)  # only a file `dqfd inspect` accepts (frames read)
    if not report.ok:
        n = len(report.errors) - 1
        more = f" and {n} more problem{'s' * (n != 1)}" if n else ""
        raise ImportFormatError(f"{report.errors[0]}{more}; not exporting an invalid file")
    with DemoFile(path) as demos:
        if not demos.episodes:
            raise ImportFormatError(f"{path}: no episodes to export")
        settings = demos.settings
        env = make_env(settings)
        obs_space, act_space = env.observation_space, env.action_space
        env.close()
        root.mkdir(parents=True, exist_ok=True)
        from datasets.preflight import remove_stale

        remove_stale(root, STAGING)  # what exports killed by SIGKILL left
        staging = Path(tempfile.mkdtemp(prefix=f"{STAGING}{os.getpid()}-", dir=root))
        try:
            with _minari_root(staging), warnings.catch_warnings():
                warnings.simplefilter("ignore")  # Minari warns about every metadata left unset
                dataset = None
                for i in range(len(demos)):
                    ep = demos.load(i)
                    info = demos.episodes[i]
                    lives = np.concatenate([ep.lives[:1], ep.lives]).astype(np.int32)
                    buffer = EpisodeBuffer(
                        id=i,
                        seed=int(ep.seed) if ep.seed >= 0 else None,
                        observations=np.asarray(ep.observations, obs_space.dtype),
                        actions=np.asarray(ep.actions, np.int64),
                        rewards=np.asarray(ep.rewards, np.float64),
                        terminations=np.asarray(ep.terminations, bool),
                        truncations=np.asarray(ep.truncations, bool),
                        infos={"lives": lives},
                    )
                    if dataset is None:
                        dataset = minari.create_dataset_from_buffers(
                            dataset_id,
                            [buffer],
                            env=_env_spec(settings),
                            algorithm_name=", ".join(sorted({e.source for e in demos.episodes})),
                            author=author,
                            author_email=author_email,
                            code_permalink=code_permalink,
                            observation_space=obs_space,
                            action_space=act_space,
                            description=description or _description(demos, path),
                            requirements=["dqfd", "ale-py>=0.10", "gymnasium>=1.0"],
                            jpeg_encoding=False,
                        )
                        dataset.storage.update_metadata(
                            {"dqfd_settings": settings.to_json(), "dqfd_source_file": path.name}
                        )
                    else:
                        dataset.storage.update_episodes([buffer])
                    dataset.storage.update_episode_metadata([_episode_attrs(ep)], [i])
                    if on_episode is not None:
                        on_episode(i, info.length)
            target.parent.mkdir(parents=True, exist_ok=True)
            if namespace is not None:
                with _minari_root(root):
                    from minari.namespace import create_namespace, list_local_namespaces

                    if namespace not in list_local_namespaces():
                        create_namespace(namespace, description="Datasets exported by dqfd")
            os.replace(staging / dataset_id, target)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    return target


def _episode_attrs(ep: Episode) -> dict[str, Any]:
    """An episode's own attributes (EPISODE_ATTRS of origin "episode") as Minari episode
    metadata `dqfd_<name>`, stored as the demo file stores them."""
    return {f"{PREFIX}{a.name}": a.encode(record_value(ep, a)) for a in _carried()}


def _carried() -> tuple[EpisodeAttr, ...]:
    """The attributes an `Episode` carries (the others come from its columns or the file)."""
    return tuple(a for a in EPISODE_ATTRS if a.origin == "episode")


def _settings_of(metadata: dict[str, Any], game: str | None, dataset_id: str) -> EnvSettings:
    own = _own_settings(metadata)
    if game is not None:
        kind_settings = settings_for(game)
        if own is not None and (own.kind, own.game) != (kind_settings.kind, kind_settings.game):
            raise ImportFormatError(
                f"{dataset_id}: --game {game} names {kind_settings.display_name}, but the dataset "
                f"is of {own.display_name} (--game is for datasets that do not say their game)"
            )
        return settings_for(game, noop_max=0) if kind_settings.kind == "atari" else kind_settings
    if own is not None:
        return own
    raise ImportFormatError(
        f"{dataset_id}: not exported by dqfd and its environment ({_env_id(metadata) or 'none'}) "
        "is not one this tool knows; pass --game"
    )


def _env_id(metadata: dict[str, Any]) -> str | None:
    """The gymnasium id in a dataset's env_spec, if it has one."""
    spec = metadata.get("env_spec")
    try:
        return json.loads(spec).get("id") if isinstance(spec, str) else None
    except (ValueError, AttributeError):
        return None


def _own_settings(metadata: dict[str, Any]) -> EnvSettings | None:
    """The settings a dataset states: a dqfd export's, else those of its gymnasium env id."""
    if "dqfd_settings" in metadata:
        return EnvSettings.from_json(str(metadata["dqfd_settings"]))
    env_id = _env_id(metadata)
    if env_id:
        try:
            return settings_for(env_id)
        except ValueError:
            pass
    return None


def read_minari(
    dataset_id: str, root: str | os.PathLike | None = None, game: str | None = None
) -> tuple[EnvSettings, Iterator[Episode]]:
    """Settings and the episodes (built lazily) of a local Minari dataset.

    Settings come from `--game` when given (Atari: the import settings, noop_max 0), else from
    a dqfd export's metadata, else from the dataset's gymnasium env id."""
    minari = _minari()
    check_dataset_id(dataset_id)
    root = datasets_root(root)
    data_file = _data_file(root, dataset_id)
    with _minari_root(root):
        try:
            dataset = minari.load_dataset(dataset_id)
        except (FileNotFoundError, ValueError) as e:
            raise ImportFormatError(f"{dataset_id}: {e}") from None
        except (OSError, KeyError, RuntimeError) as e:  # h5py: a truncated or damaged file
            raise ImportFormatError(
                f"{dataset_id}: {data_file} cannot be read (truncated or damaged?): "
                f"{str(e).splitlines()[0]}"
            ) from None
    metadata = dataset.storage.metadata
    settings = _settings_of(metadata, game, dataset_id)
    import gymnasium as gym

    act_space = dataset.action_space
    if not isinstance(act_space, gym.spaces.Discrete):
        raise ImportFormatError(f"{dataset_id}: action space {act_space} is not discrete")
    env = make_env(settings)
    want_obs, n_actions = env.observation_space, int(env.action_space.n)
    env.close()
    if int(act_space.n) > n_actions:
        raise ImportFormatError(
            f"{dataset_id}: {int(act_space.n)} actions, {settings.display_name} has {n_actions}"
        )
    obs_space = dataset.observation_space
    if settings.kind == "atari" and getattr(obs_space, "dtype", None) != np.uint8:
        raise ImportFormatError(
            f"{dataset_id}: observations are {getattr(obs_space, 'dtype', obs_space)}, "
            "Atari frames must be uint8"
        )
    if getattr(obs_space, "shape", None) != want_obs.shape:
        raise ImportFormatError(
            f"{dataset_id}: observations are {getattr(obs_space, 'shape', obs_space)}, "
            f"{settings.display_name} gives {want_obs.shape}"
        )
    ids = list(dataset.episode_indices)
    try:
        episode_meta = list(dataset.storage.get_episode_metadata(ids))
    except (OSError, KeyError, RuntimeError) as e:
        raise ImportFormatError(
            f"{dataset_id}: {data_file} cannot be read (truncated or damaged?): "
            f"{str(e).splitlines()[0]}"
        ) from None

    def episodes() -> Iterator[Episode]:
        where = f"{dataset_id} ({data_file})"
        stream = zip(ids, episode_meta, dataset.iterate_episodes(ids), strict=True)
        while True:
            try:
                i, attrs, data = next(stream)
            except StopIteration:
                return
            except (OSError, KeyError, RuntimeError, ValueError) as e:
                raise ImportFormatError(
                    f"{where}: cannot be read (truncated or damaged?): {str(e).splitlines()[0]}"
                ) from None
            yield _episode_from(dataset_id, where, int(i), attrs, data, want_obs.dtype,
                                settings.game)  # fmt: skip

    return settings, episodes()


def _episode_from(
    dataset_id: str, dataset: str, i: int, attrs: dict[str, Any], data: Any, obs_dtype: np.dtype,
    game: str,
) -> Episode:
    """One Minari episode as dqfd's; `dataset` names the dataset and its file in errors."""
    where = f"{dataset} episode {i}"
    n = len(data.actions)
    rewards = np.asarray(data.rewards, np.float64)
    bad = ~np.isfinite(rewards) | (np.abs(rewards) > FLOAT32_MAX)
    if bad.any():
        t = int(np.flatnonzero(bad)[0])
        raise ImportFormatError(
            f"{where}: rewards: {int(bad.sum())} NaN, infinite or beyond float32 (first at step "
            f"{t}: {rewards[t]})"
        )
    obs = np.asarray(data.observations)
    if len(obs) != n + 1:
        raise ImportFormatError(
            f"{where}: {len(obs)} observations for {n} actions, expected {n + 1}"
        )
    infos = data.infos or {}
    lives = np.asarray(infos.get("lives", np.zeros(n)), np.int32)
    if len(lives) == n + 1:
        lives = lives[1:]
    if len(lives) != n:
        raise ImportFormatError(f"{where}: infos['lives'] has {len(lives)} rows for {n} steps")
    terminations = np.asarray(data.terminations, bool)
    truncations = np.asarray(data.truncations, bool)
    end_reason = str(attrs.get(f"{PREFIX}end_reason", ""))
    if not end_reason:
        ended = terminations[-1] or truncations[-1]
        end_reason = end_reason_of(terminations[-1], truncations[-1], game) if ended else "player"
    if not (terminations[-1] or truncations[-1]):
        truncations = truncations.copy()
        truncations[-1] = True  # the dataset stopped mid-game: the player's end, as dqfd marks it
    values = {a.name: a.value_in(attrs, f"{PREFIX}{a.name}") for a in _carried()}
    seed = attrs.get(f"{PREFIX}seed", attrs.get("seed"))  # else Minari's own
    meta = dict(values["meta"], minari_dataset=dataset_id, minari_episode=i)
    if f"{PREFIX}source" in attrs:
        meta["original_source"] = values["source"]
    values.update(
        seed=int(seed) if seed is not None else UNKNOWN_SEED,
        source=SOURCE,
        end_reason=end_reason,
        meta=meta,
    )
    if f"{PREFIX}duration_s" not in attrs:
        values["duration_s"] = n * 4 / 60  # the emulated time at 4 frames a step
    return Episode(
        observations=obs.astype(obs_dtype, copy=False),
        actions=np.asarray(data.actions, np.int32),
        rewards=rewards.astype(np.float32),
        terminations=terminations,
        truncations=truncations,
        lives=lives,
        **record_fields(Episode, values),
    )


def import_minari(
    dataset_id: str,
    out: str | os.PathLike,
    root: str | os.PathLike | None = None,
    game: str | None = None,
    on_episode: Callable[[int, Episode], None] | None = None,
) -> list[int]:
    """Import a local Minari dataset into the demo file `out` (created, or appended to)."""
    settings, episodes = read_minari(dataset_id, root, game)
    return write_atomically(out, settings, episodes, on_episode)


def run_import(
    dataset_id: str,
    out: str,
    root: str | None = None,
    game: str | None = None,
    on_episode: Callable[[int, Episode], None] | None = None,
) -> str:
    """`dqfd import minari`: `out` refused first, naming --out (before the dataset is read),
    then `import_minari`; the line that sums it up."""
    from datasets.preflight import refuse_output

    refuse_output("--out", out)
    return imported_line(out, import_minari(dataset_id, out, root, game, on_episode))
