"""The crash-safe run store: how a run is written (`RunStore`), read (`load`) and laid out.

    store = RunStore.create(out_dir, config, scene, scene_meta)
    with store.raw_writer(0) as raw:
        raw.write("/biotac/frame", t_host_s, {"seq": 0, "t_device_s": 0.0, "counts": [...]})
    store.save_episode(0, plan=..., target=..., entropy=..., samples=..., checkpoint=...,
                       alignment=..., metrics=...)
    store.write_summary({...}); store.close()

    store, last = RunStore.resume(out_dir)     # continue with episode last + 1
    run = load(out_dir)                         # run.episodes, run.metrics, run.raw(k), ...

The directory format (readable without hapctl) is described in docs/run-format.md.
"""

from hapctl.runs._fs import StoreWriteError
from hapctl.runs.load import Episode, Run, load
from hapctl.runs.raw import KNOWN_TOPICS, RawFileInfo, RawWriter, read_raw
from hapctl.runs.store import FORMAT_VERSION, RunStore, StoreSettings

__all__ = [
    "FORMAT_VERSION",
    "KNOWN_TOPICS",
    "Episode",
    "RawFileInfo",
    "RawWriter",
    "Run",
    "RunStore",
    "StoreSettings",
    "StoreWriteError",
    "load",
    "read_raw",
]
