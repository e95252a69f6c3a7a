"""Identification experiments: free decay, torque chirp, PRBS around an operating angle (ROS-free).

Each experiment holds the hub at an operating angle with a soft PD hold (a holding controller)
and adds an excitation torque to the hold's command:

- ``decay``: a short torque pulse (a tap), then the hold alone: the link rings down freely;
- ``chirp``: a sine sweeping logarithmically from ``f0`` to ``f1``;
- ``prbs``: a pseudo-random binary sequence (maximum-length, 9-bit LFSR, seeded start);
- ``ramps``: the hold's set-point moves back and forth around the operating angle, each way
  first slowly and then four times as fast (:data:`RAMPS_SEGMENTS`), the rigid link's inertia
  torque fed forward: the hub turns at distinct constant speeds in both directions, so the
  Coulomb friction (a constant torque against the motion) and the viscous one (proportional to
  the speed) change apart.

The amplitudes come from the link: each signal is first run through the linear model with the
hold closed around it (``amplitude_for``) and scaled so that the hub stays within ``+-q_margin_deg``
of +-20 deg and the strain within half of the gauge's range; the whole command
(hold feed-forward, the hold's feedback to the motion, and excitation) within 80 % of the torque
limit, which the rig (or the hardware bridge) enforces anyway.

:func:`run_experiment` runs one on the simulated rig and returns the recorded samples;
:func:`write_bag` stores them as a rosbag2 with the topics the plant publishes (``joint_states``,
``strain``), so ``flexlink-identify`` reads offline runs and recorded rig runs alike;
:func:`read_bag` reads either back.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Sequence

import numpy as np

from flexlink_model import FlexibleLinkModel, LinkParameters

__all__ = ["Experiment", "IDENTIFY_PRESET", "HoldController", "excitation", "amplitude_for",
           "ExcitationPolicy", "EXPERIMENT_PRESETS", "experiments_from", "distinct_samples",
           "run_experiment", "Recording", "write_bag", "read_bag", "HUB_LIMIT_DEG",
           "GAUGE_RANGE_VOLTS", "run_preset", "reference", "random_rig"]

#: The identification runs keep the hub inside +-20 deg (the rig's range is +-25 deg).
HUB_LIMIT_DEG = 20.0
#: Output range of the strain amplifier [V] (HBM KWS 3073 class: +-10 V).
GAUGE_RANGE_VOLTS = 10.0
KINDS = ("decay", "chirp", "prbs", "ramps")


@dataclass(frozen=True)
class Experiment:
    """One identification experiment.

    Attributes
    ----------
    kind : {"decay", "chirp", "prbs", "ramps"}
    q_op_deg : float
        Operating angle the hold keeps [deg], |q_op| < 20 (ramps: the centre of the motion).
    duration_s : float
        ramps: at least 3 s (0.2 s at rest, the segments, 0.8 s of ring-down).
    f0_hz, f1_hz : float
        Chirp band (chirp) or PRBS bit rate f1 (prbs, bit time 1 / f1).
    pulse_s : float
        Pulse length of the decay's tap [s].
    amplitude_nm : float or None
        Excitation amplitude [N m]; None: chosen from the link by :func:`amplitude_for`.
    seed : int
        PRBS start state (1..511).
    """

    kind: str
    q_op_deg: float = 5.0
    duration_s: float = 6.0
    f0_hz: float = 0.3
    f1_hz: float = 60.0
    pulse_s: float = 0.01
    amplitude_nm: float | None = None
    seed: int = 1

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"experiment kind {self.kind!r}: expected one of {KINDS}")
        if not (math.isfinite(self.q_op_deg) and abs(self.q_op_deg) < HUB_LIMIT_DEG):
            raise ValueError(f"q_op_deg = {self.q_op_deg}: must lie inside +-{HUB_LIMIT_DEG} deg")
        if not (math.isfinite(self.duration_s) and 0.5 <= self.duration_s <= 600):
            raise ValueError(f"duration_s = {self.duration_s}: allowed 0.5 <= duration_s <= 600")
        if not (0 < self.f0_hz < self.f1_hz <= 500):
            raise ValueError(f"f0_hz = {self.f0_hz}, f1_hz = {self.f1_hz}: allowed "
                             f"0 < f0_hz < f1_hz <= 500")
        if not (0 < self.pulse_s < self.duration_s):
            raise ValueError(f"pulse_s = {self.pulse_s}: allowed 0 < pulse_s < duration_s")
        if self.amplitude_nm is not None and not (math.isfinite(self.amplitude_nm)
                                                  and self.amplitude_nm > 0):
            raise ValueError(f"amplitude_nm = {self.amplitude_nm}: must be > 0 (or None: "
                             f"chosen from the link)")
        if self.kind == "ramps" and self.duration_s < 3.0:
            raise ValueError(f"duration_s = {self.duration_s}: ramps need at least 3 s (0.2 s "
                             f"at rest, the segments, 0.8 s of ring-down)")
        if not (1 <= int(self.seed) <= 511):
            raise ValueError(f"seed = {self.seed}: the PRBS start state must be in 1..511")


#: The preset ``identify``: a tap at one angle, then a chirp and a PRBS at two others, so that
#: the gravity moment (known from geometry and mass) separates torque gain, offset and inertia.
#: The ``ramps`` kind is not in it: added to it on the test rig (random_rig 2026) it leaves the
#: frictions' linearised correlation at -0.96 (`tools/friction_separability.py`), and their
#: error there is the fit's, not the data's (docs/identification-uncertainty.md): with the hub
#: compared against the counts read (identify.outside_count) the preset alone gives the viscous
#: friction within 4.4 % on the five named rigs.
IDENTIFY_PRESET: tuple[Experiment, ...] = (
    Experiment("decay", q_op_deg=0.0, duration_s=4.0),
    Experiment("chirp", q_op_deg=8.0, duration_s=8.0),
    Experiment("prbs", q_op_deg=-8.0, duration_s=6.0, f1_hz=100.0, seed=77),
)


#: Named sequences of experiments (``flexlink-bringup --experiment NAME``).
EXPERIMENT_PRESETS: dict[str, tuple[Experiment, ...]] = {"identify": IDENTIFY_PRESET}


def experiments_from(name_or_file: str | Path) -> tuple[Experiment, ...]:
    """The experiments of a preset name (:data:`EXPERIMENT_PRESETS`) or of a YAML file
    ``experiments: [{kind: chirp, q_op_deg: 8, duration_s: 8}, ...]`` (keys: the fields of
    :class:`Experiment`)."""
    if str(name_or_file) in EXPERIMENT_PRESETS:
        return EXPERIMENT_PRESETS[str(name_or_file)]
    path = Path(name_or_file)
    if path.suffix not in (".yaml", ".yml"):
        raise ValueError(f"experiment {str(name_or_file)!r}: expected a preset "
                         f"({', '.join(EXPERIMENT_PRESETS)}) or a .yaml file")
    import yaml
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"experiment file {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"experiment file {path}: not valid YAML: {exc}") from None
    items = data.get("experiments") if isinstance(data, dict) else None
    if not isinstance(items, list) or not items:
        raise ValueError(f"experiment file {path}: expected 'experiments:' with a non-empty "
                         "list of experiments")
    known = {f.name for f in fields(Experiment)}
    out = []
    for i, item in enumerate(items):
        if not isinstance(item, dict) or set(item) - known:
            extra = sorted(set(item) - known) if isinstance(item, dict) else item
            raise ValueError(f"experiment file {path}, entry {i}: unknown {extra!r}; allowed "
                             f"keys: {', '.join(sorted(known))}")
        try:
            out.append(Experiment(**item))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"experiment file {path}, entry {i}: {exc}") from None
    return tuple(out)


class HoldController:
    """PD hold around ``q_op`` plus its gravity feed-forward, on the measured angle and speed.

    Tuned from the link's rigid inertia J: natural frequency ``hold_hz`` (1 Hz: well below the
    first bending mode of any link we expect, so the hold does not fight the vibration) and
    damping ratio 0.5. The speed gain acts, at high frequency, on the hub's own small inertia
    through the sample-and-hold: where the sampled loop (linear model at ``q_op``, period
    ``dt``) would be unstable, the speed gain is halved until it is not.
    """

    def __init__(self, model: FlexibleLinkModel, q_op: float, hold_hz: float = 1.0,
                 zeta: float = 0.5, dt: float = 1e-3):
        p = model.params
        j = p.rigid_inertia
        w = 2 * math.pi * hold_hz
        self.kp = j * w * w
        self.kd = 2 * zeta * j * w
        self.q_op = q_op
        self.feed_forward = model.equilibrium(q_op).torque
        lin = model.linearize(q_op).discretize(dt)
        nq = model.q_index
        for _ in range(8):
            gain = np.zeros(lin.A.shape[0])
            gain[nq], gain[-1] = self.kp, self.kd
            if np.max(np.abs(np.linalg.eigvals(lin.A - np.outer(lin.B[:, 0], gain)))) < 0.99999:
                break
            self.kd *= 0.5
        else:
            raise ValueError("no stable hold found for this link at this sample time")

    def command(self, position: float, velocity: float) -> float:
        return self.feed_forward - self.kp * (position - self.q_op) - self.kd * velocity


def _prbs(n: int, bit_steps: int, seed: int) -> np.ndarray:
    """+-1 maximum-length sequence from a 9-bit Fibonacci LFSR (taps 9, 5), each bit held for
    ``bit_steps`` samples."""
    state = int(seed) & 0x1FF or 1
    out = np.empty(n)
    bit = 1.0
    for k in range(n):
        if k % bit_steps == 0:
            new = ((state >> 8) ^ (state >> 4)) & 1
            state = ((state << 1) | new) & 0x1FF
            bit = 1.0 if new else -1.0
        out[k] = bit
    return out


#: Time the ramps spend at rest before the first segment and after the last [s].
RAMPS_LEAD_S, RAMPS_TAIL_S = 0.2, 0.8


#: The ramps' speed profile: (speed, share of the moving time) per segment. Each direction
#: turns first slowly then four times as fast, with no reversal between the two: the Coulomb
#: torque stays while the viscous one changes by a factor 4. (Measured on the test rig through
#: the output-error fit's sensitivities, the two estimates from this run alone still correlate
#: at -0.98: the hold's 1 Hz loop filters both torques alike; docs/identification-uncertainty.md.)
RAMPS_SEGMENTS = ((-1.0, 0.2), (-4.0, 0.05), (1.0, 0.4), (4.0, 0.1), (-1.0, 0.2), (-4.0, 0.05))


def _ramps_shape(exp: Experiment, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(angle, speed, acceleration) of the ramps' set-point, per sample, scaled so that the
    acceleration peaks at 1: the speeds of :data:`RAMPS_SEGMENTS` between a rest of
    ``RAMPS_LEAD_S`` and one of ``RAMPS_TAIL_S``, smoothed over 0.1 s (a Hann window) so the
    corners ask a finite torque; the segments' constant-speed middles stay."""
    n = int(round(exp.duration_s / dt))
    moving = exp.duration_s - RAMPS_LEAD_S - RAMPS_TAIL_S
    shares = np.array([share for _, share in RAMPS_SEGMENTS])
    ends = RAMPS_LEAD_S + moving * np.cumsum(shares) / shares.sum()
    t = np.arange(n) * dt
    speed = np.zeros(n)
    start = RAMPS_LEAD_S
    for (v, _), end in zip(RAMPS_SEGMENTS, ends):
        speed[(t >= start) & (t < end)] = v
        start = end
    width = max(3, int(round(0.1 / dt)) | 1)
    window = np.hanning(width + 2)[1:-1]
    speed = np.convolve(speed, window / window.sum(), mode="same")
    angle = np.concatenate([[0.0], np.cumsum(speed[:-1]) * dt])
    accel = np.gradient(speed, dt)
    peak = float(np.max(np.abs(accel)))
    return angle / peak, speed / peak, accel / peak


def reference(exp: Experiment, dt: float, amplitude: float, inertia: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """(angle [rad], speed [rad/s]) the hold follows, relative to the operating angle, per
    sample: zero but for ``ramps``, whose set-point moves so that a rigid link of ``inertia``
    [kg m^2] needs ``amplitude`` [N m] at the peak of its acceleration (the excitation torque
    of :func:`excitation`, fed forward)."""
    n = int(round(exp.duration_s / dt))
    if exp.kind != "ramps":
        return np.zeros(n), np.zeros(n)
    angle, speed, _ = _ramps_shape(exp, dt)
    return amplitude * angle / inertia, amplitude * speed / inertia


def excitation(exp: Experiment, dt: float, amplitude: float = 1.0) -> np.ndarray:
    """The excitation torque [N m] at the samples k dt, k = 0 .. duration/dt - 1 (ramps: the
    feed-forward of the rigid link's inertia torque along :func:`reference`)."""
    n = int(round(exp.duration_s / dt))
    t = np.arange(n) * dt
    if exp.kind == "ramps":
        return amplitude * _ramps_shape(exp, dt)[2]
    if exp.kind == "decay":
        # The tap comes after 0.2 s of hold, so the record starts at rest.
        return np.where((t >= 0.2) & (t < 0.2 + exp.pulse_s), amplitude, 0.0)
    if exp.kind == "chirp":
        # Logarithmic sweep: equal time per octave, so the low (rigid) and high (bending)
        # frequencies get the same share. Ramped in and out over 0.1 s (no step at the ends).
        k = math.log(exp.f1_hz / exp.f0_hz) / exp.duration_s
        phase = 2 * math.pi * exp.f0_hz * (np.exp(k * t) - 1.0) / k
        ramp = np.clip(np.minimum(t, exp.duration_s - t) / 0.1, 0.0, 1.0)
        return amplitude * ramp * np.sin(phase)
    bit_steps = max(1, int(round(1.0 / (exp.f1_hz * dt))))
    sig = _prbs(n, bit_steps, exp.seed)
    sig[t < 0.2] = 0.0
    return amplitude * sig


def _linear_peaks(model: FlexibleLinkModel, exp: Experiment, dt: float) -> tuple[float, float, float]:
    """Peak |q - q_op| [rad], peak |strain change| and peak |torque - hold's feed-forward| [N m]
    for a unit excitation, through the linear model at q_op with the PD hold closed around it.
    The torque counts the hold's own feedback (its answer to the motion the excitation makes),
    not only the excitation: that feedback is what drove the PRBS into saturation."""
    q_op = math.radians(exp.q_op_deg)
    lin = model.linearize(q_op).discretize(dt)
    hold = HoldController(model, q_op, dt=dt)
    nq = model.q_index
    x = np.zeros(lin.A.shape[0])
    sig = excitation(exp, dt, 1.0)
    ref_q, ref_v = reference(exp, dt, 1.0, model.params.rigid_inertia)
    peak_q = peak_s = peak_u = 0.0
    for u_ex, rq, rv in zip(sig, ref_q, ref_v):
        u = -hold.kp * (x[nq] - rq) - hold.kd * (x[-1] - rv) + u_ex
        peak_u = max(peak_u, abs(u))
        x = lin.A @ x + lin.B[:, 0] * u
        peak_q = max(peak_q, abs(x[nq]))
        peak_s = max(peak_s, abs(float(lin.C_strain[0] @ x)))
    return peak_q, peak_s, peak_u


#: Share of the torque limit the experiments plan for (hold + its feedback + excitation); the
#: rest is room for what the linear model misses (friction, quantised speed, nonlinearity).
TORQUE_SHARE = 0.8


def amplitude_for(model: FlexibleLinkModel, exp: Experiment, dt: float = 1e-3) -> float:
    """Excitation amplitude [N m] for ``exp`` on this link: the largest that keeps, in the
    linear model with the hold, the hub within half the room to +-20 deg, the strain within
    half the gauge's range, and the whole command (the hold's feed-forward, its feedback and
    the excitation) within :data:`TORQUE_SHARE` of the torque limit. The halves leave room for
    what the linear model misses (friction, calibration, nonlinearity)."""
    p = model.params
    peak_q, peak_s, peak_u = _linear_peaks(model, exp, dt)
    room_q = 0.5 * (math.radians(HUB_LIMIT_DEG) - abs(math.radians(exp.q_op_deg)))
    strain_range = GAUGE_RANGE_VOLTS / p.strain_gauge_gain
    hold = abs(model.equilibrium(math.radians(exp.q_op_deg)).torque)
    room_torque = TORQUE_SHARE * p.torque_limit - hold
    if room_torque <= 0:
        raise ValueError(f"holding {exp.q_op_deg} deg takes {hold:.3g} N m, too close to the "
                         f"torque limit {p.torque_limit} N m to add an excitation")
    limits = [room_torque / peak_u if peak_u > 0 else room_torque,
              room_q / peak_q if peak_q > 0 else math.inf,
              0.5 * strain_range / peak_s if peak_s > 0 else math.inf]
    return float(min(limits))


@dataclass
class Recording:
    """Samples of one experiment as the plant reports them (what a bag holds)."""

    t: np.ndarray          # sample times [s]
    position: np.ndarray   # encoder angle [rad]
    velocity: np.ndarray   # filtered speed [rad/s]
    effort: np.ndarray     # torque commanded to the drive [N m] (held over the next period)
    strain: np.ndarray     # measured strain, bias removed
    meta: dict = field(default_factory=dict)


class ExcitationPolicy:
    """What answers the plant's samples during an experiment: hold + excitation, saturated.

    The same policy runs offline (:func:`run_experiment`) and behind the rig's topics
    (``excitation_node``), so a recorded run and an offline one command alike for alike
    samples. Sample k is the one taken k periods after the experiment's first sample.

    Parameters
    ----------
    model : FlexibleLinkModel
        The link as the user knows it (nominal): it sets the hold and the amplitude.
    exp : Experiment
    dt : float
        Sample period [s].
    """

    def __init__(self, model: FlexibleLinkModel, exp: Experiment, dt: float):
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt}: the sample period must be > 0")
        self.experiment = exp
        self.amplitude = (exp.amplitude_nm if exp.amplitude_nm is not None
                          else amplitude_for(model, exp, dt))
        self.signal = excitation(exp, dt, self.amplitude)
        self.reference, self.reference_speed = reference(exp, dt, self.amplitude,
                                                         model.params.rigid_inertia)
        self.hold = HoldController(model, math.radians(exp.q_op_deg), dt=dt)
        self.torque_limit = float(model.params.torque_limit)

    @property
    def samples(self) -> int:
        """Number of samples the experiment answers."""
        return len(self.signal)

    def command(self, k: int, position: float, velocity: float) -> float | None:
        """Torque [N m] answering sample ``k`` (hub angle [rad], speed [rad/s]); None once
        the experiment is over (k >= :attr:`samples`)."""
        if k < 0:
            raise ValueError(f"sample index {k}: must be >= 0")
        if k >= len(self.signal):
            return None
        u = (self.hold.command(position - self.reference[k], velocity - self.reference_speed[k])
             + self.signal[k])
        return float(min(max(u, -self.torque_limit), self.torque_limit))


def run_experiment(model: FlexibleLinkModel, exp: Experiment, *, rig_config=None) -> Recording:
    """Run ``exp`` on the simulated rig (hold + excitation) and record what the plant reports."""
    from .rig import RigConfig, SimulatedRig
    rig = SimulatedRig(model, rig_config if rig_config is not None else RigConfig())
    dt = rig.config.dt
    policy = ExcitationPolicy(model, exp, dt)
    amp = policy.amplitude
    s = rig.reset(math.radians(exp.q_op_deg))
    n = policy.samples
    rec = np.empty((n, 5))
    for k in range(n):
        cmd = rig.saturate(policy.command(k, s.position, s.velocity))
        # The sample and the command that answers it: effort is the command held over the next
        # period (the plant reports it with the next sample; here it is aligned with its input).
        rec[k] = (s.t, s.position, s.velocity, cmd, s.strain)
        s = rig.step(cmd)
    return Recording(rec[:, 0], rec[:, 1], rec[:, 2], rec[:, 3], rec[:, 4],
                     meta={"kind": exp.kind, "q_op_deg": exp.q_op_deg, "amplitude_nm": amp,
                           "dt": dt})


def write_bag(rec: Recording, path: str | Path, namespace: str = "") -> None:
    """Write ``rec`` as a rosbag2 (sqlite3) with ``joint_states`` and ``strain``, as the plant
    publishes them: each sample carries the torque in force during the period that ends at it,
    so the command ``effort[k]`` (applied over [t_k, t_k+1)) goes with sample k + 1."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Float64 = ts.types["std_msgs/msg/Float64"]
    prefix = f"/{namespace.strip('/')}" if namespace.strip("/") else ""
    writer = Writer(Path(path), version=9)
    writer.open()
    try:
        js = writer.add_connection(f"{prefix}/joint_states", JointState.__msgtype__, typestore=ts)
        st = writer.add_connection(f"{prefix}/strain", Float64.__msgtype__, typestore=ts)
        applied = np.concatenate([[rec.effort[0]], rec.effort[:-1]])
        for k in range(len(rec.t)):
            ns = int(round(rec.t[k] * 1e9))
            msg = JointState(header=Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9),
                                           frame_id=""),
                             name=["hub"], position=np.array([rec.position[k]]),
                             velocity=np.array([rec.velocity[k]]), effort=np.array([applied[k]]))
            writer.write(js, ns, ts.serialize_cdr(msg, JointState.__msgtype__))
            writer.write(st, ns, ts.serialize_cdr(Float64(data=float(rec.strain[k])),
                                                  Float64.__msgtype__))
    finally:
        writer.close()


def read_bag(path: str | Path) -> Recording:
    """Read ``joint_states`` and ``strain`` of a plant's bag (any namespace) back into a
    :class:`Recording`, with ``effort[k]`` re-aligned as the command applied after sample k."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    path = Path(path)
    if not path.exists():
        raise ValueError(f"bag {path} does not exist")
    t, pos, vel, eff, strain = [], [], [], [], []
    with Reader(path) as reader:
        names = {c.topic for c in reader.connections}
        js = [c for c in reader.connections if c.topic.endswith("/joint_states")
              or c.topic == "joint_states"]
        sc = [c for c in reader.connections if c.topic.split("/")[-1] == "strain"]
        if len(js) != 1 or len(sc) != 1:
            raise ValueError(f"bag {path}: expected one joint_states and one strain topic, "
                             f"found {sorted(names)}")
        for conn, _, raw in reader.messages(connections=js + sc):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            if conn in js:
                t.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
                pos.append(float(msg.position[0]))
                vel.append(float(msg.velocity[0]) if len(msg.velocity) else math.nan)
                eff.append(float(msg.effort[0]))
            else:
                strain.append(float(msg.data))
    if len(strain) != len(t):
        raise ValueError(f"bag {path}: {len(t)} joint_states and {len(strain)} strain messages: "
                         f"expected one strain per sample")
    keep = distinct_samples(np.array(t))
    t, pos, vel, eff, strain = (list(np.asarray(a)[keep]) for a in (t, pos, vel, eff, strain))
    if len(t) < 10:
        raise ValueError(f"bag {path}: {len(t)} distinct samples: expected at least 10")
    eff = np.array(eff)
    command = np.concatenate([eff[1:], eff[-1:]])
    return Recording(np.array(t), np.array(pos), np.array(vel), command, np.array(strain),
                     meta={"bag": str(path)})


def distinct_samples(stamps: np.ndarray) -> np.ndarray:
    """Indices of the first message of each sample: a lock-step simulator that got no answer in
    time publishes the same sample again (same stamp, with its strain), and a bag holds both."""
    stamps = np.asarray(stamps, dtype=float)
    if stamps.ndim != 1:
        raise ValueError(f"stamps: expected a 1-D array, got shape {stamps.shape}")
    if stamps.size == 0:
        return np.arange(0)
    return np.concatenate([[0], np.flatnonzero(np.diff(stamps) != 0) + 1])


def run_preset(model: FlexibleLinkModel, out_dir: str | Path,
               experiments: Sequence[Experiment] = IDENTIFY_PRESET, *, seed: int = 0) -> list[Path]:
    """Run the ``identify`` sequence offline and write one bag per experiment under ``out_dir``."""
    from .rig import RigConfig
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, exp in enumerate(experiments):
        rec = run_experiment(model, exp, rig_config=RigConfig(seed=seed + i))
        p = out_dir / f"{i:02d}-{exp.kind}"
        write_bag(rec, p)
        paths.append(p)
    return paths


def random_rig(nominal: LinkParameters, seed: int) -> LinkParameters:
    """A synthetic rig of known truth around ``nominal``, drawn with ``seed``: EJ +-10 % (Young's
    modulus with it, the section as measured), alpha and beta +-30 %, hub inertia +-30 %, torque
    gain +-10 %, viscous friction 0.01-0.05 N m s, Coulomb friction 0.02-0.1 N m and torque
    offset +-0.1 N m (the size a direct drive shows). The rigs of the identification tests
    and of the coverage study (``tools/identification_coverage.py``)."""
    rng = np.random.default_rng(seed)
    f = lambda lo, hi: 1 + rng.uniform(lo, hi)  # noqa: E731
    ej = nominal.flexural_stiffness * f(-0.1, 0.1)
    return nominal.replace(
        flexural_stiffness=ej, young_modulus=nominal.young_modulus * ej / nominal.flexural_stiffness,
        rayleigh_alpha=nominal.rayleigh_alpha * f(-0.3, 0.3),
        rayleigh_beta=nominal.rayleigh_beta * f(-0.3, 0.3),
        hub_inertia=nominal.hub_inertia * f(-0.3, 0.3),
        hub_viscous_friction=rng.uniform(0.01, 0.05), hub_coulomb_friction=rng.uniform(0.02, 0.1),
        torque_gain=f(-0.1, 0.1), torque_offset=rng.uniform(-0.1, 0.1))
