"""`clothgen dataset --executor ray`: the run as N shards on a Ray cluster (a local one by default), one task per
shard (`num_gpus=1` when the cluster has GPUs), then `merge`. Ray restarts a shard whose worker died or was killed
(`max_retries`); the retry resumes from the shard's .partial cache, so a lost worker costs only the poses it had in
flight. The output folder must be visible to every node (a shared file system on a real cluster).

Why Ray: it schedules tasks on GPUs and CPUs across machines, restarts failed ones, and runs the same code on a
laptop and on a cluster; a hand-made scheduler would rebuild exactly that."""

from __future__ import annotations

import dataclasses
import os
import sys
import time

from pipeline.config import Config
from pipeline.errors import UserError

# Fault injection for the tests: "SHARD:POSES" makes shard SHARD's first attempt kill its own process (as a lost
# node would) once POSES poses are written; the retry then has to resume.
KILL_ENV = "CLOTHGEN_RAY_KILL_AFTER"


def _shard_task(cfg: Config, i: int, n: int, knn_file: str | None, progress) -> str:
    """One shard, in a Ray worker: settle it (resuming its .partial), return its cache path."""
    from pipeline.dataset.run import run_dataset

    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, shard=f"{i}/{n}"),
                              output=dataclasses.replace(cfg.output, usd=False))
    kill = os.environ.get(KILL_ENV, "")
    marker = os.path.join(cfg.output.dir, f".killed-shard-{i}")
    written = [0]

    def on_poses(k: int) -> None:
        progress.add.remote(i, k)
        written[0] += k
        if kill and kill.split(":")[0] == str(i) and written[0] >= int(kill.split(":")[1]) \
                and not os.path.exists(marker):
            open(marker, "w").close()
            os._exit(1)  # no clean-up: as a killed worker or a lost node

    with open(os.devnull, "w") as quiet:
        summary = run_dataset(cfg, knn_file, show_progress=False, out=quiet, on_poses=on_poses)
    return summary["outputs"][0]


def run_on_ray(cfg: Config, shards: int = 0, knn_file: str | None = None, address: str | None = None,
               retries: int = 3, show_progress: bool = True, out=None) -> dict:
    """Settle the dataset as `shards` Ray tasks (0: one per GPU of the cluster, or per CPU without GPUs) and merge
    them into <output.dir>/<output.name>.h5 (+ USD)."""
    try:
        import ray
    except ImportError as exc:
        raise UserError("--executor ray needs Ray: pip install -e '.[ray]'") from exc
    from pipeline.dataset.merge import merge_shards
    from pipeline.dataset.run import plan_run, write_usd_caches
    from pipeline.dataset.summary import format_summary, summarize_status
    from pipeline.progress import progress_bar

    out = out or sys.stdout
    if shards < 0:
        raise UserError(f"--shards must be positive (0: automatic), got {shards}")
    plan = plan_run(cfg, knn_file)  # every input and output checked here, before a cluster is asked for anything
    total = sum(int(len(s)) for s in plan.sets.values())
    t0 = time.perf_counter()
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        gpus = int(ray.cluster_resources().get("GPU", 0))
        if gpus == 0 and plan.device.startswith("cuda"):
            raise UserError("run.device is CUDA but the Ray cluster has no GPU")
        shards = shards or gpus or max(1, int(ray.cluster_resources().get("CPU", 1)))

        @ray.remote(num_cpus=0)
        class Progress:
            def __init__(self):
                self.done = {}

            def add(self, shard: int, n: int) -> None:
                self.done[shard] = self.done.get(shard, 0) + n

            def total(self) -> int:
                return sum(self.done.values())

        progress = Progress.remote()
        task = ray.remote(max_retries=retries, retry_exceptions=False,
                          num_gpus=1 if gpus else 0, num_cpus=0 if gpus else 1)(_shard_task)
        refs = [task.remote(cfg, i, shards, knn_file, progress) for i in range(shards)]
        print(f"clothgen dataset on Ray ({'address ' + address if address else 'local'}): {total} poses in "
              f"{shards} shards, {gpus} GPU(s) in the cluster", file=out)
        pending = list(refs)
        with progress_bar(total=total, desc="settle (all shards)", enabled=show_progress) as bar:
            seen = 0
            while pending:
                _, pending = ray.wait(pending, timeout=2.0, num_returns=len(pending))
                now = ray.get(progress.total.remote())
                bar.update(max(0, min(now, total) - seen))
                seen = max(seen, min(now, total))
        try:
            paths = ray.get(refs)
        except ray.exceptions.RayTaskError as exc:
            cause = exc.cause if isinstance(getattr(exc, "cause", None), UserError) else None
            raise UserError(str(cause) if cause else f"a shard failed: {exc}") from exc
        except ray.exceptions.WorkerCrashedError as exc:
            raise UserError(f"a shard's worker died {retries + 1} times; the .partial caches in "
                            f"{cfg.output.dir} are kept: run the same command again to resume") from exc
    finally:
        if started_here:
            ray.shutdown()
    h5 = os.path.join(cfg.output.dir, cfg.output.name + ".h5")
    merge_shards(paths, h5)
    outputs = [h5]
    if cfg.output.usd:
        outputs += write_usd_caches(h5, os.path.join(cfg.output.dir, cfg.output.name + ".usdc"), show_progress)
    summary = summarize_status(h5)
    summary["outputs"] = outputs
    summary["wall_s"] = time.perf_counter() - t0
    print(format_summary(summary), file=out)
    return summary
