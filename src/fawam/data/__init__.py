"""The data layer (SPEC section 4): the multi-rate episode store and its recorder.

    write_episode(root, episode) -> Path      atomic, checksummed episode directory
    load_episode(path) -> Episode             verified; EpisodeCorruptError names the bad file
    EpisodeStore(root)                        listing, resuming, iteration that skips damaged episodes
    Recorder                                  rollout on_step hook -> episode dict
    lerobot_export / lerobot_import           the store as a LeRobot v3.0 dataset and back
"""

from fawam.data.recorder import Recorder
from fawam.data.store import (SCHEMA_VERSION, CorruptEpisodeWarning, Episode, EpisodeCorruptError,
                              EpisodeExistsError, EpisodeStore, load_episode, read_meta, verify_episode,
                              write_episode)

__all__ = ["SCHEMA_VERSION", "CorruptEpisodeWarning", "Episode", "EpisodeCorruptError", "EpisodeExistsError",
           "EpisodeStore", "Recorder", "load_episode", "read_meta", "verify_episode", "write_episode"]
