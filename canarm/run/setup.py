"""From a validated scenario to the objects of one run (no I/O, no timing)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.adaptive import Adaptation, AdaptiveComputedTorque, BodyProjection, Gains
from dynamics.models import MODELS, ArmModel
from controller.trajectory import Sine, SumOfSines, fourier_trajectory, paper_trajectory
from firmware_sim.drive import DriveConfig, DriveSimulator, initial_state
from firmware_sim.plant import ArmPlant
from protocol.od import DriveDefaults
from protocol.scaling import DriveScaling

from ..scenario import Scenario
from ..scenario.schema import Trajectory


@dataclass(frozen=True)
class RunSetup:
    scenario: Scenario
    model: ArmModel
    trajectory: SumOfSines
    scaling: DriveScaling
    period_s: float
    cycles: int
    true_parameters: tuple[float, ...]  # in the controller's parameters (its names)
    initial_estimates: tuple[float, ...]
    gamma: tuple[float, ...] = ()
    low: tuple[float, ...] = ()
    high: tuple[float, ...] = ()
    #: the simulated true arm when it is not `model` with other numbers (a URDF arm's plant
    #: carries the payload and friction groups whatever the controller adapts)
    plant_model: ArmModel | None = None
    plant_parameters: tuple[float, ...] = ()
    bodies: tuple[BodyProjection, ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        return self.model.parameter_names

    @property
    def bus_nodes(self) -> list[tuple[int, ...]]:
        """The node ids on each CAN bus (``bus.buses``, else the one bus of ``bus.nodes``)."""
        b = self.scenario.bus
        return [tuple(x.nodes) for x in b.buses] or [tuple(b.nodes)]

    @property
    def bus_channels(self) -> list[str]:
        b = self.scenario.bus
        return [x.channel for x in b.buses] or [b.channel]

    def controller(self, adaptive: bool | None = None) -> AdaptiveComputedTorque:
        c = self.scenario.controller
        return AdaptiveComputedTorque(
            model=self.model,
            gains=Gains(c.kp, c.kv, c.alpha),
            adaptation=Adaptation(
                gamma=self.gamma,
                low=self.low,
                high=self.high,
                delta=c.delta,
                enabled=c.adaptive if adaptive is None else adaptive,
                bodies=self.bodies,
            ),
            trajectory=self.trajectory,
            initial=self.initial_estimates,
            period_s=self.period_s,
            accel_cutoff_hz=c.accel_cutoff_hz,
            saturation=c.saturation,
        )

    @property
    def max_torque_Nm(self) -> tuple[float, ...] | None:
        """Per-joint torque saturation of the drives: a URDF arm's effort limits times
        arm.effort_limit_scale (capped by drive.max_torque_Nm, the wire's range), else None
        (drive.max_torque_Nm on every joint)."""
        limits = getattr(self.plant_model, "effort_limits_Nm", None)
        if limits is None:
            return None
        cap = self.scenario.drive.max_torque_Nm
        k = self.scenario.arm.effort_limit_scale
        return tuple(min(x * k, cap) if math.isfinite(x) and x > 0 else cap for x in limits)

    @property
    def master_limits_Nm(self) -> tuple[float, ...]:
        """The master's own torque limit per joint (joint order: bus by bus), before
        commissioning reads each drive's 0x6072: `max_torque_Nm`, else drive.max_torque_Nm."""
        return self.max_torque_Nm or (self.scenario.drive.max_torque_Nm,) * self.model.n_joints

    def joint_of_node(self, node: int) -> int:
        return [n for ns in self.bus_nodes for n in ns].index(node)

    def simulator(self) -> DriveSimulator:
        s = self.scenario
        p = s.plant
        d0 = self.trajectory(0.0)
        q0, qd0 = initial_state(p.initial_state, d0.position, d0.velocity)
        arrays = self.plant_model is not None and self.model.n_joints != 2  # numpy RK4 (plant.py)
        plant = ArmPlant(
            model=self.plant_model or self.model,
            parameters=list(self.plant_parameters or self.true_parameters),
            position=np.array(q0) if arrays else q0,
            velocity=np.array(qd0) if arrays else qd0,
            coulomb_smoothing_radps=p.coulomb_smoothing_radps,
            max_substep_s=p.max_substep_s,
        )
        return DriveSimulator(
            plant=plant,
            nodes=[n for ns in self.bus_nodes for n in ns],
            scaling=self.scaling,
            config=DriveConfig.from_scenario(s.drive),
            period_s=self.period_s,
            tpdo2_every=s.bus.tpdo2_every,
            torque_noise_Nm=p.torque_noise_per_joint_Nm or p.torque_noise_Nm,
            seed=s.seed,
            parameter_events=p.events,
            # the scenario's drive.* values are the dictionary's power-on defaults, like an EDS's
            defaults=DriveDefaults.from_scenario(s.drive, s.timing.rate_hz, s.bus.tpdo2_every),
            buses=self.bus_nodes,
            max_torque_Nm=self.max_torque_Nm,
        )


def trajectory_of(t: Trajectory) -> SumOfSines:
    if t.kind == "paper":
        return paper_trajectory(t.a, t.b)
    if t.kind == "fourier":
        return fourier_trajectory(t.offsets_rad, [f.a for f in t.fourier], [f.b for f in t.fourier], t.base_hz)
    return SumOfSines(
        offsets_rad=t.offsets_rad,
        terms=tuple(tuple(Sine(x.amplitude_rad, x.omega_radps, x.phase_rad) for x in joint) for joint in t.sines),
    )


def _urdf_setup(scenario: Scenario, **common: object) -> RunSetup:
    """The n-joint set-up: the controller's arm with the adapted groups, the plant's with the
    payload and friction groups (what plant events change), true values mapped between them."""
    from ..scenario import urdf  # Pinocchio: only for a URDF arm

    a, p, c = scenario.arm, scenario.plant, scenario.controller
    model = urdf.arm(a.urdf, a, c.adapt)
    plant_model = urdf.arm(a.urdf, a, urdf.plant_groups(c.adapt, a.tool_frame))
    payload = urdf.payload(p.payload)
    friction = urdf.friction(p.friction, model.joint_names)
    ad = urdf.adapted(model, c.adapt_settings)
    bodies = tuple(BodyProjection(g.body, g.start, ad.low[g.start], ad.high[g.start])
                   for g in model.groups if g.kind.value == "body")
    return RunSetup(
        scenario=scenario, model=model, true_parameters=tuple(model.nominal_parameters(payload, friction).tolist()),
        initial_estimates=ad.initial, gamma=ad.gamma, low=ad.low, high=ad.high, plant_model=plant_model,
        plant_parameters=tuple(plant_model.nominal_parameters(payload, friction).tolist()), bodies=bodies,
        **common,  # type: ignore[arg-type]
    )


def build(scenario: Scenario) -> RunSetup:
    arm = scenario.arm
    common = dict(
        trajectory=trajectory_of(scenario.trajectory),
        scaling=DriveScaling(
            rated_torque_Nm=scenario.drive.rated_torque_Nm,
            counts_per_rev=scenario.drive.encoder_counts_per_rev,
        ),
        period_s=1.0 / scenario.timing.rate_hz,
        cycles=int(round(scenario.timing.duration_s * scenario.timing.rate_hz)),
    )
    if arm.model == "urdf":
        return _urdf_setup(scenario, **common)
    model = MODELS[arm.model](l1_m=arm.l1_m, l2_m=arm.l2_m, g_mps2=arm.g_mps2)
    names = model.parameter_names
    c = scenario.controller
    return RunSetup(
        scenario=scenario,
        model=model,
        true_parameters=tuple(getattr(scenario.plant, p) for p in names),
        initial_estimates=c.initial.of(names),
        gamma=c.gamma.of(names),
        low=tuple(b[0] for b in c.bounds.of(names)),
        high=tuple(b[1] for b in c.bounds.of(names)),
        **common,  # type: ignore[arg-type]
    )
