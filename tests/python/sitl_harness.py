"""The real autopilots for the end-to-end tests: ArduCopter SITL and PX4 SIH from ``../shared/sitl``
(see its README), an independent pymavlink listener on a second MAVLink port of the autopilot,
and the executor as it ships (``diffwam-exec --mavlink``, a process of its own).

The listener is the tests' witness: it records the autopilot's own LOCAL_POSITION_NED, landed
state and mode on a link the executor does not use, so that what the vehicle did is measured
independently of the executor's record. The record is used for one thing only: when the stages
changed (its telemetry channel maps the executor's clock to the autopilot's boot time, the
listener's time base).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink import mavutil

from diffwam_exec.record import flight_quality
from diffwam_exec.record.flight_record import read_record

mavlink = mavutil.mavlink

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SITL_DIR = os.environ.get("DIFFWAM_SITL_DIR", os.path.join(os.path.dirname(REPO), "shared", "sitl"))


def sitl_missing_reason() -> str | None:
    """Why the real autopilots cannot be flown here, None if they can."""
    for launcher in ("run-arducopter", "run-px4-sih"):
        if not os.access(os.path.join(SITL_DIR, launcher), os.X_OK):
            return (f"no real autopilots at {SITL_DIR} (ArduCopter SITL and PX4 SIH, see 'Flying a real "
                    "autopilot' in the README; DIFFWAM_SITL_DIR points elsewhere)")
    return None


@dataclass
class Sample:
    t_boot_s: float
    p_ned: np.ndarray
    v_ned: np.ndarray
    t_arrival_s: float = 0.0  # time.monotonic() when read: the autopilot's send delays, beside the executor's


@dataclass
class Listener:
    """Records the autopilot's LOCAL_POSITION_NED (with its boot-time stamps), landed state and
    heartbeats, on its own MAVLink connection, in a thread."""

    url: str
    samples: list[Sample] = field(default_factory=list)
    landed_state: int | None = None
    base_mode: int = 0
    system_id: int | None = None  # the autopilot's, from its first heartbeat (PX4 instance N is N + 1)

    def __post_init__(self) -> None:
        self.connection = mavutil.mavlink_connection(self.url, source_system=245, source_component=190)
        self._stop = threading.Event()
        self._lock = threading.RLock()  # predicates of wait_for read through latest()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        t_request = 0.0
        while not self._stop.is_set():
            if time.monotonic() - t_request > 2.0:  # until the stream is there (and after any reboot)
                t_request = time.monotonic()
                self.connection.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                for message_id, rate_hz in ((32, 20.0), (245, 2.0)):
                    self.connection.mav.command_long_send(self.system_id or 0, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                          0, message_id, 1e6 / rate_hz, 0, 0, 0, 0, 0)
            try:
                message = self.connection.recv_match(blocking=True, timeout=0.1)
            except (OSError, ConnectionError):
                time.sleep(0.1)
                continue
            if message is None or message.get_srcComponent() != 1:
                continue
            kind = message.get_type()
            if self.system_id is None and kind == "HEARTBEAT" and message.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                self.system_id = message.get_srcSystem()
                t_request = 0.0  # ask for the streams now that the target is known
            if message.get_srcSystem() != self.system_id:
                continue
            if kind == "LOCAL_POSITION_NED":
                with self._lock:
                    self.samples.append(Sample(message.time_boot_ms * 1e-3, np.array([message.x, message.y, message.z]),
                                               np.array([message.vx, message.vy, message.vz]),
                                               time.monotonic()))
            elif kind == "EXTENDED_SYS_STATE":
                self.landed_state = message.landed_state
            elif kind == "HEARTBEAT" and message.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                self.base_mode = message.base_mode

    def latest(self) -> Sample:
        with self._lock:
            return self.samples[-1]

    def between(self, t0_boot_s: float, t1_boot_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, p, v) of the samples stamped in [t0, t1] (autopilot boot time, s)."""
        with self._lock:
            chosen = [s for s in self.samples if t0_boot_s <= s.t_boot_s <= t1_boot_s]
        return (np.array([s.t_boot_s for s in chosen]), np.array([s.p_ned for s in chosen]).reshape(-1, 3),
                np.array([s.v_ned for s in chosen]).reshape(-1, 3))

    def arrival_lag_s(self, t0_monotonic_s: float, t1_monotonic_s: float, window_s: float = 5.0) -> float:
        """How much later than the best of the ``window_s`` before it an autopilot message that
        arrived in [t0, t1] (``time.monotonic()``) reached this listener, at most (s): its stamp
        and its arrival go together on loopback (10-54 ms in quiet flights), so a large lag is
        the machine stalled, the autopilot's threads or this process, never the executor. Against
        a window, not the whole flight: a clock drifting between the two adds nothing."""
        with self._lock:
            samples = [(s.t_arrival_s, s.t_arrival_s - s.t_boot_s) for s in self.samples
                       if t0_monotonic_s - window_s <= s.t_arrival_s <= t1_monotonic_s]
        best: deque = deque()  # (arrival, lag), increasing lags: the window's minimum first
        worst = 0.0
        for arrival, lag in samples:
            while best and best[-1][1] >= lag:
                best.pop()
            best.append((arrival, lag))
            while best[0][0] < arrival - window_s:
                best.popleft()
            if arrival >= t0_monotonic_s:
                worst = max(worst, lag - best[0][1])
        return worst

    def wait_for(self, predicate, timeout_s: float, what: str) -> float:
        """Waits until ``predicate(listener)`` holds; returns how long that took (s)."""
        start = time.monotonic()
        while time.monotonic() < start + timeout_s:
            with self._lock:
                ready = bool(self.samples) and predicate(self)
            if ready:
                return time.monotonic() - start
            time.sleep(0.1)
        raise AssertionError(f"listener: {what} not seen within {timeout_s:.0f} s")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.connection.close()


class Autopilot:
    """One SITL process started by its launcher; ``stop()`` ends it."""

    def __init__(self, launcher: str, *args: str) -> None:
        self.instance = args[args.index("--instance") + 1] if "--instance" in args else "0"
        started = subprocess.run([os.path.join(SITL_DIR, launcher), *args], capture_output=True, text=True,
                                 timeout=120)
        if started.returncode != 0:
            raise RuntimeError(f"{launcher} failed: {started.stderr}")
        self.pid = int(started.stdout.split()[-1])
        match = re.search(r"working directory (\S+?),", started.stderr)
        self.workdir = match.group(1) if match else ""

    def shell(self, *command: str) -> subprocess.CompletedProcess:
        """A PX4 shell command of this instance (``commander arm``), from its working directory."""
        env = dict(os.environ, PATH=os.path.join(self.workdir, "bin") + os.pathsep + os.environ["PATH"])
        return subprocess.run([os.path.join(self.workdir, "bin", f"px4-{command[0]}"), "--instance", self.instance,
                               *command[1:]], cwd=self.workdir, env=env, capture_output=True, text=True, timeout=30)

    def log_lines(self) -> list[str]:
        """The autopilot's own log (PX4's px4.log, ArduCopter's sitl.log), non-empty lines."""
        for name in ("px4.log", "sitl.log"):
            path = os.path.join(self.workdir, name)
            if os.path.exists(path):
                with open(path, errors="replace") as log:
                    return [line.rstrip() for line in log if line.strip()]
        return []

    def breakdown_since(self, mark: int, markers: tuple[str, ...]) -> str | None:
        """The first log line after line ``mark`` that holds one of ``markers``, None if none."""
        return next((line for line in self.log_lines()[mark:] if any(m in line for m in markers)), None)

    def log_tail(self, lines: int = 25) -> str:
        """The last ``lines`` distinct lines of the autopilot's own log, repeats counted: for a
        failing test's message."""
        folded: list[list] = []
        for line in self.log_lines():
            if folded and folded[-1][0] == line:
                folded[-1][1] += 1
            else:
                folded.append([line, 1])
        if not folded:
            return f"(no autopilot log in {self.workdir!r})"
        return "\n".join(line + (f"  (x{count})" if count > 1 else "") for line, count in folded[-lines:])

    def stop(self) -> None:
        try:
            os.kill(self.pid, signal.SIGTERM)
            for _ in range(50):
                os.kill(self.pid, 0)
                time.sleep(0.1)
            os.kill(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


# A flight on a machine that stalled: the autopilot's messages reached the listener this late
# (s; 10-20 ms in quiet flights), or the hypervisor took this share of the CPUs' time.
STALL_LAG_S = 0.1
STALL_STEAL_FRACTION = 0.05


@dataclass(frozen=True)
class MachineDuringFlight:
    """What the machine did while a flight ran, measured outside the executor."""

    wall_s: float
    steal_s: float
    listener_lag_s: float

    @property
    def steal_fraction(self) -> float:
        return self.steal_s / max(1e-9, self.wall_s * (os.cpu_count() or 1))

    @property
    def stalled(self) -> bool:
        return self.listener_lag_s >= STALL_LAG_S or self.steal_fraction >= STALL_STEAL_FRACTION

    def __str__(self) -> str:
        return (f"{self.steal_s:.1f} s of the CPUs' {self.wall_s * (os.cpu_count() or 1):.0f} s stolen by the host "
                f"({100 * self.steal_fraction:.1f} %), the autopilot's messages up to "
                f"{1e3 * self.listener_lag_s:.0f} ms late at the listener")


@dataclass
class ExecutorRun:
    """``diffwam-exec --mavlink`` run to its end (or killed): exit code, output and record."""

    code: int
    output: str
    record_path: str
    killed_at_boot_s: float | None = None
    machine: MachineDuringFlight | None = None  # set by the caller that measured it

    def record(self):
        return read_record(self.record_path)

    def stage_boot_times(self) -> dict[int, float]:
        """When each stage completed, autopilot boot time (s), through the record's telemetry."""
        record = self.record()
        telemetry = record.on("telemetry")
        t_exec = np.array([t for t, _ in telemetry])
        t_boot = np.array([m["t_autopilot_s"] for _, m in telemetry])
        return {m["stage_index"]: float(np.interp(t, t_exec, t_boot)) for t, m in record.on("stage")
                if m["event"] == "completed"}

    def start_boot_time(self) -> float:
        """When the mission started (the executor's core took over, after any take-off),
        autopilot boot time (s)."""
        record = self.record()
        telemetry = record.on("telemetry")
        t_exec = np.array([t for t, _ in telemetry])
        t_boot = np.array([m["t_autopilot_s"] for _, m in telemetry])
        return float(np.interp(record.on("config")[0][0], t_exec, t_boot))


def fly(url: str, config_text: str, mission: str, tmp_path, name: str, duration_s: float = 200.0,
        kill_when=None, listener: Listener | None = None) -> ExecutorRun:
    """Run the executor on ``url`` with a config file holding ``config_text``. ``kill_when``: a
    predicate on the output so far; once true the executor is killed with SIGKILL (the
    listener's latest stamp is kept as the kill time)."""
    config_path = tmp_path / f"{name}.toml"
    config_path.write_text(config_text)
    record_path = str(tmp_path / f"{name}.mcap")
    process = subprocess.Popen([sys.executable, "-m", "diffwam_exec.cli", "--mavlink", url, "--config",
                                str(config_path), "--mission", mission, "--duration", str(duration_s),
                                "--record", record_path], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    killed_at = None
    for line in process.stdout:
        lines.append(line)
        if kill_when is not None and killed_at is None and kill_when("".join(lines)):
            process.send_signal(signal.SIGKILL)
            killed_at = listener.latest().t_boot_s if listener is not None else None
            break
    code = process.wait(timeout=duration_s + 60.0)
    return ExecutorRun(code, "".join(lines), record_path, killed_at)


def horizontal_speed(v: np.ndarray) -> np.ndarray:
    return flight_quality.horizontal_speed(v)


def reversals(t: np.ndarray, v: np.ndarray) -> int:
    """Episodes where the horizontal velocity turns more than 120 degrees within 1 s while
    moving faster than 0.2 m/s (``diffwam_exec.record.flight_quality``, the flight-quality issue's
    definition)."""
    return len(flight_quality.reversal_episodes(t, v))
