"""firmware_sim.drive.DriveSimulator driven directly (no bus): frames in through `handle`, frames
out through `send`, recorded as (cob_id, bytes, timestamp) and decoded with the protocol's codecs.

The simulator is the paper scenario's (`canarm.run.setup.build(...).simulator()`): nodes 1 and 2,
1 kHz, TPDO2 every 10th SYNC, 100 Nm rated / 300 Nm max torque, 2^20 counts per revolution.
The rig powers it up (`start`, boot-up), puts every node in NMT operational (PDOs run only
there) and stamps SYNC k with k * period, as the lockstep runner does; the arm is integrated
over the timestamps' differences, which the reference plants below reproduce exactly.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import can.interfaces.virtual as _virtual
import pytest

from canarm.scenario import load
from canarm.run.setup import build
from firmware_sim.plant import ArmPlant
from protocol import sdo
from protocol.cia402 import MODE_CST, PowerState, state_from_statusword
from protocol.frames import Function, cob_id
from protocol.nmt import Nmt, NmtCommand, encode_nmt
from protocol.pdo_default import Rpdo1, Tpdo1, Tpdo2, decode_tpdo1, decode_tpdo2, encode_rpdo1
from protocol.sync import encode_sync, next_sync_counter
from tests.drive_harness import commission

S = PowerState
NODES = (1, 2)


class Rig:
    """A simulator with its sent frames, and helpers to feed it SYNC and RPDO1 frames."""

    def __init__(self, *overrides: str) -> None:
        self.setup = build(load("paper", overrides=list(overrides)))
        self.sim = self.setup.simulator()
        self.sent: list[tuple[int, bytes, float]] = []
        self.sim.send = lambda cob, data, ts: self.sent.append((cob, bytes(data), ts))
        self.counter = 1
        self.k = 0  # SYNCs sent
        self.sim.start(0.0)
        commission(self.sim)  # what canarm's master writes first, 0x1019 and 0x6060 = 10 (CST) among them
        self.sim.handle(Function.NMT, encode_nmt(Nmt(NmtCommand.START, 0)), 0.0)
        self.sent.clear()  # boot-up heartbeats, SDO responses

    @property
    def t(self) -> float:
        """Time of the next SYNC (the runner's k * period)."""
        return self.k * self.setup.period_s

    def dt(self) -> float:
        """The interval the simulator integrates at the next SYNC (from the last one)."""
        return self.k * self.setup.period_s - (self.k - 1) * self.setup.period_s

    def sync(self) -> list[tuple[int, bytes, float]]:
        """One SYNC; returns the PDO frames it caused (TPDO1, TPDO2)."""
        start = len(self.sent)
        self.sim.handle(Function.SYNC, encode_sync(self.counter), self.t)
        self.counter = next_sync_counter(self.counter)
        self.k += 1
        return [f for f in self.sent[start:] if Function.TPDO1 < f[0] <= Function.TPDO2 + 127]

    def rpdo(self, node: int, controlword: int, torque_permille: int = 0) -> None:
        self.sim.handle(cob_id(Function.RPDO1, node), encode_rpdo1(Rpdo1(node, controlword, torque_permille)), self.t)

    def command_all(self, controlword: int, torque_permille: int = 0) -> list[tuple[int, bytes, float]]:
        for n in NODES:
            self.rpdo(n, controlword, torque_permille)
        return self.sync()

    def enable(self) -> None:
        for cw in (0x06, 0x07, 0x0F):
            self.command_all(cw)
        assert self.sim.states == [S.OPERATION_ENABLED] * 2

    def drive(self, node: int):
        return self.sim.drives[NODES.index(node)]


def tpdo1s(frames) -> dict[int, Tpdo1]:
    return {cob - Function.TPDO1: decode_tpdo1(cob - Function.TPDO1, data)
            for cob, data, _ in frames if Function.TPDO1 < cob <= Function.TPDO1 + 127}


def tpdo2s(frames) -> dict[int, Tpdo2]:
    return {cob - Function.TPDO2: decode_tpdo2(cob - Function.TPDO2, data)
            for cob, data, _ in frames if Function.TPDO2 < cob <= Function.TPDO2 + 127}


def reference_plant(rig: Rig) -> ArmPlant:
    """A second plant with the rig's initial state and parameters, stepped by the test."""
    p = rig.sim.plant
    return ArmPlant(p.model, list(p.parameters), list(p.position), list(p.velocity),
                    coulomb_smoothing_radps=p.coulomb_smoothing_radps, max_substep_s=p.max_substep_s)


# ---------------------------------------------------------------- (1) before enabling

def test_first_sync_sends_tpdo1_per_node_and_the_first_statusword():
    """SYNC 1: TPDO1 of nodes 1 and 2 (encoder at the initial state: q = (0, 0.5) rad; the
    velocity 0, as both joints are held by their brakes, whatever the paper trajectory's
    qd = (1.5, 0) rad/s the arm starts with once released) and TPDO2 of both (a first statusword is a
    change): SWITCH_ON_DISABLED, zero torque, mode CST, no error; all with the SYNC's timestamp."""
    rig = Rig()
    sc = rig.setup.scaling
    frames = rig.sync()
    assert [cob for cob, _, _ in frames] == [0x181, 0x182, 0x281, 0x282]
    assert all(ts == 0.0 for _, _, ts in frames)  # stamped with the SYNC's time
    t1 = tpdo1s(frames)
    assert sc.counts_to_rad(t1[1].position) == pytest.approx(0.0, abs=sc.position_step_rad)
    assert sc.counts_to_rad(t1[2].position) == pytest.approx(0.5, abs=sc.position_step_rad)
    assert t1[1].velocity == t1[2].velocity == 0
    for node, t2 in tpdo2s(frames).items():
        assert state_from_statusword(t2.statusword) is S.SWITCH_ON_DISABLED
        assert (t2.torque_actual, t2.error_code, t2.mode_display) == (0, 0, MODE_CST)


def test_arm_does_not_move_while_disabled():
    """While no drive is enabled the brakes hold: 45 SYNCs leave the plant state and time as
    they were and the encoder frames identical; TPDO2 only every tpdo2_every-th SYNC (no state
    change in between)."""
    rig = Rig()
    every = rig.setup.scenario.bus.tpdo2_every
    q0, qd0 = list(rig.sim.plant.position), list(rig.sim.plant.velocity)
    first = tpdo1s(rig.sync())
    tpdo2_at = []
    for k in range(2, 46):
        frames = rig.sync()
        assert tpdo1s(frames) == first
        if tpdo2s(frames):
            tpdo2_at.append(k)
    assert tpdo2_at == list(range(every, 46, every))
    assert (list(rig.sim.plant.position), list(rig.sim.plant.velocity), rig.sim.plant.t_s) == (q0, qd0, 0.0)
    assert rig.sim.sync_count == 45


# ---------------------------------------------------------------- (2) enabling

def test_controlwords_6_7_f_enable_each_drive():
    """RPDO1 0x06, 0x07, 0x0F before successive SYNCs: READY_TO_SWITCH_ON, SWITCHED_ON,
    OPERATION_ENABLED, each reported at once in a TPDO2 (state change); then the brakes release
    and the arm is integrated over the following period."""
    rig = Rig()
    rig.sync()
    for cw, state in ((0x06, S.READY_TO_SWITCH_ON), (0x07, S.SWITCHED_ON), (0x0F, S.OPERATION_ENABLED)):
        for n in NODES:
            rig.rpdo(n, cw)
        assert rig.sim.states != [state] * 2  # latched only, until the SYNC
        frames = rig.sync()
        assert rig.sim.states == [state] * 2
        reported = tpdo2s(frames)
        assert sorted(reported) == [1, 2]
        assert all(state_from_statusword(t.statusword) is state for t in reported.values())
    assert rig.sim.plant.t_s == 0.0  # brakes released now; the arm moves from this SYNC on
    rig.sync()
    assert rig.sim.plant.t_s == pytest.approx(rig.setup.period_s)


def test_each_node_follows_its_own_rpdo():
    """Node 2 stays disabled when only node 1 is commanded."""
    rig = Rig()
    for cw in (0x06, 0x07, 0x0F):
        rig.rpdo(1, cw)
        rig.sync()
    assert rig.sim.states == [S.OPERATION_ENABLED, S.SWITCH_ON_DISABLED]


# ---------------------------------------------------------------- (3) synchronous RPDO

def test_target_torque_acts_from_the_next_sync():
    """A target torque received after SYNC k is latched; SYNC k+1 makes it active (reported in
    TPDO2 torque actual) and the plant feels it over the period from SYNC k+1 to k+2 only: the
    plant equals a reference stepped with 0 Nm then with the target (noise off)."""
    rig = Rig("plant.torque_noise_Nm=0")
    rig.enable()  # SYNC k: enabled with 0 Nm
    ref = reference_plant(rig)
    assert rig.sim.plant.t_s == 0.0
    rig.rpdo(1, 0x0F, 250)  # 25 Nm
    rig.rpdo(2, 0x0F, -120)  # -12 Nm
    assert (rig.drive(1).active_torque_Nm, rig.drive(2).active_torque_Nm) == (0.0, 0.0)
    ref.step([0.0, 0.0], rig.dt())
    rig.sync()  # SYNC k+1
    assert (rig.drive(1).active_torque_Nm, rig.drive(2).active_torque_Nm) == pytest.approx((25.0, -12.0))
    assert (list(rig.sim.plant.position), list(rig.sim.plant.velocity)) == (list(ref.position), list(ref.velocity))
    ref.step([25.0, -12.0], rig.dt())
    rig.sync()  # SYNC k+2, no new RPDO: the torque stays active
    assert (list(rig.sim.plant.position), list(rig.sim.plant.velocity)) == (list(ref.position), list(ref.velocity))
    for _ in range(rig.setup.scenario.bus.tpdo2_every):  # up to the next periodic TPDO2
        reported = tpdo2s(rig.sync())
        if reported:
            break
    assert (reported[1].torque_actual, reported[2].torque_actual) == (250, -120)


def test_second_rpdo_before_the_sync_replaces_the_first():
    """Two RPDO1 between SYNCs: only the later one is applied (controlword and torque)."""
    rig = Rig("plant.torque_noise_Nm=0")
    rig.enable()
    rig.rpdo(1, 0x0F, 500)
    rig.rpdo(1, 0x0F, 100)
    rig.rpdo(2, 0x06, 0)  # would disable node 2 ...
    rig.rpdo(2, 0x0F, 50)  # ... but this one replaces it
    rig.sync()
    assert rig.drive(1).active_torque_Nm == pytest.approx(10.0)
    assert rig.drive(2).active_torque_Nm == pytest.approx(5.0)
    assert rig.sim.states == [S.OPERATION_ENABLED] * 2


# ---------------------------------------------------------------- (4) saturation, disabled torque

@pytest.mark.parametrize(("permille", "torque_Nm", "raw"), [
    (5000, 300.0, 3000), (-5000, -300.0, -3000), (3000, 300.0, 3000), (2999, 299.9, 2999),
    (32767, 300.0, 3000), (-32768, -300.0, -3000),
])
def test_torque_saturates_at_max_torque(permille, torque_Nm, raw):
    """Targets beyond max_torque_Nm = 300 Nm (3000 per mille of 100 Nm) are clipped, in SI and
    in the torque actual reported on the wire."""
    rig = Rig("plant.torque_noise_Nm=0")
    rig.enable()
    rig.rpdo(1, 0x0F, permille)
    rig.sync()
    d = rig.drive(1)
    assert d.active_torque_Nm == pytest.approx(torque_Nm) and d.active_torque_raw == raw


@pytest.mark.parametrize("controlwords", [(0x06,), (0x06, 0x07), (0x06, 0x07, 0x0F, 0x07), (0x06, 0x07, 0x0F, 0x02),
                                          (0x06, 0x07, 0x0F, 0x00)])
def test_torque_is_zero_unless_operation_enabled(controlwords):
    """A nonzero target torque is ignored in every state but OPERATION_ENABLED, including after
    leaving it (disable operation, quick stop, disable voltage)."""
    rig = Rig()
    for cw in controlwords:
        rig.command_all(cw, 1000)
    assert rig.sim.states[0] is not S.OPERATION_ENABLED
    assert [d.active_torque_Nm for d in rig.sim.drives] == [0.0, 0.0]
    assert [d.active_torque_raw for d in rig.sim.drives] == [0, 0]


def test_fault_turns_the_torque_off_at_the_next_sync():
    rig = Rig()
    rig.enable()
    rig.command_all(0x0F, 1000)
    assert rig.drive(1).active_torque_Nm == pytest.approx(100.0)
    rig.drive(1).power.fault()
    frames = rig.sync()
    assert rig.drive(1).active_torque_Nm == 0.0
    assert state_from_statusword(tpdo2s(frames)[1].statusword) is S.FAULT


# ---------------------------------------------------------------- (5) malformed frames

def test_malformed_rpdo1_is_counted_and_ignored():
    """A 3-byte RPDO1 raises nothing, increments rx_errors and neither changes the active
    torque nor drops the valid RPDO1 latched before it."""
    rig = Rig("plant.torque_noise_Nm=0")
    rig.enable()
    rig.command_all(0x0F, 200)
    rig.rpdo(1, 0x0F, 400)  # valid, latched
    rig.sim.handle(cob_id(Function.RPDO1, 1), b"\x0f\x00\x10", rig.t)
    assert rig.sim.rx_errors == 1
    assert rig.drive(1).active_torque_Nm == pytest.approx(20.0)
    rig.sync()
    assert rig.drive(1).active_torque_Nm == pytest.approx(40.0)
    rig.sim.handle(cob_id(Function.RPDO1, 2), b"\x0f\x00\x10", rig.t)
    rig.sync()
    assert rig.sim.rx_errors == 2
    assert rig.drive(2).active_torque_Nm == pytest.approx(20.0)


@pytest.mark.parametrize("data", [b"", b"\x01\x02"])
def test_malformed_sync_is_counted_and_does_not_run_a_cycle(data):
    """A SYNC with a wrong length is counted, not acted on (its counter's value is not checked:
    CANopenNode's CO_SYNC_receive checks the length only; tests/test_drive_edges.py)."""
    rig = Rig()
    rig.sync()
    n_sent = len([f for f in rig.sent if f[0] >= Function.TPDO1])
    rig.sim.handle(Function.SYNC, data, 0.5)
    assert rig.sim.rx_errors == 1 and rig.sim.sync_count == 1
    assert len([f for f in rig.sent if f[0] >= Function.TPDO1]) == n_sent  # no TPDO, no cycle


def test_frames_for_others_are_ignored():
    """TPDOs, EMCY, NMT and RPDOs of other nodes do not touch this drive group."""
    rig = Rig()
    rig.sync()
    for cob, data in ((0x183, bytes(8)), (0x081, bytes(8)), (0x000, b"\x02\x03"), (0x203, b"\x0f\x00\x00\x00")):
        rig.sim.handle(cob, data, 0.0)
    assert rig.sim.rx_errors == 0 and not any(d.pending for d in rig.sim.drives)


def test_a_state_beyond_the_wire_range_is_not_a_received_error():
    """A valid SYNC is never an rx error (regression: the ValueRangeError of encoding TPDO1 was
    once caught as a malformed *received* frame, counted in rx_errors and reported by EMCY as
    SYNC_LENGTH, with the cycle cut short and no TPDO).  Beyond the i32 range the velocity
    saturates and the multi-turn position counter wraps, as an encoder's does."""
    rig = Rig()
    rig.enable()  # powered: the joints move (a held one reports velocity 0)
    cpr = rig.setup.scaling.counts_per_rev
    rig.sim.plant.velocity = [3000.0, -3000.0]  # > 2147.48 rad/s: no i32 in 1e-6 rad/s
    rig.sim.plant.position = [2**31 / cpr * 2 * math.pi + 1.0, 0.5]  # beyond +2048 rev
    rig.sim.t_phys_s = rig.t  # sampled as set: the arm is not advanced to this SYNC
    frames = rig.sync()
    assert rig.sim.rx_errors == 0
    t1 = tpdo1s(frames)
    assert (t1[1].velocity, t1[2].velocity) == (2**31 - 1, -(2**31))
    assert t1[1].position < 0  # wrapped past +2^31 counts
    assert rig.setup.scaling.counts_to_rad(t1[1].position + 2**32) == pytest.approx(rig.sim.plant.position[0], abs=1e-5)


# ---------------------------------------------------------------- (6) plant events

def test_plant_event_is_applied_when_plant_time_reaches_it():
    """Event {t_s: 0.005, parameter: m2, value: 6}: the plant steps up to 5 ms of arm time with
    m2 = 4 and from 5 ms on with m2 = 6 (checked bit for bit against a reference plant, noise
    off); applied once, at 5 ms."""
    rig = Rig("plant.torque_noise_Nm=0", "plant.events=[{t_s: 0.005, parameter: m2, value: 6}]")
    rig.enable()
    rig.command_all(0x0F, 300)  # the arm's clock starts: this period still at 0 Nm
    ref = reference_plant(rig)  # a copy of the arm after that first period
    ref.t_s = rig.sim.plant.t_s
    assert ref.t_s > 0.0
    switched_at = None
    for _ in range(10):
        if ref.t_s + 1e-12 >= 0.005 and ref.parameters[1] == 4.0:
            ref.set_parameter("m2", 6.0)
        before = rig.sim.plant.parameters[1]
        ref.step([30.0, 30.0], rig.dt())
        rig.sync()
        assert (list(rig.sim.plant.position), list(rig.sim.plant.velocity)) == (list(ref.position), list(ref.velocity))
        assert rig.sim.plant.parameters == ref.parameters
        if before == 4.0 and rig.sim.plant.parameters[1] == 6.0:
            switched_at = rig.sim.applied_events[0]["t_s"]
    assert switched_at == pytest.approx(0.005, abs=1e-12)
    assert rig.sim.applied_events == [{"t_s": pytest.approx(0.005, abs=1e-12), "parameter": "m2", "value": 6.0}]


# ---------------------------------------------------------------- (7) determinism

def run_bytes(*overrides: str) -> list[tuple[int, bytes]]:
    rig = Rig(*overrides)
    rig.enable()
    for k in range(30):
        rig.command_all(0x0F, (k * 37) % 400 - 200)
    return [(cob, data) for cob, data, _ in rig.sent]


def test_same_seed_same_bytes_other_seed_other_bytes():
    """Same scenario and seed, same input: identical frame byte streams; another seed changes
    the torque noise and so the encoder frames."""
    a = run_bytes()
    assert a == run_bytes()
    b = run_bytes("seed=1")
    assert [cob for cob, _ in b] == [cob for cob, _ in a]
    assert b != a


# ---------------------------------------------------------------- the bus-leak guard itself

def test_conftest_guard_fails_a_test_that_leaks_a_virtual_bus(pytester):
    """The autouse guard of tests/conftest.py fails a test that leaves a virtual bus open, passes
    one that shuts its bus down, and closes the leaked bus so later tests are unaffected."""
    pytester.makeconftest((Path(__file__).parent / "conftest.py").read_text().replace(
        'pytest_plugins = ("pytester",)', ""))
    pytester.makepyfile(test_leaks=textwrap.dedent("""
        import can

        OPEN = []

        def test_leaks():
            OPEN.append(can.Bus(interface="virtual", channel="guard-selftest"))

        def test_closes():
            with can.Bus(interface="virtual", channel="guard-selftest"):
                pass
    """))
    result = pytester.runpytest_inprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2, errors=1)
    result.stdout.fnmatch_lines(["*left 1 python-can virtual bus(es) open on channel(s) 'guard-selftest'*"])
    assert "guard-selftest" not in _virtual.channels  # the guard shut the leaked bus down
