"""``PlantLoop``: the one loop both plants run, over a :class:`~flexlink_plant.driver.Driver`.

As ros2_control separates a hardware interface from its loop, the plant nodes only choose a
driver, declare its parameters and publish; this ROS-free class does the rest, the same way for
the simulated rig (:class:`flexlink_sim.sim_driver.SimDriver`) and for the real one
(:mod:`flexlink_hw.udp_driver`, :mod:`flexlink_hw.nidaqmx_driver`):

- **pacing**: a dedicated thread on absolute deadlines (:class:`~flexlink_plant.pacer.Pacer`),
  unless the device paces itself (``driver.self_paced``: the UDP device's sampling);
- **start gate**: nothing is published and the drive stays disabled until ``ready()`` (the
  node's :class:`~flexlink_ros.start_gate.LoopStartGate`) says the loop is connected. A
  free-running device (``driver.free_running``: real hardware, whose time runs anyway) is read
  meanwhile, so its conversion can calibrate (the strain bias); a simulation is not, so its time
  does not run before the loop is connected;
- **safety**: every command and every torque passes :class:`~flexlink_plant.plant_safety.PlantSafety`
  (validation, limits, watchdog, e-stop latch, no stale command after a stall or a watchdog
  trip); a device error gives zero torque at once and latches the stop once it lasted
  ``device_silence_latch`` with the drive enabled before; an unexpected exception zeroes the
  torque, closes the driver and stops the loop (``exit_code`` 1);
- **stamping**: :class:`~flexlink_plant.sample_stamp.SampleStamper`.

Each real-time period: ``read_sample`` -> safety tick -> convert -> stamp -> ``publish`` ->
``safety.output`` -> ``write_torque``. The command that answers a sample is written at once
(at most once per sample), so the device applies it in the next period, a one-sample
computation delay.

Lock-step (``lockstep=True``, the simulated driver's mode) takes the same safety and stamping
path, but one step per command: the command that answers sample k is validated, passed through
``safety.output`` and written, and only then is the driver read (the simulation steps) and
sample k+1 published. Its safety limits have no rate limit (one command per sample) and no
loop ticks (so neither the watchdog nor the stale-command rule can fire: there is no real time),
which keeps it the offline run bit for bit. If no command answers within ``lockstep_timeout``
(see :meth:`PlantLoop.poll_lockstep`), the same sample is published again with the same stamp.
"""
from __future__ import annotations

import logging
import math
import threading
import time
import traceback
from typing import Callable, NamedTuple

from flexlink_plant.deadline_budget import DEADLINE_EXIT, DeadlineBudget
from flexlink_plant.loop_statistics import MISSED_TICK_FACTOR, LoopStatistics
from flexlink_plant.driver import Driver, DriverError, RawSample
from flexlink_plant.pacer import Pacer, lower_timer_slack, shorten_gil_switch_interval
from flexlink_plant.plant_safety import PlantSafety
from flexlink_plant.sample_stamp import SampleStamper
from flexlink_common.throttle import Throttle

__all__ = ["Measurement", "PlantSample", "PlantLoop", "TimingWarnings"]

#: A named tuple built without its Python-level ``__new__`` (all fields given): the loop builds
#: one per sample.
_new_tuple = tuple.__new__


class Measurement(NamedTuple):
    """A sample in physical units.

    Attributes
    ----------
    position : float
        Hub angle [rad].
    velocity : float
        Hub angular velocity [rad/s].
    strain : float
        Strain, bias removed [-].
    effort : float or None
        Torque applied over the period that ended at this sample [N m], when the device knows
        it (the simulated rig); None: the torque the loop last wrote.
    """

    position: float
    velocity: float
    strain: float
    effort: float | None = None


class PlantSample(NamedTuple):
    """What the node publishes: a measurement with its stamp [ns] and applied torque [N m]."""

    stamp_ns: int
    position: float
    velocity: float
    effort: float
    strain: float
    raw: RawSample


class TimingWarnings:
    """Where the loop reports late periods; ``flexlink_ros.diagnostics.DiagnosticsPublisher``
    implements both."""

    def warn_missed_tick(self, period_s: float | None, target_s: float) -> None:
        pass

    def warn_deadline_miss(self, what: str, value_s: float, target_s: float) -> None:
        pass

    def publish_final(self, timeout_s: float) -> bool:
        """Publish the node's status now and wait for its delivery (True: acknowledged)."""
        return True


class PlantLoop:
    """The plant loop over ``driver`` (see the module docstring).

    Parameters
    ----------
    driver : Driver
        Already open.
    safety : PlantSafety
    period : float
        Control period [s], > 0.
    convert : callable
        ``convert(raw) -> Measurement | None``; None while the device is not usable yet
        (calibrating): zero torque, nothing published.
    publish : callable
        ``publish(sample: PlantSample)``, called with the loop's lock held.
    ready : callable
        ``ready() -> bool``: the start gate.
    lockstep : bool
        One step per command instead of a paced loop.
    lockstep_timeout : float
        Lock-step: re-publish after this long without a command [s] (wall clock).
    device_silence_latch : float
        A device error that lasted this long [s] with the drive enabled before latches the stop.
    log : logging.Logger-like
        ``info`` / ``warning`` / ``error`` (an rclpy logger works).
    timing : TimingWarnings, optional
        Late-period warnings.
    on_failure : callable, optional
        ``on_failure(exc)`` after :meth:`fail` made the plant safe (e.g. a final status).
    deadline : DeadlineBudget, optional
        Real time: the budget of missed periods; beyond it the loop stops at zero torque
        (``exit_code`` :data:`~flexlink_plant.deadline_budget.DEADLINE_EXIT`) rather than go on
        commanding from late estimates.
    steady, wall_ns, ros_now_ns, perf : callable, optional
        Clocks: steady [s], wall [ns] (the command source stamps' clock), ROS time [ns] (for the
        stamps), and the fine clock for latencies [s]. ``time.*`` unless given.
    """

    def __init__(self, driver: Driver, safety: PlantSafety, period: float,
                 convert: Callable[[RawSample], Measurement | None],
                 publish: Callable[[PlantSample], None], ready: Callable[[], bool], *,
                 lockstep: bool = False, lockstep_timeout: float = 0.5,
                 device_silence_latch: float = 0.0, log=None, timing: TimingWarnings | None = None,
                 on_failure: Callable[[BaseException], None] | None = None,
                 deadline: DeadlineBudget | None = None,
                 steady=time.monotonic, wall_ns=time.time_ns, ros_now_ns=time.time_ns,
                 perf=time.perf_counter, sleep=time.sleep):
        if not period > 0:
            raise ValueError(f"period must be > 0 s, got {period!r}")
        self.driver, self.safety, self.period = driver, safety, float(period)
        self._convert, self._publish, self._ready = convert, publish, ready
        self.lockstep = bool(lockstep)
        self.lockstep_timeout = float(lockstep_timeout)
        self.device_silence_latch = float(device_silence_latch)
        self._log = log if log is not None else logging.getLogger("plant_loop")
        self.timing = timing if timing is not None else TimingWarnings()
        self._steady, self._wall_ns, self._ros_now_ns, self._perf = steady, wall_ns, ros_now_ns, perf
        self._sleep = sleep
        self._on_failure = on_failure
        self.deadline = deadline
        self.stamper = SampleStamper(device_time_is_ros_time=self.lockstep)
        self.pacer = (None if self.lockstep or driver.self_paced
                      else Pacer(self.period, clock=steady, sleep=sleep))
        # The loop thread and the executor thread (commands, services, diagnostics) share the
        # state below; re-entrant because a node's final status is built inside the loop.
        self.lock = threading.RLock()
        self._throttle = Throttle()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.started = False
        self.stopped = False
        self.controller_seen = False   # drive enabled once a command arrived after the start
        self.exit_code: int | None = None
        self.failure = ""
        self.torque_sent = 0.0
        self.position = math.nan
        self.last_sample: PlantSample | None = None
        self._answered = True          # the current sample got its command
        self._published_at: float | None = None
        self._holding_zero = True
        self.driver_error = ""
        self._driver_error_since = 0.0
        self._last_sample_at: float | None = None   # steady time of the last sample read
        self.driver_errors = 0
        self.device_fault = ""
        self._closed = False
        self.samples_published = 0
        self.unanswered = 0            # real time: periods that ended without a command
        self.republished = 0           # lock-step: samples published again
        self.unexpected_commands = 0   # lock-step: a command while none was awaited
        self.period_stats = LoopStatistics(
            target_period=MISSED_TICK_FACTOR * self.period)
        self.compute_stats = LoopStatistics(target_period=self.period)
        self.latency = LoopStatistics(target_period=self.period)   # sample -> its command

    # -- real time ------------------------------------------------------------------------------
    def start_thread(self, name: str) -> None:
        """Run :meth:`run` on a daemon thread (real-time mode)."""
        if self.lockstep:
            raise RuntimeError("a lock-step loop steps on commands: it has no thread")
        self._thread = threading.Thread(target=self.run, name=name, daemon=True)
        self._thread.start()

    def run(self) -> None:
        """The real-time loop: one :meth:`run_period` per period until stopped."""
        lower_timer_slack()
        shorten_gil_switch_interval()
        while not self._stop.is_set() and not self.stopped:
            if self.pacer is not None:
                self.pacer.wait()
            try:
                self.run_period()
            except Exception as exc:  # a bug, or the device failed for good: make the plant safe
                self.fail(exc)
                return

    def run_period(self) -> None:
        """One period: read, check, publish, write (see the module docstring)."""
        if self.stopped:
            return
        if not self.started and not self.driver.free_running:
            with self.lock:
                if not self._open_gate():
                    return
        try:
            raw = self.driver.read_sample()
        except DriverError as exc:
            with self.lock:
                self._set_driver_error(str(exc))
                self._write(0.0)   # best effort: the device may still listen
            if self._throttle.ready("driver_error", 2.0):
                self._log.error(f"driver error, zero torque: {exc}")
            if self.pacer is not None:
                self._sleep(self.period)
            return
        start = self._steady()
        with self.lock:
            # Its own clock reading, under the lock: a stall that began after `start` must
            # still count as one.
            self.safety.tick(self._steady(), self._wall_ns())
        self.timing.warn_missed_tick(self.period_stats.tick(start), self.period)
        if self._deadline_exceeded(start):
            self.timing.publish_final(timeout_s=1.0)   # outside the lock: the status takes it
            return
        measurement = self._convert(raw)
        with self.lock:
            self._take_device_state(raw, measurement, start)
            if measurement is None or (not self.started and not self._open_gate()):
                self._write(0.0)     # calibrating, or the loop not connected: drive disabled
                return
            if not self._answered:
                self.unanswered += 1
            self._publish_sample(raw, measurement, start)
            if self.stopped:
                return
            out = self.safety.output(measurement.position, self._steady(), self._wall_ns())
            self._write(out.torque)
        self._report_output(out)
        duration = self._steady() - start
        if self.compute_stats.add(duration):
            self.timing.warn_deadline_miss("plant loop iteration", duration, self.period)

    # -- lock-step ------------------------------------------------------------------------------
    def poll_lockstep(self) -> None:
        """Lock-step, from a wall-clock timer: open the gate and publish sample 0; later,
        re-publish a sample that got no command within ``lockstep_timeout``."""
        with self.lock:
            if self.stopped:
                return
            if not self.started:
                if self._open_gate():
                    self._step_locked(None)
                return
            if not self._answered and self._perf() - self._published_at > self.lockstep_timeout:
                self.republished += 1
                if self._throttle.ready("republish", 2.0):
                    self._log.warning(
                        f"lock-step: no command for the sample stamped "
                        f"{self.last_sample.stamp_ns * 1e-9:.4f} s within "
                        f"{self.lockstep_timeout:g} s; re-publishing it (same stamp) "
                        f"[{self.republished} re-publications so far]")
                self._publish(self.last_sample)
                self._published_at = self._perf()

    def _step_locked(self, torque: float | None) -> None:
        """Lock-step: write ``torque`` (None: sample 0, nothing to write), read, publish."""
        try:
            if torque is not None:
                self._write(torque)
            raw = self.driver.read_sample()
            start = self._steady()
            self.period_stats.tick(start)
            measurement = self._convert(raw)
            if self.driver_error or raw.fault or self.device_fault or self.device_silence_latch:
                self._take_device_state(raw, measurement, start)
            else:   # what _take_device_state does for a sound device (this runs per command)
                self._last_sample_at = start
                self.position = measurement.position
            self._publish_sample(raw, measurement, start)
        except Exception as exc:
            self.fail(exc)

    # -- commands (executor thread) -------------------------------------------------------------
    def take_command(self, torque, published_wall_ns: int | None):
        """A ``torque_command`` arrived, published at ``published_wall_ns`` (its source stamp).

        Returns the :class:`~flexlink_plant.safety.CommandVerdict`.
        """
        with self.lock:
            now = self._steady()
            verdict = self.safety.take_command(torque, published_wall_ns, now)
            if not verdict.accepted:
                if self._throttle.ready("rejected", 1.0):
                    self._log.warning(f"rejected torque_command: {verdict.reason}")
                return verdict
            if self.stopped or not self.started or self._answered:
                if self.lockstep:
                    # E.g. a controller answering nothing we sent: never stepped on.
                    self.unexpected_commands += 1
                elif self.started:
                    self.controller_seen = True
                return verdict
            self.controller_seen = True
            self._answered = True
            if self.deadline is not None:
                self.deadline.command_arrived(now)
            self.latency.add(self._perf() - self._published_at)
            if self.lockstep:
                # `now`: the command is applied at once and the simulation does not run
                # meanwhile, so no real time passes between the two (a stall of the process in
                # between must not let the watchdog zero a lock-step command).
                self._step_locked(self.safety.output(self.position, now).torque)
            else:
                # A fresh clock reading, not `now`: a process stopped (SIGSTOP, swap) between
                # the two would otherwise write a command the watchdog has long expired.
                self._write(self.safety.output(self.position, self._steady(),
                                               self._wall_ns()).torque)
            return verdict

    def close_gate(self) -> None:
        """Back to before the start (a managed plant's deactivate): zero torque with the drive
        disabled now, nothing published and no command written until ``ready()`` opens the gate
        again, and then the drive only once a command answers a sample (as at the start)."""
        with self.lock:
            self.started = False
            self.controller_seen = False
            self._answered = True
            self._write(0.0)

    def estop_written(self) -> None:
        """After an e-stop was latched (lock held): write zero torque now, not next period."""
        self._write(0.0)

    # -- shared pieces (lock held) --------------------------------------------------------------
    def _open_gate(self) -> bool:
        if not self._ready():
            return False
        self.started = True
        if self.pacer is not None:
            self.pacer.resync()    # the plant's periods count from here
        return True

    def _take_device_state(self, raw: RawSample, measurement: Measurement | None,
                           read_at: float) -> None:
        """The device's state from the sample ``raw`` read at steady time ``read_at`` [s]."""
        if self.driver_error:
            self._log.info("driver answering again")
        if raw.fault or self.device_fault:     # a fault reported now, or one that just ended
            self.safety.supervisor.set_condition("drive_fault", raw.fault,
                                                 latch=self.controller_seen)
        self.device_fault = raw.fault
        # A silence that ended between two of this loop's checks still latches: the driver
        # measured it on the device's clock, from the previous sample it delivered.
        silence_latched = self.controller_seen and 0 < self.device_silence_latch < raw.silence_s
        if silence_latched:
            self.safety.supervisor.set_condition(
                "device", f"device silent for {raw.silence_s:.3f} s (device clock) > "
                f"device_silence_latch {self.device_silence_latch:g} s", latch=True)
        self._last_sample_at = read_at
        # The device answers: its condition is no longer present (a latch stays until reset).
        # Only then: on every sample this would cost a call in the loop's hot path.
        if self.driver_error or silence_latched:
            self._set_driver_error("")
        if measurement is not None:
            self.position = measurement.position

    def _publish_sample(self, raw: RawSample, m: Measurement, steady_now: float) -> None:
        stamp = self.stamper.stamp(raw.time_s, steady_now, self._ros_now_ns())
        effort = m.effort
        sample = _new_tuple(PlantSample, (stamp, m.position, m.velocity,
                                          self.torque_sent if effort is None else effort,
                                          m.strain, raw))
        self._publish(sample)
        if self.stopped:           # the node ended the run (e.g. max_duration) instead
            return
        self.last_sample = sample
        self.samples_published += 1
        self._published_at = self._perf()
        self._answered = False

    def _write(self, torque: float) -> None:
        """Write a torque to the driver. A driver error becomes a fault."""
        enable = (self.started and self.controller_seen and not self.stopped
                  and not self.safety.supervisor.estop_latched)
        if not enable:
            torque = 0.0
        try:
            self.driver.write_torque(torque, enable=enable)
            self.torque_sent = torque
        except DriverError as exc:
            self._set_driver_error(str(exc))

    def _set_driver_error(self, message: str) -> None:
        now = self._steady()
        if message and message != self.driver_error:
            self.driver_errors += 1
        if message and not self.driver_error:
            self._driver_error_since = now
        self.driver_error = message
        # Zero torque at once while it lasts; it latches once it lasted device_silence_latch
        # with the drive enabled before (a device still starting needs no reset, and a host
        # starved for a moment on a loaded machine looks like a short silence).
        # Measured from the last sample, not from the first error the loop noticed (errors come
        # one per driver timeout, so that would add up to a timeout to the latch).
        since = self._driver_error_since if self._last_sample_at is None else self._last_sample_at
        latch = (self.controller_seen and bool(message)
                 and now - since >= self.device_silence_latch)
        if latch:
            message = (f"no sample for {now - since:.3f} s >= device_silence_latch "
                       f"{self.device_silence_latch:g} s: {message}")
        self.safety.supervisor.set_condition("device", message, latch=latch)

    def _report_output(self, out) -> None:
        if self._holding_zero and not out.watchdog_tripped:
            self._log.info("commands arriving: applying them")
        self._holding_zero = out.watchdog_tripped
        s = self.safety.supervisor
        if (out.watchdog_tripped and s.counters.commands_accepted
                and self._throttle.ready("watchdog", 1.0)):
            self._log.warning(
                f"watchdog: no valid torque_command for "
                f"{s.command_age(self._steady()) * 1e3:.0f} ms "
                f"(> {self.safety.limits.watchdog_timeout * 1e3:.0f} ms): zero torque")
        if out.position_limited and self._throttle.ready("position_limit", 1.0):
            self._log.error(f"soft limit: {s.latched.get('soft_limit', '')}: zero torque, "
                            "drive disabled until reset_estop")

    def _deadline_exceeded(self, now: float) -> bool:
        """Account the period that ends at ``now``; past the budget, stop at zero torque (True)."""
        with self.lock:
            if self.deadline is None or not self.started or self.stopped:
                return False
            self.deadline.period_ended(now, self._answered)
            reason = self.deadline.exceeded
            if reason is None:
                return False
            self.failure = reason
            self.safety.supervisor.set_fault(reason)
            self.finish(exit_code=DEADLINE_EXIT)
        self._log.error(f"{reason}: zero torque, stopping; the run is not valid")
        return True

    # -- ending ---------------------------------------------------------------------------------
    def finish(self, exit_code: int = 0) -> None:
        """End the run (lock held or not): zero torque from now on."""
        with self.lock:
            self._write(0.0)
            self.stopped = True
            self.exit_code = exit_code

    def fail(self, exc: BaseException) -> None:
        """An unexpected error: zero torque, close the driver, stop (``exit_code`` 1)."""
        if self._on_failure is None:
            traceback.print_exc()
        with self.lock:
            self.failure = str(exc)
            self.safety.supervisor.set_fault(f"internal error: {exc!r}")
            self._write(0.0)
            self.stopped = True
            self.exit_code = 1
            self.close()
        if self._on_failure is not None:
            self._on_failure(exc)
        else:
            self._log.error(f"plant loop failed, torque zeroed, driver closed, stopping: {exc!r}")

    def close(self) -> None:
        """Zero torque and release the driver, once."""
        with self.lock:
            if self._closed:
                return
            self._closed = True
            self._write(0.0)
            self.driver.close()

    def shutdown(self, join_timeout_s: float = 2.0) -> None:
        """Zero torque, stop the loop thread, close the driver."""
        with self.lock:
            self.stopped = True
            self._write(0.0)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=join_timeout_s)
        self.close()
