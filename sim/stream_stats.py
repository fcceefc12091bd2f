"""Where a settle stream's time goes: frames run, how full the worlds were, and the GPU's share of the wall time.

A pose's cost is frames x the cost of a frame, but a run's rate also depends on how many of its worlds held a pose
in each frame (the first wave's ramp and the tail leave most of them idle in a short run) and on the host's work
between frames. `wall / frames` alone mixes the three: these counters keep them apart, so a run's summary says
which to work on."""

from __future__ import annotations

import time
from dataclasses import dataclass, fields

import warp as wp


@dataclass
class StreamStats:
    frames: int = 0  # frames the stream ran (every world steps in each)
    world_frames: int = 0  # frames x worlds: what the stream could have settled
    busy_world_frames: int = 0  # the world-frames that held a pose
    wall_s: float = 0.0  # the stream's wall time, loading and harvesting included
    gpu_s: float = 0.0  # the frames' GPU time, from CUDA events around each frame (0 on the CPU)
    # the GPU clock from one frame's end to the next one's start: the work queued between frames (the refill's
    # resets, the harvest's gathers) and the GPU's idle time while the host decides (0 on the CPU)
    between_s: float = 0.0
    wake_s: float = 0.0  # of between_s: from a frame's end until the host returned from its read-back
    # the host's part of the wall time, by phase of the frame loop (on the CPU `launch` runs the frame itself;
    # on a GPU every phase but `wait` and the overlapped hand-over leaves the GPU idle)
    launch_s: float = 0.0  # the frame's launch (a CUDA graph, or every kernel of the frame)
    wait_s: float = 0.0  # waiting for the frame to finish (the first read-back)
    verdicts_s: float = 0.0  # the per-world read-backs and the state machine's verdicts
    harvest_s: float = 0.0  # finished worlds read back and handed to post-processing
    refill_s: float = 0.0  # the next poses loaded into the finished worlds
    handover_s: float = 0.0  # on_frame: the cache writes (during the next frame when overlapped)
    # building the settler: the batched model, its contact buffers, the solver (host work that grows with the worlds:
    # a run's start-up on the GPU as well), once per settler
    build_s: float = 0.0

    PHASES = ("launch", "wait", "verdicts", "harvest", "refill", "handover")

    def __add__(self, other: StreamStats | None) -> StreamStats:
        if other is None:
            return self
        return StreamStats(*(getattr(self, f.name) + getattr(other, f.name) for f in fields(self)))

    @property
    def occupancy(self) -> float:
        """The share of world-frames that held a pose (1: no world ever idle)."""
        return self.busy_world_frames / self.world_frames if self.world_frames else float("nan")

    def as_attrs(self) -> dict[str, float]:
        return {f"stream_{k}": v for k, v in vars(self).items()}

    @staticmethod
    def from_attrs(attrs: dict) -> StreamStats | None:
        """The stats a cache recorded (`as_attrs`), None where it recorded none; each as its field's type."""
        if "stream_frames" not in attrs:
            return None
        zero = StreamStats()  # a cache written before a counter existed records none of it: 0
        return StreamStats(*(type(getattr(zero, f.name))(attrs.get(f"stream_{f.name}", getattr(zero, f.name)))
                             for f in fields(zero)))

    def describe(self) -> str:
        """One line: frames, occupancy, ms a frame and the GPU's part of it."""
        if not self.frames:
            return "no frames ran"
        worlds = self.world_frames / self.frames
        ms = 1e3 * self.wall_s / self.frames
        # a cache written before session 55 has no such counters; with frames ahead the host is a frame ahead of
        # the GPU and does not time its wake-up
        wake = (f", {1e3 * self.wake_s / self.frames:.1f} ms of them before the host had the frame's read-back"
                if self.wake_s > 0 else "")
        idle = (f", of which {1e3 * self.between_s / self.frames:.1f} ms on the GPU's clock between frames{wake}"
                if self.between_s > 0 else "")
        gpu = (f" (GPU {1e3 * self.gpu_s / self.frames:.1f} ms, host and read-backs "
               f"{ms - 1e3 * self.gpu_s / self.frames:.1f} ms{idle})" if self.gpu_s > 0 else "")
        phases = {k: 1e3 * getattr(self, f"{k}_s") / self.frames for k in self.PHASES}
        host = ("; by phase (ms a frame): " + ", ".join(f"{k} {v:.1f}" for k, v in phases.items())
                if any(phases.values()) else "")
        built = f"; the settler built in {self.build_s:.1f} s" if self.build_s > 0 else ""
        return (f"{self.frames} frames over {worlds:.0f} worlds, {100 * self.occupancy:.1f} % of world-frames held "
                f"a pose; {ms:.1f} ms a frame{gpu}{host}{built}")


class PhaseClock:
    """A frame loop's host wall time by StreamStats phase: `t = lap(phase, t)` adds the time since t to the phase
    and returns now, so consecutive laps tile the loop."""

    def __init__(self) -> None:
        self.spent = dict.fromkeys(StreamStats.PHASES, 0.0)

    def lap(self, phase: str, since: float) -> float:
        now = time.perf_counter()
        self.spent[phase] += now - since
        return now

    def fields(self) -> dict[str, float]:
        """StreamStats' phase fields (launch_s, wait_s, ...)."""
        return {f"{k}_s": v for k, v in self.spent.items()}


class InterruptedStream(KeyboardInterrupt):
    """A settle stream stopped by Ctrl-C or SIGINT, with the counters of the frames it ran: a run cut short
    records no rate in its cache, but its stream line still says where its frames went."""

    def __init__(self, stats: StreamStats):
        super().__init__()
        self.stats = stats


class FrameTimer:
    """GPU time of each frame, from a pair of CUDA events around it; does nothing on the CPU. Read after the
    host has synchronised with the frame (the settle reads its verdicts back every frame), so it adds no wait."""

    def __init__(self, device):
        self.on = wp.get_device(device).is_cuda
        if self.on:
            self.stream = wp.get_stream(device)
            self.start = wp.Event(device, enable_timing=True)
            self.end = wp.Event(device, enable_timing=True)
            self.last_end = wp.Event(device, enable_timing=True)  # the previous frame's end
            self.wake = wp.Event(device, enable_timing=True)  # recorded once the host has the frame's read-back
            self.last_wake = wp.Event(device, enable_timing=True)
            self.ran = False

    def begin(self) -> None:
        if self.on:
            self.stream.record_event(self.start)

    def finish(self) -> None:
        if self.on:
            self.stream.record_event(self.end)

    def woke(self) -> None:
        """Call when the host returns from the frame's first read-back: an idle GPU records it at once, so its
        distance from the frame's end is how late the host learnt that the frame was done."""
        if self.on:
            self.stream.record_event(self.wake)

    def between(self) -> tuple[float, float]:
        """GPU seconds from the previous frame's end to this frame's start, and to the host's return from that
        frame's read-back (0, 0 for the first); call after seconds() each frame. Reading only finished events,
        it adds no wait."""
        if not self.on:
            return 0.0, 0.0
        gap = wake = 0.0
        if self.ran:
            gap = 1e-3 * wp.get_event_elapsed_time(self.last_end, self.start)
            wake = 1e-3 * wp.get_event_elapsed_time(self.last_end, self.last_wake)
        self.end, self.last_end, self.ran = self.last_end, self.end, True
        self.wake, self.last_wake = self.last_wake, self.wake
        return gap, wake

    def gap_after(self, before: FrameTimer) -> float:
        """GPU seconds from the end of the frame `before` timed to the start of this one's (frames timed by two
        timers in turn, as the settle does with frames ahead); read once both have run."""
        return 1e-3 * wp.get_event_elapsed_time(before.end, self.start) if self.on else 0.0

    def seconds(self) -> float:
        return 1e-3 * wp.get_event_elapsed_time(self.start, self.end) if self.on else 0.0
