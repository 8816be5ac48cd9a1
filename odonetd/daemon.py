"""The asyncio daemon: serial inputs -> processing core -> CAN output, with systemd integration.

asyncio lives only here and in :mod:`odonetd.io`; the processing core is synchronous. What runs:

- two :class:`~odonetd.io.serial_port.SerialInput` readers (IMU board, GNSS receiver); every chunk
  is recorded (if enabled), fed to the core, and the core's frames go to the CAN output at once
  (the time from bytes in to frame out is measured; above ``health.overrun_ms`` it is a counted
  timing overrun);
- a tick: the core's input timeouts, the CAN output's retries and reopening, and the systemd
  watchdog ping (``WATCHDOG=1`` at half of ``WatchdogSec``, see "Watchdog" below); every
  ``TICK_S`` while it has work (frames queued for the bus, a silent IMU's frames), else at the
  moment the IMU would turn silent or the next watchdog slot comes, whichever is first, and at
  least every ``IDLE_TICK_S`` (each IMU sample's frames poll the bus themselves; a wake-up costs
  more than the tick's work, docs/performance.md);
- every exception of the loop's work is counted by where it happened (``core.exceptions``,
  ``recorder.exceptions``, ``output.exceptions``, ``tick.exceptions``, ``periodic.exceptions``;
  all of them in ``loop.exceptions``), logged the first time and every 1000th, and survived: one
  message of a chunk that raises in the core does not drop the rest of the chunk nor the frames
  already made from it (:class:`~odonetd.core.ProcessingCore` ``on_error``), one frame that
  cannot be handed to the output does not drop the others, a recorder that raises does not keep
  the chunk from the core;
- every ``health.metrics_period_s`` the metrics file; every ``recorder.flush_period_s`` the
  recorder's write + fsync, by a thread of its own with its own timer, so that a loop busy with
  a long chunk does not hold back the recording of what was read before it (a flush scheduled by
  the loop waits for the loop twice: for its timer and for the worker's result); every
  ``persistence.save_period_s`` the state file
  (taken on the loop, written and fsync'ed in a worker thread, so a slow disk never delays a frame);
  with ``speed.label_store.enabled``, every second the label store's full chunks (compensated
  samples + the filter's GNSS-aided speed, for ``tools/odonet_finetune.py``), in a worker thread;
- start-up: the config is already validated; the model is loaded and verified (a missing or
  mismatched model refuses the start: exit 1, one line); the saved state is loaded (a corrupt
  one is ignored with a message); the CAN output is opened (a missing interface is retried, not
  fatal); the inputs are opened; ``READY=1`` once the model is loaded and both inputs are open,
  or after ``READY_WAIT_S`` with a STATUS naming the input still missing (the box then runs
  degraded rather than not at all); a READY=1 that could not be sent is sent again every
  ``READY_RETRY_S`` (counted ``notify.ready_failed``); before the loop starts, the heap is
  settled (:func:`settle_heap`);
- SIGTERM / SIGINT: ``STOPPING=1``, inputs closed, queued frames flushed, state saved, recorder
  and label store flushed, metrics written, exit 0. SIGHUP saves the state and rewrites the metrics.

Watchdog: at each ping slot the loop judges the window since the previous one (state
``pipeline``, in the metrics and the journal):

- ``running``: input arrived, and no input whose messages raised in the core made nothing: the
  IMU's samples made frames, the receiver's messages were processed: ``WATCHDOG=1``;
- ``no input``: nothing arrived on either port (a sensor unplugged or silent, the ports open):
  the loop is alive and has nothing to do, the speed frames go out 'not available' and the
  status frame flags the inputs stale. ``WATCHDOG=1`` is sent and STATUS says "running, no
  input: ...": a restart would not bring a sensor back, and a restart loop would end in systemd's
  start limit with no frames on the bus at all;
- ``failing``: an input's messages raised in the core since the last slot and none of them made
  anything (no frame from the IMU's samples, no GNSS message processed), or the periodic tick
  raised every time: no ``WATCHDOG=1`` (counted ``watchdog.withheld``), so
  systemd restarts the service after ``WatchdogSec`` (from its saved state), as for a hang. A
  core that raises now and then is counted and keeps its ping.

A loop that is blocked sends nothing, as before.
"""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import logging
import math
import os
import signal
import threading
import time
from pathlib import Path

from odonetd.config import Config
from odonetd.core import ProcessingCore, SerialOut, load_model, saved_nav_state
from odonetd.health import Health, write_metrics
from odonetd.io.can_output import CandumpLogBackend, CanOutput, OutFrame, PythonCanBackend
from odonetd.io.notify import SystemdNotifier
from odonetd.io.prometheus import write_for_daemon as write_prometheus
from odonetd.io.serial_port import SerialInput
from odonetd.io.ubx_config import valset_rates
from odonetd.persist import save_state, try_load_state
from odonetd.recorder import Recorder
from odonetd.speed.labels import LabelStore

log = logging.getLogger("odonetd")

READY_WAIT_S = 10.0
VERDICT_PERIOD_S = 0.5  # how often the pipeline is judged when systemd asks for no watchdog
RUNNING, NO_INPUT, FAILING = "running", "no input", "failing"
READY_RETRY_S = 0.5  # a READY=1 that could not be sent is sent again this often ...
READY_RETRIES = 60  # ... this many times
TICK_S = 0.01  # the tick's period while it has work
IDLE_TICK_S = VERDICT_PERIOD_S  # ... the longest sleep while it has none (the IMU streaming, nothing queued)


class StartupError(RuntimeError):
    """The daemon refuses to start; one line for the journal."""


def make_can_output(cfg: Config, health: Health) -> CanOutput:
    o = cfg.output
    if o.interface == "candump-log":
        backend = CandumpLogBackend(o.log_path, o.channel, append=True, rotate_bytes=int(o.log_rotate_mb * 2**20),
                                    keep=o.log_keep)  # a restart continues the file; rotated by size
    else:
        backend = PythonCanBackend(o.interface, o.channel)
    return CanOutput(backend, health=health, queue_max=o.queue_max, max_age_s=o.max_age_s,
                     retry_period_s=o.retry_period_s, reopen_period_s=o.reopen_period_s)


class _Flusher:
    """Calls ``recorder.flush`` every ``period_s`` from its own thread until :meth:`stop`."""

    def __init__(self, recorder: Recorder, period_s: float, on_error) -> None:
        self.recorder, self.period_s, self.on_error = recorder, float(period_s), on_error
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder-flush", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.recorder.flush()
            except Exception as exc:  # counted on the loop (periodic.exceptions); the next period tries again
                self.on_error(exc)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


class Daemon:
    def __init__(self, cfg: Config, *, config_path: Path | None = None, notifier: SystemdNotifier | None = None,
                 model=None) -> None:
        self.cfg = cfg
        self.config_dir = config_path.resolve().parent if config_path else None
        self.notifier = notifier or SystemdNotifier()
        self.health = Health(log)
        self._model = model
        self.core: ProcessingCore | None = None
        self.output: CanOutput | None = None
        self.esf: SerialInput | None = None
        self.recorder: Recorder | None = None
        self.labels: LabelStore | None = None  # speed.label_store: samples with GNSS-aided labels
        self.inputs: dict[str, SerialInput] = {}
        self._stop = asyncio.Event()
        self._save_lock = asyncio.Lock()
        self._bg: set[asyncio.Future] = set()  # SIGHUP saves in flight
        self.ready = asyncio.Event()
        self.timing_max_us = 0.0
        self._timing_us: list[float] = []
        self.watchdog_pings = 0
        self.started_mono = time.monotonic()
        self.started_unix = time.time()
        self.first_valid_frame_unix: float | None = None  # when the first valid speed frame went out
        # the watchdog's window (see _pipeline_verdict): per source [messages, work done], per
        # source the messages that raised, ticks that worked
        self._window_feeds: dict[str, list[int]] = {}
        self._window_errors: dict[str, int] = {}
        self._window_ticks_ok = 0
        self._last_input_mono = self.started_mono
        self._ready_sent = False  # READY=1 went out
        self._status_sent = ""  # the last STATUS= that went out

    # -- start-up ------------------------------------------------------------------------------
    def prepare(self) -> None:
        """Everything before the event loop runs: model, saved state, core, outputs, recorder."""
        cfg = self.cfg
        if self._model is None:
            try:
                self._model = load_model(cfg, self.config_dir)
            except Exception as exc:
                raise StartupError(f"model refused: {exc}") from None
        saved = None
        if cfg.persistence.load_at_start:
            state, why = try_load_state(cfg.persistence.state_file)
            if state is not None:
                self.health.count("persist.fields_dropped", len(state.dropped))  # each logged by persist
                saved, why = saved_nav_state(state.state, str(cfg.persistence.state_file))
            if why:
                log.warning("saved state not used: %s", why)
                self.health.count("persist.load_refused" if "first start" not in why else "persist.first_start")
            else:
                log.info("saved state loaded from %s", cfg.persistence.state_file)
        ls = cfg.speed.label_store
        if ls.enabled:
            try:
                self.labels = LabelStore(ls, background=True)
            except OSError as exc:
                log.warning("label store disabled: %s: %s", ls.directory, exc.strerror)
                self.health.count("labels.open_failed")
        self.core = ProcessingCore(cfg, self._model, saved=saved, health=self.health, labels=self.labels,
                                   on_error=self._on_core_error)
        self.output = make_can_output(cfg, self.health)
        self.output.open()
        if cfg.recorder.enabled:
            try:
                r = cfg.recorder
                self.recorder = Recorder(r.directory, rotate_bytes=int(r.rotate_mb * 2**20),
                                         max_total_bytes=int(r.max_total_mb * 2**20), flush_period_s=r.flush_period_s)
                self.recorder.note({"kind": "start", "pid": os.getpid(), "wall_time": time.time(), "ticks": True},
                                   time.monotonic())
            except OSError as exc:
                log.warning("recorder disabled: %s: %s", cfg.recorder.directory, exc.strerror)
                self.health.count("recorder.open_failed")
                self.recorder = None

    # -- data path -----------------------------------------------------------------------------
    def _loop_error(self, part: str, what: str, exc: BaseException) -> None:
        """An exception in the loop's work (``part``: core, recorder, output, tick): counted as
        ``PART.exceptions`` and in ``loop.exceptions``, logged the first time and every 1000th."""
        self.health.count(f"{part}.exceptions")
        self.health.count("loop.exceptions")
        n = self.health.get(f"{part}.exceptions")
        if n == 1 or n % 1000 == 0:
            log.error("%s failed (%s: %d times so far)", what, part, n, exc_info=exc)

    def _on_core_error(self, source: str, exc: Exception) -> None:
        """One message of a chunk raised in the core: the rest of the chunk goes on."""
        self._window_errors[source] = self._window_errors.get(source, 0) + 1
        self._loop_error("core", f"processing a {source} message", exc)

    def _on_data(self, source: str, data: bytes, t_rx: float) -> None:
        t0 = time.perf_counter()
        if self.recorder is not None:
            try:
                self.recorder.write(source, data, t_rx)
            except Exception as exc:  # the recording is lost for this chunk; the processing is not
                self._loop_error("recorder", f"recording {source} input", exc)
        errors0 = self._window_errors.get(source, 0)
        frames0 = self._frames_decoded(source)
        try:
            outs = self.core.feed(source, data, t_rx)
        except Exception as exc:  # a bug outside the per-message loop: count and go on
            self._window_errors[source] = errors0 + 1
            self._loop_error("core", f"processing {source} input", exc)
            outs = []
        # the watchdog's window: [messages, work done] of this source; the work of the IMU is the frames
        # made from its samples (its PPS_SYNC and DEVICE_INFO make none), that of the GNSS the
        # messages processed without an exception
        w = self._window_feeds.setdefault(source, [0, 0])
        n = self._frames_decoded(source) - frames0
        w[0] += n
        w[1] += len(outs) if source == "imu" else max(0, n - (self._window_errors.get(source, 0) - errors0))
        self._send(outs)
        if self.first_valid_frame_unix is None and self.health.get("out.speed_valid"):
            self.first_valid_frame_unix = time.time()  # the box's time to first valid frame, as a receiver's TTFF
        dt_us = (time.perf_counter() - t0) * 1e6
        if dt_us > self.timing_max_us:
            self.timing_max_us = dt_us
        self._timing_us.append(dt_us)
        if len(self._timing_us) > 3000:
            del self._timing_us[:1000]
        if dt_us > self.cfg.health.overrun_ms * 1000:
            self.health.count("timing.overrun")

    def _frames_decoded(self, source: str) -> int:
        c = self.core
        return c.imu_decoder.counters.frames_ok if source == "imu" else c.ubx.counters.frames_ok

    def _send(self, outs) -> None:
        for o in outs:
            try:
                if isinstance(o, OutFrame):
                    self.output.submit(o)
                elif isinstance(o, SerialOut) and self.esf is not None:
                    if not self.esf.write(o.data):
                        self.health.count("esf.write_failed")
            except Exception as exc:  # this frame is lost, the others of the chunk are sent
                self._loop_error("output", f"sending {getattr(o, 'name', 'a frame')}", exc)
        self.core.output_errors = self.output_errors()

    def output_errors(self) -> int:
        h = self.health
        return (h.get("can.tx_full") + h.get("can.bus_down") + h.get("can.send_failed") + h.get("can.dropped_queue_full")
                + h.get("can.dropped_stale") + h.get("esf.write_failed"))

    def _gnss_opened(self, port: SerialInput) -> None:
        g = self.cfg.inputs.gnss
        if g.configure_rates:
            ok = port.write(valset_rates(g.receiver_port, g.meas_rate_ms, g.nav_pvt_rate, g.nav_hpposllh_rate))
            self.health.count("gnss.cfg_sent" if ok else "gnss.cfg_send_failed")

    # -- periodic work -----------------------------------------------------------------------
    async def _ticker(self) -> None:
        wd = self.notifier.watchdog_interval_s
        period = wd if wd is not None else VERDICT_PERIOD_S
        next_wd = time.monotonic() + min(period, 0.1)
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                outs = self.core.tick(now)
                if outs and self.recorder is not None:
                    # the frames of a silent IMU depend on when the loop ticked: recorded, so that
                    # the replay ticks at the same moments (odonetd.io.replay)
                    self.recorder.note({"kind": "tick"}, now)
                self._send(outs)
                self.output.poll(now)
                self._window_ticks_ok += 1
            except Exception as exc:
                self._loop_error("tick", "the periodic tick", exc)
            if now >= next_wd:
                if self._pipeline_verdict(now) != FAILING and wd is not None:
                    self.notifier.watchdog()
                    self.watchdog_pings += 1
                elif wd is not None:
                    self.health.count("watchdog.withheld")
                next_wd = now + period
            await asyncio.sleep(self._tick_sleep_s(time.monotonic(), next_wd))

    def _tick_sleep_s(self, now: float, next_watchdog: float = math.inf) -> float:
        """Until the next tick: ``TICK_S`` while frames wait for the bus or the IMU is silent; else
        until the IMU would turn silent (its frames 'not available' then start on time) or the
        watchdog slot at ``next_watchdog`` comes, at most ``IDLE_TICK_S``."""
        if self.output.queue:
            return TICK_S
        return max(TICK_S, min(IDLE_TICK_S, self.core.silent_in_s(now), next_watchdog - now))

    def _pipeline_verdict(self, now: float) -> str:
        """Whether the loop turned what arrived since the last verdict into work (module
        docstring, "Watchdog"): ``running``, ``no input`` or ``failing``; the window restarts."""
        feeds = self._window_feeds
        # a source whose messages all raised; bytes that made no message (noise, a frame cut in two)
        # are not a failure of the pipeline (they are counted as input errors)
        failing = [s for s, (n, ok) in feeds.items() if self._window_errors.get(s, 0) and not ok]
        if not self.ready.is_set():  # starting: judged from READY=1 on
            verdict, detail = RUNNING, ""
            self._last_input_mono = now
        elif self._window_ticks_ok == 0:
            verdict, detail = FAILING, "the periodic tick raises every time"
        elif failing:
            verdict, detail = FAILING, f"every {', '.join(sorted(failing))} input raised since the last check"
        elif not feeds:
            silent = now - self._last_input_mono
            verdict, detail = NO_INPUT, f"nothing received on {', '.join(self.inputs) or 'the inputs'} for {silent:.1f} s"
        else:
            verdict, detail = RUNNING, ""
            self._last_input_mono = now
        self._window_feeds = {}
        self._window_errors = {}
        self._window_ticks_ok = 0
        if not self.ready.is_set():
            return verdict
        self.health.set_state("pipeline", verdict, detail, level=logging.INFO if verdict == RUNNING else logging.WARNING)
        # STATUS= follows once READY=1 is out (a STATUS before it would read as the start's answer)
        want = f"running, no input on {', '.join(self.inputs)}" if verdict == NO_INPUT else None
        if want is None and self._status_sent.startswith("running, no input"):
            want = "running"
        if self._ready_sent and want is not None and want != self._status_sent:
            if self.notifier.notify(STATUS=want):
                self._status_sent = want
        return verdict

    async def _every(self, period_s: float, fn, *, thread: bool = False) -> None:
        while not self._stop.is_set():
            try:
                await asyncio.wait_for(self._stop.wait(), timeout=period_s)
                return
            except asyncio.TimeoutError:
                pass
            try:
                if thread:
                    await asyncio.to_thread(fn)
                elif asyncio.iscoroutinefunction(fn):
                    await fn()
                else:
                    fn()
            except Exception as exc:
                self._loop_error("periodic", f"periodic task {getattr(fn, '__name__', fn)}", exc)

    def save_state(self) -> None:
        """Save the state now, in the calling thread (start-up and tests; the loop uses
        :meth:`save_state_async`)."""
        self._write_state(self._state_snapshot())

    def _state_snapshot(self) -> tuple[dict, float]:
        # taken on the loop's thread: the core is not shared with the worker
        return self.core.persisted(), self.core._c.last_imu_t or 0.0

    def _write_state(self, snap: tuple[dict, float]) -> None:
        p = self.cfg.persistence.state_file
        try:
            save_state(p, snap[0], snap[1])
            self.health.count("persist.saved")
        except (OSError, ValueError) as exc:
            self.health.count("persist.save_failed")
            log.warning("state not saved to %s: %s", p, exc)

    async def save_state_async(self) -> None:
        """The state taken on the loop, written (temp file, fsync, rename, fsync of the folder) in a
        worker thread: a slow disk delays the save, never the processing loop. One save at a time."""
        async with self._save_lock:
            snap = self._state_snapshot()
            await asyncio.get_running_loop().run_in_executor(None, self._write_state, snap)

    def snapshot(self) -> dict:
        t = sorted(self._timing_us)
        p50 = t[len(t) // 2] if t else None
        p99 = t[int(len(t) * 0.99)] if t else None
        snap = self.core.snapshot()
        snap.update(
            pid=os.getpid(),
            uptime_s=round(time.monotonic() - self.started_mono, 1),
            first_valid_frame_unix=self.first_valid_frame_unix,
            first_valid_frame_s=None if self.first_valid_frame_unix is None
            else round(self.first_valid_frame_unix - self.started_unix, 3),
            inputs={k: v.state for k, v in self.inputs.items()},
            can_state=self.output.state,
            can_sent=self.output.sent,
            can_queue=len(self.output.queue),
            timing_us={"p50": p50, "p99": p99, "max": self.timing_max_us},
            watchdog_pings=self.watchdog_pings,
            recorder=None if self.recorder is None else {
                "file": str(self.recorder.current), "bytes_written": self.recorder.bytes_written,
                "write_errors": self.recorder.write_errors},
            labels=None if self.labels is None else dataclasses.asdict(self.labels.counters),
        )
        return snap

    def write_metrics(self) -> None:
        p = self.cfg.health.metrics_file
        snap = self.snapshot()
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            write_metrics(p, snap)
        except OSError as exc:
            self.health.count("metrics.write_failed")
            if self.health.get("metrics.write_failed") == 1:
                log.warning("metrics file %s not written: %s", p, exc.strerror)
        if self.cfg.health.prometheus_textfile is not None:  # the same snapshot for node_exporter
            write_prometheus(self.cfg.health.prometheus_textfile, snap, self._model, self.health)

    # -- main ----------------------------------------------------------------------------------
    def stop(self) -> None:
        self._stop.set()

    def _on_sighup(self) -> None:
        """SIGHUP: save the state (in the worker thread) and rewrite the metrics."""
        task = asyncio.ensure_future(self.save_state_async())
        self._bg.add(task)
        task.add_done_callback(self._bg.discard)
        self.write_metrics()

    async def run(self) -> int:
        if self.core is None:
            self.prepare()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                loop.add_signal_handler(sig, self.stop)
            except (NotImplementedError, RuntimeError, ValueError):
                pass
        try:
            loop.add_signal_handler(signal.SIGHUP, self._on_sighup)
        except (NotImplementedError, RuntimeError, ValueError):
            pass
        cfg = self.cfg
        for name, icfg in (("imu", cfg.inputs.imu), ("gnss", cfg.inputs.gnss)):
            self.inputs[name] = SerialInput(
                name, icfg.port, icfg.baud, (lambda n: lambda d, t: self._on_data(n, d, t))(name), health=self.health,
                on_open=self._gnss_opened if name == "gnss" else None, backoff_min_s=icfg.backoff_min_s,
                backoff_max_s=icfg.backoff_max_s, idle_reopen_s=icfg.idle_reopen_s)
        esf = cfg.output.esf_meas
        if esf.enabled:
            self.esf = SerialInput("esf", esf.port, esf.baud, lambda d, t: None, health=self.health,
                                   backoff_min_s=0.5, backoff_max_s=5.0)
        tasks = [asyncio.ensure_future(i.run()) for i in self.inputs.values()]
        if self.esf is not None:
            tasks.append(asyncio.ensure_future(self.esf.run()))
        tasks.append(asyncio.ensure_future(self._ticker()))
        tasks.append(asyncio.ensure_future(self._every(cfg.health.metrics_period_s, self.write_metrics)))
        tasks.append(asyncio.ensure_future(self._every(cfg.persistence.save_period_s, self.save_state_async)))
        flusher = None
        if self.recorder is not None:
            flusher = _Flusher(self.recorder, cfg.recorder.flush_period_s,
                               lambda exc: loop.call_soon_threadsafe(
                                   self._loop_error, "periodic", "periodic task flush", exc))
            flusher.start()
        if self.labels is not None:
            tasks.append(asyncio.ensure_future(self._every(1.0, self.labels.write_pending, thread=True)))
        ready_task = asyncio.ensure_future(self._announce_ready())
        await self._stop.wait()
        self.notifier.stopping("stopping: saving state")
        log.info("stopping")
        ready_task.cancel()
        for i in self.inputs.values():
            i.stop()
        if self.esf is not None:
            self.esf.stop()
        await asyncio.gather(*tasks, return_exceptions=True)
        self.output.flush(timeout_s=0.5)
        self.output.close()
        await self.save_state_async()
        if flusher is not None:
            await asyncio.to_thread(flusher.stop)
        if self.recorder is not None:
            await asyncio.to_thread(self.recorder.close)
        if self.labels is not None:
            await asyncio.to_thread(self.labels.flush)
        self.write_metrics()
        self.notifier.close()
        log.info("stopped")
        return 0

    async def _announce_ready(self) -> None:
        waits = [asyncio.ensure_future(i.opened.wait()) for i in self.inputs.values()]
        done, pending = await asyncio.wait(waits, timeout=READY_WAIT_S)
        for p in pending:
            p.cancel()
        missing = [n for n, i in self.inputs.items() if not i.is_open]
        status = "running" if not missing else f"running degraded, waiting for input(s): {', '.join(missing)}"
        sent = self.notifier.ready(status)
        self.ready.set()
        log.info("ready: %s", status)
        # READY=1 is one datagram: one that could not be sent (the manager's queue full, its socket
        # not there yet) would leave systemd waiting until TimeoutStartSec kills the service; retry
        for k in range(READY_RETRIES):
            if sent:
                self._ready_sent, self._status_sent = True, status
            if sent or not self.notifier.enabled:
                return
            self.health.count("notify.ready_failed")
            if k == 0:
                log.warning("READY=1 not sent (%s): retrying every %g s", self.notifier.last_error, READY_RETRY_S)
            await asyncio.sleep(READY_RETRY_S)
            sent = self.notifier.ready(status)
        if sent:
            self._ready_sent, self._status_sent = True, status
        if not sent and self.notifier.enabled:
            self.health.count("notify.ready_failed")
            log.error("READY=1 not sent after %d retries (%s)", READY_RETRIES, self.notifier.last_error)


def run_daemon(cfg: Config, config_path: Path | None = None) -> int:
    """``odonetd run``: returns the exit code."""
    d = Daemon(cfg, config_path=config_path)
    try:
        d.prepare()
    except StartupError as exc:
        log.error("%s", exc)
        print(f"odonetd: {exc}", flush=True, file=__import__("sys").stderr)
        return 1
    settle_heap()
    return asyncio.run(d.run())


def settle_heap() -> None:
    """Once started (the modules imported, the model loaded, the core built): collect, then move
    every object left into the garbage collector's permanent generation (``gc.freeze``). They live
    as long as the process; without this each full collection scans them all, a pause on the
    sample it falls on (docs/performance.md); the collections while running then scan only what
    the processing made."""
    gc.collect()
    gc.freeze()


def format_status(doc: dict) -> str:
    """``odonetd status``: the metrics file in a few lines."""
    lines = [
        f"odonetd pid {doc.get('pid')} up {doc.get('uptime_s')} s: time {doc.get('time_state')}, "
        f"fusion {doc.get('fusion_mode')}, nav {'running' if doc.get('nav_running') else 'waiting'} "
        f"(restarts {doc.get('nav_restarts')}), CAN {doc.get('can_state')} ({doc.get('can_sent')} sent, "
        f"queue {doc.get('can_queue')}); first valid speed frame "
        + (f"{doc['first_valid_frame_s']} s after start" if doc.get("first_valid_frame_s") is not None else "not yet"),
        f"inputs: {', '.join(f'{k} {v}' for k, v in (doc.get('inputs') or {}).items())}; "
        f"input errors {doc.get('input_errors')}; timing {doc.get('timing_us')}",
        "states: " + ", ".join(f"{k}={v}" for k, v in (doc.get("states") or {}).items()),
    ]
    nz = {k: v for k, v in (doc.get("counters") or {}).items() if v}
    lines.append("counters: " + ", ".join(f"{k}={v}" for k, v in nz.items()))
    return "\n".join(lines)
