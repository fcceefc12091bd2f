"""Which poses a resumed run settles again: on the GPU's continuous stream only the missing ones; in fixed CPU
batches every unfinished batch whole (so its results stay those of an uninterrupted run)."""

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

import pipeline.dataset.run as dataset
from poses.poseset import PoseSet


class _Writer:
    """The part of CacheWriter that _settle_sets reads: done flags per set, set and file attributes."""

    def __init__(self, done: dict[str, np.ndarray]):
        self.done = done
        self.file = {f"sets/{n}": SimpleNamespace(attrs={}) for n in done}
        self.root: dict = {}

    def done_mask(self, name: str) -> np.ndarray:
        return self.done[name]

    def attrs(self) -> dict:
        return dict(self.root)

    def set_attrs(self, attrs: dict, group: str | None = None) -> None:
        (self.root if group is None else self.file[group].attrs).update(attrs)


def _plan_settled(monkeypatch, continuous: bool) -> tuple[list[np.ndarray], int]:
    """Settle sets 'a' (6 poses) and 'b' (3 poses) in batches of 4 with some poses already done, as a resumed run:
    the global indices handed to settle_poses, and the progress bar's starting count."""
    done = {"a": np.array([1, 0, 1, 1, 1, 1], bool), "b": np.array([1, 1, 0], bool)}
    sets = {n: PoseSet(np.tile([1.0, 0, 0, 0], (len(d), 3, 1))) for n, d in done.items()}
    handed, bars = [], []
    monkeypatch.setattr(dataset, "settle_poses",
                        lambda job, batches, workers, cont, on_done, sink: handed.extend(b[1] for b in batches))
    real_bar = dataset.progress_bar

    def bar(total, initial, desc, enabled):
        bars.append(initial)
        return real_bar(total=total, initial=initial, desc=desc, enabled=False)

    monkeypatch.setattr(dataset, "progress_bar", bar)
    plan = SimpleNamespace(batch_size=4, shard=(0, 1), continuous=continuous, workers=1)
    job = SimpleNamespace(settings=SimpleNamespace(start="transition"))
    dataset._settle_sets(_Writer(done), sets, job, plan, False, None)
    return handed, bars[0]


@dataclass
class _Job:
    """The part of SettleJob that _settle_sets reads and replaces."""

    settings: object
    start_predictor: object = None


def _phases(monkeypatch, random: int, seeds: int, repeat_index: list[int]) -> list[tuple[str, list[int]]]:
    """settle.start = "predicted": (the start each settle_poses call ran with, the global indices it was handed),
    for a random set of `random` poses, `seeds` seed poses and a repeat set of `repeat_index`'s poses; nothing done."""
    from sim.settings import SettleSettings

    sets = {"random": PoseSet(np.tile([1.0, 0, 0, 0], (random, 3, 1))),
            "repeat": PoseSet(np.tile([1.0, 0, 0, 0], (len(repeat_index), 3, 1)),
                              per_pose={"random_index": np.array(repeat_index)})}
    calls = []
    monkeypatch.setattr(dataset, "settle_poses", lambda job, batches, workers, cont, on_done, sink: calls.append(
        (job.settings.start, [int(i) for b in batches for i in b[1]])))
    monkeypatch.setattr(dataset, "fit_start_predictor", lambda writer, random, seeds: SimpleNamespace(poses=seeds))
    job = _Job(SettleSettings(start="predicted", predict_from=seeds))
    plan = SimpleNamespace(batch_size=4, shard=(0, 1), continuous=False, workers=1)
    dataset._settle_sets(_Writer({n: np.zeros(len(p), bool) for n, p in sets.items()}), sets, job, plan, False,
                         None)
    return calls


def test_a_predicted_run_settles_the_seed_first_and_the_repeat_with_the_poses_it_repeats(monkeypatch):
    """The seed poses (the random set's first `predict_from`) go first, by the transition; everything else after,
    from the prediction. The repeat set (global 0-1: the smaller set comes first) repeats predicted poses (random
    rows 4-5) and goes with them; in a run no larger than its seed it repeats seed poses and goes with the seed.
    Fails if a seed pose took the prediction, or a repeat took another path than the poses it repeats."""
    calls = _phases(monkeypatch, random=6, seeds=4, repeat_index=[5, 4])
    assert calls == [("transition", [2, 3, 4, 5]), ("predicted", [0, 1, 6, 7])]
    calls = _phases(monkeypatch, random=4, seeds=4, repeat_index=[1, 0])
    assert calls == [("transition", [0, 1, 2, 3, 4, 5])]


def test_a_resumed_stream_settles_only_the_poses_not_yet_written(monkeypatch):
    """Set order is smallest first: 'b' holds global 0-2, 'a' 3-8. Undone: b[2] -> 2, a[1] -> 4. The old code
    handed over every pose of each unfinished batch (0-2 and 3-6), settling five finished poses again: on an H100
    a resumed 5000-pose run spent 250 s re-settling the poses it already had and added 7 new ones."""
    handed, initial = _plan_settled(monkeypatch, continuous=True)
    assert np.concatenate(handed).tolist() == [2, 4]
    assert initial == 7  # every written pose counts as done from the start


def test_fixed_batches_rerun_each_unfinished_batch_whole(monkeypatch):
    """CPU: batch a[0:4] (one pose missing) and b[0:3] run again whole; a[4:6] is complete and skipped. The bar
    starts at the poses of the skipped batches only, so it ends at the total, not past it."""
    handed, initial = _plan_settled(monkeypatch, continuous=False)
    assert [h.tolist() for h in handed] == [[0, 1, 2], [3, 4, 5, 6]]
    assert initial == 2
