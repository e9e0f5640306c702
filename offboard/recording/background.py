"""A flight recorder that writes in a separate process.

The fleet's loop only appends raw frames to a byte buffer (a header and the frame's
bytes each; other records to a list, in order between the runs of frames) and, once per
planner tick (or a few times a second between ticks), queues the batch. A sender
thread pickles it into a pipe to the recorder process, so the loop never waits on the
pipe, even when the recorder falls behind and the pipe is full: the batches then wait
in memory, in order. Decoding the JSON views, building chunks, zstd compression and
the disk all happen in the recorder process, outside this process's GIL, so none of it
sits on the path from telemetry in to setpoints out. If this process dies, the
recorder process sees the pipe close and finishes the file with what it was handed;
what was still queued here (normally one tick's batch; more only while the recorder
lags on a saturated machine) is lost with it.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import struct
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from offboard.recording.writer import FlightRecorder

__all__ = ["BackgroundRecorder"]

_BATCH_FRAMES = 4096  # a backstop; batches normally go out once per planner tick
_BATCH_PERIOD_S = 0.25  # ... or at this period when no ticks run (connect, takeoff, land)
# Frames travel packed into one bytes object per run of frames (each: this header, then the
# frame): pickling hundreds of small tuples a tick held the GIL in the sender thread for
# 0.5 ms (median) to 4 ms (p99) at 100 vehicles, and the planner's thread waited for it
_FRAME_HEADER = struct.Struct("<HIq")  # (vehicle, direction) key, length, t_ns


def _can_leave_idle() -> bool:
    """Whether this process may come back from SCHED_IDLE to SCHED_OTHER: Linux lets it
    with CAP_SYS_NICE in its effective set, or an RLIMIT_NICE of 20 or more."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            caps = next((line.split()[1] for line in f if line.startswith("CapEff:")), "0")
        if int(caps, 16) & (1 << 23):  # CAP_SYS_NICE
            return True
    except (OSError, ValueError):
        pass
    try:
        import resource
        return resource.getrlimit(resource.RLIMIT_NICE)[0] >= 20
    except (ImportError, AttributeError, OSError, ValueError):
        return False


def _yield_cpu(finishing: Any) -> None:
    """Recording is not latency-critical: the tick loop and the simulator go first.

    On Linux the process takes SCHED_IDLE: a waking tick loop preempts it at once
    instead of at the end of a time slice, as under a nice value (measured at 20
    vehicles: tick p99 2.2 ms against 3.2 ms with nice 10). It runs on every idle
    cycle. On a machine with none to spare it falls behind; the sender thread then
    queues the batches in memory, so the loop is never held up. ``close`` sets
    ``finishing`` and puts the process back at normal priority (on a machine busy with
    other work an idle-class process barely runs, and the file would wait minutes); the
    flag, read again after the switch, covers a close that comes before it. A process
    that could not come back from SCHED_IDLE takes nice 10 instead, as elsewhere.
    """
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_IDLE") and _can_leave_idle():
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            if finishing.is_set():
                _finish_cpu(0)
            return
        except OSError:
            pass
    if hasattr(os, "nice"):
        os.nice(10)


def _finish_cpu(pid: int) -> None:
    """The recorder back at normal priority, to finish its file once the flight is over:
    every thread of process ``pid`` (0: this thread), since Linux keeps a policy per
    thread and the recorder's threads took SCHED_IDLE from its main thread."""
    if not (hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_OTHER")):
        return
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")] if pid else [0]
    except (OSError, ValueError):
        tids = [pid]
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:  # gone, or nice 10 (it cannot be lowered again)
            pass


def _serve(conn: Connection, finishing: Any, path: str, mission_text: str, version: str,
           name: str, live_port: int | None = None, started_ns: int | None = None,
           flush_on_log_time: bool = False) -> None:
    # Ctrl-C in a terminal signals the whole process group; the service decides when
    # recording ends (it lands the fleet first), so this process ignores it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(os, "sched_setaffinity"):  # free to run on any core, whatever the parent's pinning
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    _yield_cpu(finishing)
    rec = FlightRecorder(path, mission_text=mission_text, software_version=version,
                         mission_name=name, live_port=live_port, started_ns=started_ns,
                         flush_on_log_time=flush_on_log_time)
    rec.open()
    keys: dict[int, tuple[str, str]] = {}
    try:
        while True:
            try:
                batch = conn.recv()
            except (EOFError, OSError):
                return  # the service is gone: finish the file with what arrived
            for item in batch:  # (method, args), or (method, args, kwargs)
                if item[0] == "frames":
                    _unpack_frames(rec, keys, item[1][0])
                elif item[0] == "frame_key":
                    key, name, direction = item[1]
                    keys[key] = (name, direction)
                elif item[0] == "close":
                    return
                else:
                    getattr(rec, item[0])(*item[1], **(item[2] if len(item) > 2 else {}))
    finally:
        rec.close()
        conn.close()


def _unpack_frames(rec: FlightRecorder, keys: dict[int, tuple[str, str]], blob: bytes) -> None:
    size = _FRAME_HEADER.size
    off = 0
    while off < len(blob):
        key, n, t_ns = _FRAME_HEADER.unpack_from(blob, off)
        off += size
        name, direction = keys[key]
        rec.frame(name, direction, blob[off:off + n], t_ns)
        off += n


class BackgroundRecorder:
    """The :class:`FlightRecorder` API, served by a recorder process.

    ``started_ns`` and ``flush_on_log_time`` are the :class:`FlightRecorder`'s (values,
    not clocks: the recorder process has none of the service's).
    """

    def __init__(self, path: str | Path, mission_text: str, software_version: str,
                 mission_name: str = "", live_port: int | None = None,
                 started_ns: int | None = None, flush_on_log_time: bool = False) -> None:
        self.path = Path(path)
        self._args = (str(self.path), mission_text, software_version, mission_name,
                      live_port, started_ns, flush_on_log_time)
        self._conn: Connection | None = None
        self._proc: mp.process.BaseProcess | None = None
        self._finishing: Any = None  # an Event: close() asks the process to finish
        self._batch: list[tuple[Any, ...]] = []
        self._frames = bytearray()  # the run of frames since the batch's last item
        self._n_frames = 0  # frames in the batch
        self._frame_keys: dict[tuple[str, str], int] = {}
        self._last_send = 0.0
        self._queue: queue.SimpleQueue[list[tuple[Any, ...]] | None] = (
            queue.SimpleQueue())
        self._sender: threading.Thread | None = None
        self._sender_error: BaseException | None = None
        self._failure_reported = False

    @property
    def backlog(self) -> int:
        """Batches queued for the recorder process and not yet written into the pipe."""
        return self._queue.qsize()

    def open(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._finishing = ctx.Event()
        self._proc = ctx.Process(target=_serve, args=(child, self._finishing, *self._args),
                                 name="offboard-recorder", daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent
        self._sender = threading.Thread(target=self._pump, name="offboard-recorder-pipe",
                                        daemon=True)
        self._sender.start()
        self._last_send = time.monotonic()

    def _pump(self) -> None:
        """The sender thread: blocking pipe writes, off the fleet's loop."""
        assert self._conn is not None
        while True:
            batch = self._queue.get()
            if batch is None:
                return
            try:
                self._conn.send(batch)
            except Exception as exc:  # the recorder process is gone, or a batch won't pickle
                self._sender_error = exc
                return

    def _close_frames(self) -> None:
        """End the run of frames: it goes into the batch, in its place among the rest."""
        if self._frames:
            self._batch.append(("frames", (bytes(self._frames),)))
            self._frames.clear()

    def _send(self) -> None:
        self._close_frames()
        self._n_frames = 0
        if self._sender_error is not None:
            self._batch = []  # nowhere to go
            if not self._failure_reported:  # the fleet's loop learns of it once, and aborts;
                self._failure_reported = True  # after that, recording is off (the safe stop
                raise RuntimeError(           # must not trip over it); close() says it again
                    f"flight recorder failed: "
                    f"{type(self._sender_error).__name__}: {self._sender_error}")
            return
        if self._conn is not None and self._batch:
            batch, self._batch = self._batch, []
            self._queue.put(batch)
        self._last_send = time.monotonic()

    def _put(self, method: str, *args: Any, **kwargs: Any) -> None:
        if self._conn is None:
            raise RuntimeError("recorder is not open")
        self._close_frames()
        self._batch.append((method, args, kwargs) if kwargs else (method, args))
        if (len(self._batch) + self._n_frames >= _BATCH_FRAMES
                or time.monotonic() - self._last_send > _BATCH_PERIOD_S):
            self._send()

    def close(self) -> None:
        """Hand over what is left, let the recorder process finish the file, and wait."""
        if self._conn is None:
            return
        self._close_frames()
        self._batch.append(("close", ()))
        if self._sender_error is None:
            self._send()
        self._queue.put(None)
        assert self._sender is not None and self._proc is not None
        self._finishing.set()  # normal priority to finish (see _yield_cpu)
        if self._proc.pid is not None:
            _finish_cpu(self._proc.pid)
        while self._sender.is_alive() and self._proc.is_alive():  # a backlog drains first
            self._sender.join(timeout=1.0)
        # everything is in the pipe now; closing our end is the recorder's EOF even if
        # the close marker never got through (a failed sender)
        self._conn.close()
        self._conn = None
        self._proc.join(timeout=60)
        if self._sender_error is not None:
            raise RuntimeError(f"flight recorder failed: "
                               f"{type(self._sender_error).__name__}: {self._sender_error}")
        if self._proc.exitcode != 0:
            raise RuntimeError(f"flight recorder process failed (exit code {self._proc.exitcode})")

    def add_vehicle(self, name: str, sysid: int, compid: int, remote: str,
                    signing: bool = False) -> None:
        self._put("add_vehicle", name, sysid, compid, remote, signing)

    def frame(self, name: str, direction: str, data: bytes, t_ns: int) -> None:
        if self._conn is None:
            raise RuntimeError("recorder is not open")
        key = self._frame_keys.get((name, direction))
        if key is None:
            key = self._frame_keys[(name, direction)] = len(self._frame_keys)
            self._put("frame_key", key, name, direction)
        self._frames += _FRAME_HEADER.pack(key, len(data), t_ns)
        self._frames += data
        self._n_frames += 1
        if (self._n_frames >= _BATCH_FRAMES
                or time.monotonic() - self._last_send > _BATCH_PERIOD_S):
            self._send()

    def setpoints(self, *args: Any) -> None:
        """Setpoints of a tick, sent after the tick's latency was measured: hand over the batch."""
        self._put("setpoints", *args)
        self._send()

    def phase(self, t_ns: int, phase: str, detail: str = "") -> None:
        self._put("phase", t_ns, phase, detail)
        self._send()  # phases are rare and worth having on disk promptly

    def tick(self, t_ns: int, compute_s: float, planner: str,
             extra: dict[str, Any] | None = None) -> None:
        self._put("tick", t_ns, compute_s, planner, extra)

    def inputs(self, t_ns: int, payload: dict[str, Any]) -> None:
        self._put("inputs", t_ns, payload)

    def tracks(self, t_ns: int, payload: dict[str, Any]) -> None:
        self._put("tracks", t_ns, payload)

    def json(self, topic: str, t_ns: int, payload: Any) -> None:
        self._put("json", topic, t_ns, payload)

    def agent_message(self, sender: str, topic: str, direction: str, data: bytes,
                      t_ns: int) -> None:
        self._put("agent_message", sender, topic, direction, bytes(data), t_ns)

    def scene(self, *args: Any, **kwargs: Any) -> None:
        self._put("scene", *args, **kwargs)
