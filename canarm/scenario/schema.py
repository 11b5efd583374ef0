"""The scenario schema: one frozen msgspec Struct per section, each field typed, constrained
(`msgspec.Meta`) and described.  This module is the one home of every key, its default, its
form and its meaning: the loader (`canarm.scenario.loader`) validates against it, `canarm
schema` exports it as JSON Schema, and the key table of docs/scenarios.md is generated from it.

Why msgspec and not pydantic: every ``canarm run`` pays the import and one validation.
``benchmarks/schema_import.py`` generates this schema for both libraries and times, in fresh
interpreters (median of 21), the import of the library with the schema's definition, then
the first validation of the paper scenario:

    msgspec 0.23    import + schema  30.8 ms   first validation 0.70 ms
    pydantic 2.14   import + schema 109.0 ms   first validation 0.12 ms

pydantic compiles its validators when a model is defined, msgspec on first use; in all,
msgspec costs a ``canarm`` process about 78 ms less.

Annotations a field may carry in ``Meta(extra=...)``, read by the loader:

- ``per_joint``: a list with one value per joint of the arm; a single value is used for every
  joint;
- ``joints``: a list with one entry per joint (no broadcast);
- ``broadcast``: a per-parameter mapping; a single number is used for every parameter;
- ``form``: the expected form named in an error message when the generic one (from the type and
  its bounds) would not say enough; ``{n}`` and ``{model}`` are the arm's joint count and name;
- ``unknown``: ``"key"`` to report an unknown key of a list item as an unknown key (the
  default for an item is its ``form``);
- ``default_text``: the default as the key table shows it, when the value itself would not;
- ``defaults_entry``: a mapping whose entry of that name is merged, key by key, under every
  other entry (``drives.default`` under ``drives.2``); keys are read as strings.

One module on purpose, a little over 500 lines: it is the whole scenario schema, one Struct
per section, and the JSON Schema, the key table and the loader are all read off it.
"""

from typing import Annotated, Any, Literal, Optional, Union, get_args, get_origin, get_type_hints

from msgspec import Meta, Struct, field, to_builtins

from dynamics.models import MODELS

#: The two-link arm's parameters, in the order of its parameter vector (42).
ParameterName = Literal["m1", "m2", "k1", "v1", "k2", "v2"]
FaultKind = Literal["drop", "delay", "duplicate", "reorder", "corrupt", "wrong_length", "error_frame", "bus_off",
                    "cut", "reset"]
FrameKind = Literal["SYNC", "RPDO1", "TPDO1", "TPDO2", "NMT", "HEARTBEAT", "EMCY", "SDO"]
FaultSide = Literal["controller", "drive", "both"]
Reaction = Literal["torque_off", "ramp"]
#: the models dynamics.models knows, and `urdf` (dynamics.urdf, through Pinocchio)
ArmModelName = Literal[(*MODELS, "urdf")]  # type: ignore[valid-type]

PARAMETERS: tuple[str, ...] = get_args(ParameterName)
FAULT_KINDS: tuple[str, ...] = get_args(FaultKind)
FRAME_KINDS: tuple[str, ...] = get_args(FrameKind)
FAULT_SIDES: tuple[str, ...] = get_args(FaultSide)

Positive = Annotated[float, Meta(gt=0)]
NonNegative = Annotated[float, Meta(ge=0)]
NodeId = Annotated[int, Meta(ge=1, le=127)]
Bounds = Annotated[tuple[float, float], Meta(extra={"form": "[low, high]"})]


class _Section(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    pass


class Timing(_Section):
    """How fast and how long: the control rate, the run's length, lockstep or real time."""

    rate_hz: Annotated[float, Meta(
        ge=1, le=100000, description="control rate: one SYNC, one feedback and one command per period, Hz")] = 1000.0
    duration_s: Annotated[float, Meta(gt=0, description="trajectory length, s")] = 30.0
    mode: Annotated[Literal["lockstep", "realtime"], Meta(
        description="`lockstep` (simulated time, deterministic) or `realtime` (wall-clock deadlines)")] = "lockstep"
    spin_us: Annotated[float, Meta(
        ge=0, le=1000000,
        description="real time: the spin before each deadline (the rest of the wait is a sleep), µs")] = 200.0


class Bus(_Section):
    """The CAN bus: python-can interface of a real-time run, node ids, TPDO2 period."""

    interface: Annotated[str, Meta(
        min_length=1,
        description="python-can interface of a real-time run (lockstep always uses private `virtual` "
                    "buses)")] = "virtual"
    channel: Annotated[str, Meta(min_length=1, description="its channel, e.g. vcan0 or 239.74.163.2")] = "canarm"
    bitrate: Annotated[int, Meta(
        ge=1, le=8000000, description="bit/s: for the bus-load figure and hardware interfaces")] = 1_000_000
    nodes: Annotated[tuple[NodeId, ...], Meta(
        extra={"joints": True, "form": "a list of {n} node ids (1..127), one per joint of the {model} arm"},
        description="CANopen node id per joint, distinct")] = (1, 2)
    tpdo2_every: Annotated[int, Meta(
        ge=1, le=240, description="TPDO2 (statusword, diagnostics) period, in SYNCs")] = 20
    options: Annotated[dict[str, Any], Meta(
        extra={"form": "a mapping of python-can bus options"},
        description="options passed to python-can's Bus as they are")] = field(default_factory=dict)
    buses: Annotated[tuple[Annotated["BusSpec", Meta(extra={"form": "a mapping with channel, nodes and optional bitrate"})],
                           ...], Meta(
        extra={"form": "a list of {channel, nodes, bitrate}"},
        description="several classic CAN buses, `{channel, nodes, bitrate}` each with its own SYNC "
                    "(bus.nodes is then their nodes in order; empty: the one bus of channel and nodes)")] = ()


class BusSpec(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One of several buses (``bus.buses``)."""

    channel: Annotated[str, Meta(min_length=1, description="its channel (also bus.log's interface column)")]
    nodes: Annotated[tuple[NodeId, ...], Meta(min_length=1, description="the node ids on it, in joint order")]
    bitrate: Annotated[Optional[Annotated[int, Meta(ge=1, le=8000000)]], Meta(
        description="bit/s (null: bus.bitrate)")] = None


class Arm(_Section):
    """The arm's known geometry (what the controller's model and the plant share)."""

    model: Annotated[ArmModelName, Meta(description="arm model (`dynamics.models.MODELS`)")] = "two_link"
    l1_m: Annotated[float, Meta(gt=0, description="link 1 length (known geometry), m")] = 1.0
    l2_m: Annotated[float, Meta(gt=0, description="link 2 length (known geometry), m")] = 1.0
    g_mps2: Annotated[float, Meta(ge=0, description="gravity, m/s²")] = 9.81
    urdf: Annotated[Optional[str], Meta(
        description="`urdf` model: the URDF file, relative to the scenario file, then the current directory "
                    "(`arms/ur5e.urdf` is packaged)")] = None
    joints: Annotated[Optional[tuple[str, ...]], Meta(
        description="`urdf` model: the driven joints in chain order (null: every movable joint)")] = None
    tool_frame: Annotated[Optional[str], Meta(
        description="`urdf` model: the frame a payload attaches to")] = None
    armature_kgm2: Annotated[Optional[tuple[NonNegative, ...]], Meta(
        description="`urdf` model: per joint, the rotor inertia reflected through the gear, known (null: none), "
                    "kg·m²")] = None
    effort_limit_scale: Annotated[float, Meta(
        gt=0, description="`urdf` model: the URDF's effort limits times this are each joint's torque limit "
                          "(capped by drive.max_torque_Nm), e.g. 0.5 for drives half as strong")] = 1.0


class PayloadSpec(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A rigid body at the tool frame (tool-frame coordinates)."""

    mass_kg: Annotated[float, Meta(ge=0, description="mass, kg")]
    com_m: Annotated[tuple[float, float, float], Meta(description="centre of mass, m")] = (0.0, 0.0, 0.0)
    inertia: Annotated[tuple[float, ...], Meta(
        description="about the centre of mass: (ixx, iyy, izz) or (ixx, ixy, ixz, iyy, iyz, izz), kg·m²")] = (0.0, 0.0, 0.0)


class FrictionSpec(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Joint friction of eq. 41, per joint."""

    coulomb_Nm: Annotated[tuple[NonNegative, ...], Meta(description="Coulomb k per joint, N·m")]
    viscous_Nms: Annotated[tuple[NonNegative, ...], Meta(description="viscous v per joint, N·m·s/rad")]


class PlantEvent(Struct, frozen=True, forbid_unknown_fields=True):
    """A change of the true arm during the run."""

    t_s: Annotated[float, Meta(ge=0, description="trajectory time of the change, s")]
    parameter: Annotated[str, Meta(
        description="the true parameter that changes: m1, m2, k1, v1, k2, v2; a URDF arm's `payload` or one of "
                    "its parameters (`elbow_joint.coulomb`)")]
    value: Annotated[Union[float, PayloadSpec, None], Meta(
        description="its new value (`payload`: {mass_kg, com_m, inertia}, or null for none)")]


class Plant(_Section):
    """The true arm the simulated drives move: its parameters, noise, integration."""

    m1: Annotated[float, Meta(gt=0, description="true mass of link 1, kg")] = 4.0
    m2: Annotated[float, Meta(gt=0, description="true mass of link 2 (payload), kg")] = 4.0
    k1: Annotated[float, Meta(ge=0, description="true Coulomb friction of joint 1, N·m")] = 2.0
    v1: Annotated[float, Meta(ge=0, description="true viscous friction of joint 1, N·m·s/rad")] = 1.5
    k2: Annotated[float, Meta(ge=0, description="true Coulomb friction of joint 2, N·m")] = 1.0
    v2: Annotated[float, Meta(ge=0, description="true viscous friction of joint 2, N·m·s/rad")] = 1.0
    torque_noise_Nm: Annotated[float, Meta(
        ge=0, description="σ of the Gaussian torque perturbation at the actuator output, N·m")] = 0.5
    coulomb_smoothing_radps: Annotated[float, Meta(
        gt=0, description="ω_s of the plant's k·tanh(θ̇/ω_s) Coulomb term (the controller keeps sgn), rad/s")] = 0.005
    max_substep_s: Annotated[float, Meta(gt=0, description="longest RK4 step of the plant, s")] = 0.001
    initial_state: Annotated[Literal["trajectory", "rest"], Meta(
        description="the arm until first enabled: the trajectory's state at t = 0, or at rest")] = "trajectory"
    events: Annotated[tuple[Annotated[PlantEvent, Meta(extra={"form": "a mapping with exactly t_s, parameter, value"})],
                            ...], Meta(
        extra={"form": "a list of {t_s, parameter, value}"},
        description="changes of the true arm during the run, `{t_s, parameter, value}` (sorted by time)")] = ()
    payload: Annotated[Optional[PayloadSpec], Meta(
        description="`urdf` arm: the payload at the tool frame from t = 0 (null: none)")] = None
    friction: Annotated[Optional[FrictionSpec], Meta(
        description="`urdf` arm: the true joint friction (null: the URDF's <dynamics>)")] = None
    torque_noise_per_joint_Nm: Annotated[Optional[tuple[NonNegative, ...]], Meta(
        description="σ of the torque perturbation per joint (null: torque_noise_Nm on every joint), N·m")] = None


class Drive(_Section):
    """The simulated CiA 402 drives: scaling, watchdogs, reactions, limits."""

    rated_torque_Nm: Annotated[float, Meta(
        gt=0, description="rated torque: the wire carries torque in per mille of it, N·m")] = 100.0
    max_torque_Nm: Annotated[float, Meta(gt=0, description="torque saturation, N·m")] = 300.0
    encoder_counts_per_rev: Annotated[int, Meta(
        ge=4, le=2 ** 30, extra={"default_text": "2²⁰"},
        description="encoder counts per motor revolution (0x608F)")] = 2**20
    gear_ratio: Annotated[float, Meta(
        gt=0, description="motor revolutions per joint revolution (0x6091); the master reads it")] = 1.0
    velocity_unit: Annotated[Literal["urad_per_s", "inc_per_s", "rpm"], Meta(
        description="the unit of 0x606C (0x60A9): 1e-6 rad/s at the joint, encoder increments/s, or motor "
                    "rpm; the master reads it")] = "urad_per_s"
    polarity: Annotated[Literal[0, 0xC0], Meta(
        description="0x607E: 0, or 0xC0 (192: position and velocity negated); the master reads it")] = 0
    rpdo_timeout_ms: Annotated[float, Meta(
        gt=0, description="RPDO watchdog T_wd: no valid RPDO1 this long → fault, ms")] = 10.0
    sync_timeout_periods: Annotated[float, Meta(
        gt=1, description="SYNC watchdog: no SYNC for this many periods → fault")] = 1.5
    heartbeat_ms: Annotated[float, Meta(ge=0, description="heartbeat producer period (0: off), ms")] = 100.0
    quick_stop_reaction: Annotated[Reaction, Meta(
        description="quick-stop reaction")] = "torque_off"
    fault_reaction: Annotated[Reaction, Meta(description="fault reaction")] = "torque_off"
    ramp_Nm_per_s: Annotated[float, Meta(gt=0, description="slope of the `ramp` reactions, N·m/s")] = 3000.0
    max_torque_rate_Nm_per_s: Annotated[Optional[Positive], Meta(
        description="torque-rate limit (null: none), N·m/s")] = None
    position_limits_rad: Annotated[tuple[Optional[Bounds], ...], Meta(
        extra={"per_joint": True}, description="per joint `[low, high]` or null; outside → fault, rad")] = (None, None)
    max_velocity_radps: Annotated[Optional[Positive], Meta(
        description="velocity limit (null: none); above → fault, rad/s")] = None
    watchdogs: Annotated[Optional[Literal["enforce", "record"]], Meta(
        extra={"default_text": "by mode"},
        description="a watchdog expiry: `enforce` faults the drive; `record` makes it a `watchdog_would_fault` "
                    "event (the master's feedback and heartbeat watchdogs too); null: enforce in lockstep, record "
                    "in real time unless `--strict`")] = None


class _PerParameter(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    def values(self) -> tuple[Any, ...]:
        return tuple(getattr(self, p) for p in self.__struct_fields__)

    def of(self, names: tuple[str, ...]) -> tuple[Any, ...]:
        return tuple(getattr(self, p) for p in names)


class Gamma(_PerParameter):
    m1: Positive = 30.0
    m2: Positive = 30.0
    k1: Positive = 30.0
    v1: Positive = 30.0
    k2: Positive = 30.0
    v2: Positive = 30.0


class Initial(_PerParameter):
    m1: float = 3.0
    m2: float = 2.0
    k1: float = 0.0
    v1: float = 0.0
    k2: float = 0.0
    v2: float = 0.0


class ParameterBounds(_PerParameter):
    m1: Bounds = (0.5, 10.0)
    m2: Bounds = (0.5, 10.0)
    k1: Bounds = (0.0, 5.0)
    v1: Bounds = (0.0, 5.0)
    k2: Bounds = (0.0, 5.0)
    v2: Bounds = (0.0, 5.0)


class Controller(_Section):
    """The adaptive law (gains, adaptation) and the CANopen master's supervision."""

    adaptive: Annotated[bool, Meta(
        description="adapt the estimates (false: the non-adaptive computed-torque baseline)")] = True
    kp: Annotated[tuple[float, ...], Meta(
        extra={"per_joint": True}, description="position gain per joint; SPR (18) needs kp > 0")] = (100.0, 100.0)
    kv: Annotated[tuple[float, ...], Meta(
        extra={"per_joint": True}, description="velocity gain per joint")] = (20.0, 20.0)
    alpha: Annotated[tuple[float, ...], Meta(
        extra={"per_joint": True},
        description="filter α of E1 = Ė + αE per joint; SPR (18) needs 0 < α < kv")] = (5.0, 5.0)
    gamma: Annotated[Gamma, Meta(extra={"broadcast": True}, description="adaptation gain Γ per parameter")] = Gamma()
    initial: Annotated[Initial, Meta(
        description="initial estimates p̂(0) per parameter; inside its bounds")] = Initial()
    bounds: Annotated[ParameterBounds, Meta(
        description="known bounds `[low, high]` per parameter; for m1, m2 low − delta > 0 keeps M̂ "
                    "invertible")] = ParameterBounds()
    delta: Annotated[float, Meta(gt=0, description="reset margin δ of (28)")] = 0.1
    saturation: Annotated[Literal["through", "freeze", "correct"], Meta(
        description="adaptation when the drives' torque limit clamps the torque: `correct` subtracts from E1 the "
                    "error filter's response to M^-1 (tau computed - tau sent); `freeze` skips the updates that "
                    "measure a clamped period and the one after; `through` adapts as if the computed torque were "
                    "applied (the paper's law as written). A run never clamped is the same under all three")] = "correct"
    accel_cutoff_hz: Annotated[Optional[Positive], Meta(
        description="low-pass on the differenced velocity (null: none), Hz")] = None
    bringup_timeout_s: Annotated[float, Meta(gt=0, description="the master's timeout per bring-up step, s")] = 0.5
    heartbeat_timeout_ms: Annotated[Optional[Positive], Meta(
        description="the master's heartbeat consumer: a drive's heartbeat older than this quick-stops every "
                    "drive, ms (null: each drive's own 0x1017 + heartbeat_margin_ms; a drive with no heartbeat "
                    "(0x1017 = 0) is not watched)")] = None
    heartbeat_margin_ms: Annotated[float, Meta(
        ge=0, description="what the heartbeat consumer allows beyond each drive's 0x1017, ms (a 100 ms heartbeat "
                          "is watched at 250 ms)")] = 150.0
    max_missed_feedback: Annotated[int, Meta(ge=1, description="missing TPDO1 in a row that quick-stop")] = 3
    recovery: Annotated[bool, Meta(description="after a quick stop: fault reset and enable again")] = False
    max_recoveries: Annotated[int, Meta(ge=0, description="at most this many recoveries")] = 3
    shutdown_ramp_s: Annotated[float, Meta(ge=0, description="torque ramp to zero at the end of a run, s")] = 0.05
    on_foreign_frames: Annotated[Literal["quick_stop", "record"], Meta(
        description="a well-formed SYNC, NMT or RPDO1 with the master's ids that it did not send (a second "
                    "master): quick-stop every drive, or only record it")] = "quick_stop"
    on_emcy_warning: Annotated[Literal["record", "quick_stop"], Meta(
        description="an EMCY with an error code: record it (the statusword says whether the drive faulted), "
                    "or quick-stop every drive")] = "record"
    adapt: Annotated[tuple[str, ...], Meta(
        description="`urdf` arm: the adapted groups: payload, payload_mass, friction, friction:<joint>, "
                    "link:<link>, mass:<link> (the rest is known from the URDF)")] = ()
    adapt_settings: Annotated[dict[str, "GroupSettings"], Meta(
        extra={"form": "a mapping of group -> {gamma, initial, low, high}"},
        description="`urdf` arm: per adapted group, gamma, initial, low, high (one number for every parameter of "
                    "the group, or a list)")] = field(default_factory=dict)


class GroupSettings(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """The adaptation of one group (``controller.adapt_settings.<group>``)."""

    gamma: Annotated[Union[Annotated[float, Meta(gt=0)], tuple[Annotated[float, Meta(gt=0)], ...]], Meta(
        description="Γ of its parameters")] = 1.0
    initial: Annotated[Union[float, tuple[float, ...], None], Meta(
        description="p̂(0) (null: the URDF's values; a payload's are zero)")] = None
    low: Annotated[Union[float, tuple[float, ...], None], Meta(description="lower bounds l (null: none)")] = None
    high: Annotated[Union[float, tuple[float, ...], None], Meta(description="upper bounds h (null: none)")] = None


class SineTerm(Struct, frozen=True, forbid_unknown_fields=True):
    """One term a·sin(ωt + φ) of a joint's trajectory."""

    amplitude_rad: Annotated[float, Meta(description="amplitude, rad")]
    omega_radps: Annotated[float, Meta(ge=0, description="angular frequency, rad/s")]
    phase_rad: Annotated[float, Meta(description="phase, rad")] = 0.0


SineTerms = Annotated[
    tuple[Annotated[SineTerm, Meta(extra={"form": "a mapping with amplitude_rad, omega_radps and optional phase_rad"})],
          ...],
    Meta(extra={"form": "a list of {amplitude_rad, omega_radps, phase_rad}"})]


class FourierJoint(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One joint's Fourier coefficients (``trajectory.fourier``)."""

    a: Annotated[tuple[float, ...], Meta(description="a_l of the velocity's sin(l·ω_f·t), rad/s")] = ()
    b: Annotated[tuple[float, ...], Meta(description="b_l of the velocity's cos(l·ω_f·t), rad/s")] = ()


class Trajectory(_Section):
    """The desired joint trajectory."""

    kind: Annotated[Literal["paper", "sines", "fourier"], Meta(
        description="`paper`: eq. 45 with `a`, `b`; `sines`: `offsets_rad` plus `sines`; `fourier`: `offsets_rad` "
                    "plus the finite Fourier series `fourier` of fundamental `base_hz` (Swevers et al. 1997; "
                    "`canarm excite` writes one)")] = "paper"
    a: Annotated[tuple[float, ...], Meta(
        extra={"per_joint": True}, description="`paper`: a per joint, rad")] = (0.0, 0.0)
    b: Annotated[tuple[float, ...], Meta(
        extra={"per_joint": True}, description="`paper`: b per joint, rad")] = (0.5, 0.25)
    offsets_rad: Annotated[tuple[float, ...], Meta(
        extra={"per_joint": True}, description="`sines`: constant offset per joint, rad")] = (0.0, 0.0)
    sines: Annotated[tuple[SineTerms, ...], Meta(
        extra={"joints": True, "form": "a list of {n} lists of {amplitude_rad, omega_radps, phase_rad}"},
        description="`sines`: per joint, a list of `{amplitude_rad, omega_radps, phase_rad}`")] = ((), ())
    base_hz: Annotated[float, Meta(
        gt=0, description="`fourier`: the fundamental frequency f_f (ω_f = 2π f_f; the trajectory's period "
                          "is 1/f_f), Hz")] = 0.1
    fourier: Annotated[tuple[Annotated[FourierJoint, Meta(extra={"form": "a mapping with a and b"})], ...], Meta(
        extra={"joints": True, "form": "a list of {n} mappings {a: [...], b: [...]}"},
        description="`fourier`: per joint `{a, b}`: q = q0 + Σ_l a_l/(l ω_f) sin(l ω_f t) − b_l/(l ω_f) "
                    "cos(l ω_f t)")] = (FourierJoint(), FourierJoint())


class Fault(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One entry of ``faults:`` (see `canarm.run.faults` for what each kind does)."""

    kind: Annotated[FaultKind, Meta(description="what happens to a matching frame (`reset`: the drives of `nodes` "
                                                "reset themselves at t_start_s)")]
    frames: Annotated[Optional[tuple[FrameKind, ...]], Meta(
        extra={"form": "a list of frame kinds"}, description="frame kinds (null: all)")] = None
    nodes: Annotated[Optional[tuple[NodeId, ...]], Meta(
        extra={"form": "a list of node ids"}, description="node ids (null: all; SYNC and NMT have none)")] = None
    from_: Annotated[FaultSide, Meta(description="whose frames")] = field(default="both", name="from")
    probability: Annotated[float, Meta(
        ge=0, le=1, description="per matching frame, seeded by the scenario seed")] = 1.0
    t_start_s: Annotated[float, Meta(
        ge=0, description="start of the bus-time window (seconds since the first SYNC)")] = 0.0
    t_end_s: Annotated[Optional[NonNegative], Meta(
        description="its end (null: the end of the run; cut and bus_off need one)")] = None
    count: Annotated[Optional[Annotated[int, Meta(ge=1)]], Meta(
        description="at most this many injections (null: no limit)")] = None
    delay_s: Annotated[float, Meta(gt=0, description="`delay`: how long a frame is held, s")] = 0.001
    bits: Annotated[int, Meta(ge=1, le=64, description="`corrupt`: how many bits to flip")] = 1


class Output(_Section):
    """What a run writes."""

    trace_rate_hz: Annotated[float, Meta(gt=0, description="trace.csv rows per second")] = 100.0
    plots: Annotated[bool, Meta(description="write the PNG plots")] = True
    compare_baseline: Annotated[bool, Meta(
        description="also run the non-adaptive baseline and compare tracking")] = False
    tail_s: Annotated[float, Meta(
        gt=0, description="the window of the RMS servo error at the end of the run, s")] = 5.0
    max_clamped_percent: Annotated[float, Meta(
        ge=0, le=100, description="a run with a joint's torque clamped on more than this share of the cycles, or "
                                  "on any cycle of the tail window, is not a valid rehearsal, %")] = 1.0


U16 = Annotated[int, Meta(ge=0, le=0xFFFF)]
U32 = Annotated[int, Meta(ge=0, le=0xFFFF_FFFF)]
MapEntry = Annotated[tuple[Annotated[int, Meta(ge=0, le=0xFFFF)], Annotated[int, Meta(ge=0, le=0xFF)],
                           Annotated[int, Meta(ge=8, le=64)]], Meta(extra={"form": "[index, sub, bits]"})]


class Pdo(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One PDO the master configures on a drive: its mapping and communication parameters."""

    mapping: Annotated[tuple[MapEntry, ...], Meta(
        min_length=1, max_length=8, extra={"form": "a list of 1..8 [index, sub, bits]"},
        description="the mapped objects in wire order, `[index, sub, bits]`")]
    transmission: Annotated[int, Meta(
        ge=0, le=255, description="transmission type: 1..240 every n-th SYNC, 0 acyclic synchronous, "
                                  "254/255 event-driven")] = 1
    event_timer_ms: Annotated[Optional[U16], Meta(
        description="0x14xx:05 (RPDO deadline) / 0x18xx:05 (TPDO event timer), ms (null: not written)")] = None
    inhibit_100us: Annotated[Optional[U16], Meta(
        description="TPDO inhibit time 0x18xx:03, 100 µs (null: not written)")] = None
    cob_id: Annotated[Optional[Annotated[int, Meta(ge=1, le=0x7FF)]], Meta(
        description="COB-ID (null: the predefined connection set's)")] = None


class Expect(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Which drive the master expects (null or 0: not checked, as Lely reads it)."""

    device_type: Annotated[Optional[U32], Meta(description="0x1000")] = None
    vendor_id: Annotated[Optional[U32], Meta(description="0x1018:1")] = None
    product_code: Annotated[Optional[U32], Meta(description="0x1018:2")] = None
    revision: Annotated[Optional[U32], Meta(description="0x1018:3")] = None


class DriveSetup(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """What the master checks and writes on one drive before NMT start (ros2_canopen's bus.yml)."""

    eds: Annotated[Optional[str], Meta(
        description="the drive's EDS (null: canarm's own, protocol/canarm-drive.eds)")] = None
    expect: Annotated[Expect, Meta(description="the identity checked: device_type, vendor_id, product_code, "
                                               "revision")] = Expect()
    rpdo: Annotated[Optional[dict[int, Pdo]], Meta(
        extra={"form": "a mapping of RPDO number (1..4) to {mapping, transmission, ...}"},
        description="RPDOs by number (null: RPDO1 = controlword + target torque)")] = None
    tpdo: Annotated[Optional[dict[int, Pdo]], Meta(
        extra={"form": "a mapping of TPDO number (1..4) to {mapping, transmission, ...}"},
        description="TPDOs by number (null: TPDO1 = position + velocity every SYNC, TPDO2 = statusword + "
                    "torque + error code + mode every bus.tpdo2_every-th SYNC)")] = None
    heartbeat_producer_ms: Annotated[Optional[U16], Meta(
        description="0x1017, ms (null: drive.heartbeat_ms)")] = None
    heartbeat_consumer_ms: Annotated[U16, Meta(
        description="0x1016: the drive watches the master's heartbeat this long, ms (0: not)")] = 0
    rpdo_deadline_ms: Annotated[Optional[U16], Meta(
        description="0x14xx:05 of every RPDO without its own event_timer_ms, ms (null: drive.rpdo_timeout_ms "
                    "where the EDS has the object)")] = None
    sync_period_us: Annotated[Optional[U32], Meta(
        description="0x1006, µs (null: 1e6 / timing.rate_hz)")] = None
    mode: Annotated[Literal[10], Meta(description="0x6060: 10, cyclic synchronous torque")] = 10
    sdo: Annotated[tuple[tuple[Annotated[int, Meta(ge=0, le=0xFFFF)], Annotated[int, Meta(ge=0, le=0xFF)], Any],
                         ...], Meta(
        extra={"form": "a list of [index, sub, value]"},
        description="extra SDO writes after the configuration, in order")] = ()
    sdo_timeout_ms: Annotated[float, Meta(gt=0, description="each SDO transfer's timeout, ms (CANopenNode's client: 500)")] = 500.0
    sdo_retries: Annotated[int, Meta(ge=0, le=100, description="more attempts after a timeout")] = 1
    mode_timeout_s: Annotated[float, Meta(gt=0, description="how long 0x6061 may take to follow 0x6060, s")] = 0.5
    zero_counts: Annotated[Optional[Annotated[int, Meta(ge=-2**31, le=2**31 - 1)]], Meta(
        description="the joint's zero: 0x6064 at joint angle 0, increments (null: the drive's 0x607C home "
                    "offset, or 0 where it has none)")] = None


class Master(_Section):
    """The master itself: its node id, its own heartbeat (which a drive's 0x1016 watches), and how
    it finds the drives at bring-up."""

    node_id: Annotated[NodeId, Meta(description="its heartbeat's COB-ID is 0x700 + node_id")] = 127
    heartbeat_ms: Annotated[U16, Meta(description="its heartbeat producer period (0: none), ms")] = 100
    # Bring-up: finding the drives (canarm.run.bringup), apart from each step's own timeouts
    boot_timeout_s: Annotated[float, Meta(
        gt=0, description="how long bring-up looks for every drive (boot-up, heartbeat, SDO probe of 0x1000, "
                          "NMT reset communication) before it names the missing ones, s")] = 5.0
    reset_on_start: Annotated[bool, Meta(
        description="bring-up may send NMT reset communication to a drive that stays silent, or that "
                    "reports operational or stopped")] = True
    sync_counter: Annotated[bool, Meta(
        description="SYNC carries a counter 1..240 (0x1019 = 240 written to every drive); false: SYNC without a "
                    "counter, 0 data bytes (0x1019 = 0), for drives that have no 0x1019")] = True


class Scenario(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A validated scenario (`canarm.scenario.load`); each room receives the section it needs."""

    name: Annotated[str, Meta(
        min_length=1, extra={"default_text": "file name"}, description="label (default: the file name)")] = "paper"
    seed: Annotated[int, Meta(
        ge=0, le=2 ** 63 - 1, description="seed of the torque noise and of the fault injector")] = 0
    timing: Timing = Timing()
    bus: Bus = Bus()
    arm: Arm = Arm()
    plant: Plant = Plant()
    drive: Drive = Drive()
    controller: Controller = Controller()
    trajectory: Trajectory = Trajectory()
    faults: Annotated[tuple[Annotated[Fault, Meta(extra={"form": "a mapping with at least 'kind'", "unknown": "key"})],
                            ...], Meta(
        extra={"form": "a list of faults ({kind, ...})"},
        description="fault injection: a list of `{kind, frames, nodes, from, probability, t_start_s, t_end_s, count, "
                    "delay_s, bits}` (see the docs: Safety and faults)")] = ()
    output: Output = Output()
    drives: Annotated[dict[str, DriveSetup], Meta(
        extra={"form": "a mapping of 'default' and node ids to drive settings", "defaults_entry": "default"},
        description="per node (`default`: every node), what the master checks and writes before NMT start: "
                    "`eds`, `expect`, `rpdo`, `tpdo`, heartbeats, deadlines, `sdo` "
                    "(see the docs: From rehearsal to real drives, Commissioning)")] = \
        field(default_factory=dict)
    master: Master = Master()

    def to_dict(self) -> dict[str, Any]:
        """Plain data (dicts, lists, numbers, strings): report.json, sweeps, the child's scenario file."""
        return to_plain(self)


def to_plain(obj: Any) -> Any:
    """A Struct as plain data: dicts, lists (never tuples), numbers, strings, None."""
    def lists(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: lists(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [lists(v) for v in x]
        return x

    return lists(to_builtins(obj))


SECTIONS = ("timing", "bus", "arm", "plant", "drive", "controller", "trajectory", "faults", "output", "drives",
            "master")


def _choices(root: type) -> dict[frozenset, tuple[str, ...]]:
    """Every Literal's values in the order written (msgspec's type info sorts them), for messages."""
    out: dict[frozenset, tuple[str, ...]] = {}
    seen: set[type] = set()

    def visit(t: Any) -> None:
        if isinstance(t, type) and issubclass(t, Struct):
            if t not in seen:
                seen.add(t)
                for h in get_type_hints(t, include_extras=True).values():
                    visit(h)
        elif get_origin(t) is Literal:
            out[frozenset(get_args(t))] = get_args(t)
        else:
            for a in get_args(t):
                visit(a)

    visit(root)
    return out


#: Choices in the order messages list them.
CHOICES = _choices(Scenario)
