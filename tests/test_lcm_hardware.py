"""The hardware side (wallbounce.hardware): its configuration, its LeafSystems by their ports, and the
message-driven loop fed directly on an in-process bus (memq://) with every fault the bus can bring."""

import logging
import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue

from wallbounce.control.offset_observer import corrected_state
from wallbounce.hardware.config import DEFAULT_HARDWARE_CONFIG, HardwareConfig, load_hardware_config
from wallbounce.hardware.diagram import CommandEncoder, CommandLimiter, RobotStateDecoder, model_torque_limits
from wallbounce.hardware.loop import EVENT_TIME_TOLERANCE, MessageDrivenLoop, StopFlag
from wallbounce.hardware.messages import COMMAND_SIZE, LcmConnection, StateCodec, command_torque
from wallbounce.lcmtypes import command_t, controller_status_t, robot_state_t
from wallbounce.model.robot import NOMINAL_ARM_POSITIONS
from wallbounce.sim.scenario import ScenarioError, parse_scenario

BALANCE = parse_scenario("{controller: balance, visualization: {meshcat: false}}")
WALL_SCENARIO = ("{controller: bilevel, visualization: {meshcat: false}, "
                 "walls: [{start: [0.55, -1.5], end: [0.55, 1.5]}]}")


def test_shipped_configuration_loads():
    config, scenario = load_hardware_config(DEFAULT_HARDWARE_CONFIG)
    assert config.lcm.url == "udpm://239.255.76.67:7667?ttl=0"
    assert scenario.name == "disturbance_rejection" and scenario.controller == "bilevel"
    assert len(config.limits.max_torque_rate) == COMMAND_SIZE


@pytest.mark.parametrize("text, key", [
    ("state_timeout: -1", "state_timeout"),
    ("stat_timeout: 1", "stat_timeout"),
    ("lcm: {url: 'http://x'}", "lcm.url"),
    ("lcm: {chanel: X}", "lcm.chanel"),
    ("limits: {max_torque: [1, 2]}", "limits.max_torque"),
    ("limits: {max_torque_rate: 3}", "limits.max_torque_rate"),
    ("scenario: missing.yaml", ""),
    ("real_time_priority: 100", "real_time_priority"),
    ("real_time_priority: -1", "real_time_priority"),
])
def test_bad_configuration_names_file_and_key(tmp_path, text, key):
    path = tmp_path / "hw.yaml"
    path.write_text(f"scenario: {DEFAULT_HARDWARE_CONFIG.parent / 'disturbance_rejection.yaml'}\n{text}\n")
    with pytest.raises(ScenarioError) as error:
        load_hardware_config(path)
    assert str(path) in str(error.value) or "missing.yaml" in str(error.value)
    if key:
        assert error.value.key == key


def test_decoder_gives_the_plant_state_of_the_message(shmoobot):
    plant, instance, _ = shmoobot
    decoder = RobotStateDecoder(plant, instance)
    assert decoder.get_output_port().size() == plant.num_multibody_states()
    context = decoder.CreateDefaultContext()
    np.testing.assert_array_equal(decoder.get_output_port().Eval(context),
                                  plant.GetPositionsAndVelocities(plant.CreateDefaultContext()))
    state = np.linspace(-1, 1, plant.num_multibody_states())
    decoder.get_input_port().FixValue(context, AbstractValue.Make(StateCodec(plant, instance).message(state, 7)))
    np.testing.assert_array_equal(decoder.get_output_port().Eval(context), state)


def _limiter():
    limiter = CommandLimiter(np.full(COMMAND_SIZE, 5.0), np.full(COMMAND_SIZE, 100.0))
    context = limiter.CreateDefaultContext()
    return limiter, context


def _publish(limiter, context):
    """What the loop does on publication: latch the output."""
    out = limiter.get_output_port().Eval(context).copy()
    discrete = limiter.AllocateDiscreteVariables()
    limiter.CalcForcedDiscreteVariableUpdate(context, discrete)
    context.SetDiscreteState(discrete)
    return out


def test_limiter_clamps_the_first_command():
    limiter, context = _limiter()
    assert limiter.get_input_port().size() == limiter.get_output_port().size() == COMMAND_SIZE
    limiter.get_input_port().FixValue(context, np.array([9.0, -9.0, 1.0, *range(6)]))
    np.testing.assert_array_equal(_publish(limiter, context), [5.0, -5.0, 1.0, 0, 1, 2, 3, 4, 5])


def test_limiter_limits_the_rate_between_published_commands():
    limiter, context = _limiter()
    limiter.get_input_port().FixValue(context, np.zeros(COMMAND_SIZE))
    _publish(limiter, context)
    context.SetTime(0.01)  # 100 N m/s for 10 ms: at most 1 N m of change
    limiter.get_input_port().FixValue(context, np.full(COMMAND_SIZE, 4.0))
    np.testing.assert_allclose(_publish(limiter, context), np.ones(COMMAND_SIZE))
    context.SetTime(0.02)
    limiter.get_input_port().FixValue(context, np.full(COMMAND_SIZE, -4.0))
    np.testing.assert_allclose(_publish(limiter, context), np.zeros(COMMAND_SIZE))
    limiter.forget(context)
    np.testing.assert_allclose(limiter.get_output_port().Eval(context), np.full(COMMAND_SIZE, -4.0))


def test_limiter_turns_a_non_finite_command_into_zero():
    limiter, context = _limiter()
    limiter.get_input_port().FixValue(context, np.array([np.nan] + [1.0] * 8))
    np.testing.assert_array_equal(limiter.get_output_port().Eval(context), np.zeros(COMMAND_SIZE))


def test_encoder_answers_the_state_it_was_given():
    encoder = CommandEncoder(command_t.MODE_BALANCE)
    context = encoder.CreateDefaultContext()
    encoder.GetInputPort("torque").FixValue(context, np.arange(9.0))
    state = robot_state_t()
    state.utime = 4242
    encoder.GetInputPort("state_message").FixValue(context, AbstractValue.Make(state))
    command = encoder.GetOutputPort("command").Eval(context)
    assert (command.state_utime, command.mode) == (4242, command_t.MODE_BALANCE)
    np.testing.assert_array_equal(command_torque(command), np.arange(9.0))


def test_model_torque_limits_come_from_the_model(shmoobot):
    plant, instance, idx = shmoobot
    limits = model_torque_limits(plant, instance)
    assert limits[0] == pytest.approx(105.0 * idx.ball_radius) and limits[2] == 6.0
    assert list(limits[3:6]) == [20.0, 20.0, 12.0]


class Harness:
    """The loop on memq://, fed state payloads directly, with every command it publishes recorded."""

    def __init__(self, scenario=BALANCE, **config):
        self.lcm = LcmConnection("memq://")
        self.loop = MessageDrivenLoop(HardwareConfig(**config), scenario, lcm=self.lcm)
        self.commands: list[command_t] = []
        self.statuses: list[controller_status_t] = []
        self.lcm.subscribe(self.loop.config.lcm.command_channel, lambda d: self.commands.append(command_t.decode(d)))
        self.lcm.subscribe(self.loop.config.lcm.status_channel,
                           lambda d: self.statuses.append(controller_status_t.decode(d)))
        self.codec = self.loop.system.decoder.codec
        self.state = np.zeros(self.codec.size)
        self.state[self.codec.indices.arm_q] = NOMINAL_ARM_POSITIONS

    def message(self, utime: int, **fields) -> bytes:
        msg = self.codec.message(self.state, utime)
        for name, value in fields.items():
            setattr(msg, name, value)
        return msg.encode()

    def send(self, *payloads: bytes) -> None:
        for data in payloads:
            self.lcm.publish(self.loop.config.lcm.state_channel, data)
        self.loop.spin_once(0.0)
        self.flush()

    def flush(self) -> None:
        """Delivers what the loop published (memq delivers on the next handle)."""
        self.lcm.drain()

    def answered(self) -> list[int]:
        return [c.state_utime for c in self.commands if c.mode != command_t.MODE_SAFE]


def test_loop_answers_each_state_with_a_limited_command():
    h = Harness()
    for k in range(5):
        h.send(h.message(5000 * k))
    assert h.answered() == [0, 5000, 10000, 15000, 20000]
    assert all(c.mode == command_t.MODE_BALANCE for c in h.commands)
    assert h.loop.simulator.get_context().get_time() == pytest.approx(0.02)
    assert h.loop.counters.states_stepped == 5 and h.loop.counters.sessions == 1


def test_faults_never_reach_an_actuator_and_are_counted():
    """Every tenth state dropped, one delayed past newer ones, duplicates, out-of-order utimes, NaN
    fields and truncated payloads: only the good states are answered, the loop runs on, the counters
    show each fault."""
    h = Harness()
    period = 5000
    good, expected = [], []
    delayed = None
    for k in range(60):
        utime = period * k
        if k % 10 == 9:
            continue  # dropped
        if k == 20:
            delayed = h.message(utime)  # held back, delivered after k = 22
            continue
        payloads = [h.message(utime)]
        if k % 10 == 3:
            payloads.append(h.message(utime, ball_velocity=[9.0, 9.0]))  # duplicated utime, other content
        if k % 10 == 4:
            payloads.append(h.message(utime - 2 * period))  # out of order
        if k % 10 == 5:
            payloads = [h.message(utime, body_ypr_rate=[0.0, math.nan, 0.0])]  # NaN: the state is lost
        if k % 10 == 6:
            payloads = [h.message(utime)[:-13], h.message(utime)]  # truncated, then the real one
        if k == 22:
            payloads.append(delayed)
        h.send(*payloads)
        if k % 10 != 5:
            expected.append(utime)
            good.append(utime)
    assert h.answered() == expected  # one command per good state, in order, nothing else
    for c in h.commands:
        assert np.all(np.isfinite(command_torque(c)))
    counts = h.loop.filter.rejects.counts
    assert counts["duplicate_utime"] == 6
    assert counts["out_of_order_utime"] == 6 + 1  # the injected ones and the delayed one
    assert counts["non_finite"] == 6
    assert counts["truncated"] == 6
    assert h.loop.counters.states_accepted == len(good)
    # The controller never saw the duplicate's 9 m/s: its plan holds the robot still.
    assert max(abs(c.ball_torque[0]) for c in h.commands) < 1.0
    h.loop.publish_status(0.0)
    h.flush()
    status = h.statuses[-1]
    reported = dict(zip(status.reject_reason, status.reject_count))
    assert reported["non_finite"] == 6 and reported["truncated"] == 6 and reported["duplicate_utime"] == 6
    assert status.states_accepted == len(good)


def test_several_waiting_states_are_stepped_on_the_newest_only():
    h = Harness()
    h.send(h.message(0))
    h.send(h.message(5000), h.message(10000), h.message(15000))
    assert h.answered() == [0, 15000]
    assert h.loop.counters.superseded == 2


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_watchdog_publishes_safe_commands_logs_once_and_resumes(caplog):
    clock = FakeClock()
    lcm = LcmConnection("memq://")
    loop = MessageDrivenLoop(HardwareConfig(state_timeout=0.1, safe_command_rate=20.0), BALANCE, lcm=lcm, clock=clock)
    commands = []
    lcm.subscribe(loop.config.lcm.command_channel, lambda d: commands.append(command_t.decode(d)))
    codec = loop.system.decoder.codec
    state = np.zeros(codec.size)

    def send(utime):
        lcm.publish(loop.config.lcm.state_channel, codec.message(state, utime).encode())
        spin()

    def spin():
        loop.spin_once(0.0)
        lcm.drain()

    with caplog.at_level(logging.WARNING, logger="wallbounce.hardware"):
        send(0)
        clock.now = 0.05
        spin()
        assert [c.mode for c in commands] == [command_t.MODE_BALANCE]
        for step in range(1, 11):  # silence for 0.5 s
            clock.now = 0.05 + 0.05 * step
            spin()
        safe = [c for c in commands if c.mode == command_t.MODE_SAFE]
        assert 5 <= len(safe) <= 10 and all(not np.any(command_torque(c)) for c in safe)
        assert all(c.state_utime == 0 for c in safe)
        assert loop.counters.watchdog_trips == 1
        assert sum("watchdog: no state" in r.getMessage() for r in caplog.records) == 1
        send(7_000_000)  # the robot is back, its clock far ahead: a new session from here
    assert commands[-1].mode == command_t.MODE_BALANCE and commands[-1].state_utime == 7_000_000
    assert loop.counters.sessions == 2 and not loop._watchdog_active
    assert any("back" in r.getMessage() for r in caplog.records)
    # A new session's clock from zero (the loop ends each state just past the events at its time).
    assert 0.0 < loop.simulator.get_context().get_time() <= EVENT_TIME_TOLERANCE


def test_run_stops_on_the_stop_flag_with_a_safe_command():
    h = Harness()
    stop = StopFlag()
    stop.set()
    h.loop.run(stop)
    h.flush()
    assert h.commands[-1].mode == command_t.MODE_SAFE


def _status_after_states(h, count: int):
    """Sends `count` states 5 ms apart, then publishes a status; the status received."""
    for k in range(count):
        h.send(h.message(5000 * k))
    h.loop.publish_status(0.0)
    h.flush()
    return h.statuses[-1]


def test_bilevel_loop_reports_its_mpcs_in_the_status():
    scenario = parse_scenario(WALL_SCENARIO)
    h = Harness(scenario, real_time=False)  # each tick solved when its plan is due (tests/test_realtime.py: not)
    status = _status_after_states(h, 3)
    assert all(c.mode == command_t.MODE_BILEVEL for c in h.commands)
    assert status.mode == command_t.MODE_BILEVEL
    assert status.contact_implicit_solve_ms > 0 and status.hybrid_solve_ms > 0
    assert status.num_contact_intervals == len(status.contact_arm)


def _count_calls(monkeypatch, counts: dict, cls, name: str) -> None:
    """Counts the calls of cls.name in counts[cls.__name__] (patched before the systems are built,
    which bind their callbacks at construction)."""
    method = getattr(cls, name)

    def counted(self, *args):
        counts[cls.__name__] += 1
        return method(self, *args)

    counts[cls.__name__] = 0
    monkeypatch.setattr(cls, name, counted)


def test_each_state_evaluates_the_state_to_command_chain_once(monkeypatch):
    """Bi-level controller, states 5 ms apart (the robot's rate), the MPCs ticking in between at their
    rates: per state one estimate, one plan evaluation, one body and one arm command."""
    from wallbounce.control.arm_controller import ArmController
    from wallbounce.control.body_controller import BodyController
    from wallbounce.control.estimator import SrbStateEstimator
    from wallbounce.control.plan_follower import PlanFollower

    counts: dict[str, int] = {}
    for cls, name in ((SrbStateEstimator, "_calc_estimate"), (PlanFollower, "_calc_values"),
                      (BodyController, "_calc_command"), (ArmController, "_calc_torque")):
        _count_calls(monkeypatch, counts, cls, name)
    h = Harness(parse_scenario(WALL_SCENARIO), real_time=False)
    idx = h.codec.indices
    states = 8
    for k in range(states):
        h.state[idx.base_q[0]] = 0.01 * k  # a new state each time: nothing is cached across messages
        h.send(h.message(5000 * k))
    assert h.answered() == [5000 * k for k in range(states)]
    assert counts == {name: states for name in counts}


def test_the_mpcs_tick_at_a_states_time_solves_from_that_state():
    """The hybrid MPC ticks at each state's time (200 Hz, as the states come): from the state just
    received, corrected by the CoM-offset observer's estimate before its update at that time (the
    MPCs' x), as in simulation the updates at t see the plant's state at t."""
    h = Harness(parse_scenario(WALL_SCENARIO), real_time=False)
    idx = h.codec.indices
    hybrid = h.loop.system.controller.stack["hybrid_mpc"]
    estimator, observer = h.loop.system.controller.estimator, h.loop.system.controller.observer
    for k in range(3):
        h.state[idx.base_q[0]] = 0.01 * k
        # The tick at the state's time, like the observer's update then, sees the estimate before it.
        offset = np.zeros(2) if h.loop.simulator is None else (  # a session starts at no offset
            observer.estimate(observer.GetMyContextFromRoot(h.loop.simulator.get_context())))
        h.send(h.message(5000 * k))
        root = h.loop.simulator.get_context()
        x = corrected_state(observer.model, estimator.get_x_output_port().Eval(
            estimator.GetMyContextFromRoot(root)), offset)
        memory = hybrid.memory(hybrid.GetMyContextFromRoot(root))
        assert memory.ticks == k + 1
        np.testing.assert_array_equal(memory.last_x0, x)


def test_contact_implicit_loop_reports_its_mpc_and_no_hybrid_one_in_the_status():
    """A controller without the hybrid MPC (and so without a schedule extractor): its status has the
    contact-implicit MPC's solve time and plan age, the hybrid MPC's fields at their defaults."""
    scenario = parse_scenario("{controller: contact_implicit, visualization: {meshcat: false}, "
                              "latency: {contact_implicit: 0.01}, walls: [{start: [0.55, -1.5], end: [0.55, 1.5]}]}")
    h = Harness(scenario, real_time=False)
    status = _status_after_states(h, 4)  # past the draft's latency
    assert all(c.mode == command_t.MODE_CONTACT_IMPLICIT for c in h.commands)
    assert status.mode == command_t.MODE_CONTACT_IMPLICIT
    assert status.contact_implicit_solve_ms > 0 and status.hybrid_solve_ms == -1.0
    assert status.hybrid_failures == 0 and status.num_contact_intervals == 0
    assert status.plan_age_ms >= 0 and status.draft_age_ms == -1.0


def test_stop_flag_is_set_by_sigterm_and_sigint():
    import os
    import signal

    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        for sig in saved:
            flag = StopFlag()
            flag.install()
            assert not flag
            os.kill(os.getpid(), sig)
            assert flag and flag.signal_name == signal.Signals(sig).name
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def test_hardware_cli_reports_a_bad_configuration(tmp_path, capsys):
    from wallbounce.cli import main

    path = tmp_path / "hw.yaml"
    path.write_text("state_timeout: zero\n")
    assert main(["hardware", str(path)]) == 2
    assert f"{path}: state_timeout:" in capsys.readouterr().err


def test_a_lagging_controller_jumps_to_the_newest_state_instead_of_running_every_tick():
    h = Harness(max_catch_up=0.05)  # not the default: room for the 40 ms step below
    h.send(h.message(0))
    h.send(h.message(40_000))  # 40 ms ahead: within max_catch_up, advanced through
    assert h.loop.counters.clock_jumps == 0
    # 200 ms ahead, the states between waiting with it (a lone state that far ahead would be held back
    # as a possible outlier: max_utime_jump): the newest is stepped on, jumped to.
    h.send(*(h.message(utime) for utime in range(45_000, 240_001, 5_000)))
    assert h.loop.counters.clock_jumps == 1
    assert h.loop.counters.skipped_time == pytest.approx(0.2)
    assert h.loop.simulator.get_context().get_time() == pytest.approx(0.24)
    h.send(h.message(245_000))
    assert h.answered() == [0, 40_000, 240_000, 245_000]
    assert h.loop.counters.clock_jumps == 1
