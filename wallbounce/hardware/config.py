"""The hardware file (`wallbounce/diagrams/hardware.yaml`): which scenario's controller runs, the LCM URL and
channels, the watchdog, and the command limits."""

import dataclasses
from pathlib import Path

from wallbounce.hardware.messages import (
    COMMAND_SIZE,
    LcmBus,
)
from wallbounce.hardware.plausibility import PlausibilityLimits
from wallbounce.hardware.scheduling import DEFAULT_REAL_TIME_PRIORITY
from wallbounce.model.bounds import bounded, positive
from wallbounce.sim.scenario import DIAGRAMS_DIR, ScenarioError, load_scenario
from wallbounce.sim.schema import parse_typed, read_input


@dataclasses.dataclass
class CommandLimits:
    """Limits every command passes (COMMAND_SIZE numbers each, lcm_messages' order; N m and N m/s).

    `max_torque` empty: the model's actuator effort limits (the ball's drive force limit times the
    ball radius for the drive torques). The rate limit holds between consecutive published commands;
    the first command of a session (nothing published before it to be near) is only clamped.
    """

    max_torque: list[float] = positive(default_factory=list, lengths=(0, COMMAND_SIZE),
                                       note="ball x, y, yaw, 6 arm joints")
    max_torque_rate: list[float] = positive(default_factory=lambda: [2000.0, 2000.0, 1500.0] + [5000.0] * 6,
                                            lengths=(COMMAND_SIZE,), note="ball x, y, yaw, 6 arm joints")


@dataclasses.dataclass
class HardwareConfig:
    """wallbounce/diagrams/hardware.yaml: the controller's scenario, the bus, the watchdog and the limits.

    `scenario` is a scenario file (its controller, gains, walls and goal; its plant, pushes and
    duration are the robot's business), relative to this file's directory. `real_time` (default
    true): the MPCs solve asynchronously on the wall clock (the scenario's `latency.real_time`), so
    no state waits for a solve; false keeps the scenario's own setting (fixed latencies: each state
    may wait for the plan due at its time, which only a robot in lockstep can afford).
    `real_time_priority` (1-99; 0: normal scheduling): the loop runs SCHED_FIFO at this priority
    while it answers the robot (`MessageDrivenLoop.run`; wallbounce.hardware.scheduling: refused by
    the OS, a warning and normal priority), its MPC workers below it.
    """

    scenario: str = bounded("disturbance_rejection.yaml", pattern=r".+\.ya?ml", note="a scenario file")
    lcm: LcmBus = dataclasses.field(default_factory=LcmBus)
    state_timeout: float = positive(0.1)  # s without a state message before the watchdog publishes SAFE commands
    safe_command_rate: float = positive(20.0, high=1000.0)  # Hz, SAFE commands while the watchdog is active
    status_rate: float = positive(10.0, high=1000.0)  # Hz, controller_status_t
    poll_timeout: float = positive(0.02)  # s, longest wait for a message (how quickly a stop request is seen)
    # s: a state further ahead of the last one is held back until the next shows whether the clock moved
    # (MessageFilter); below state_timeout, since a longer genuine gap trips the watchdog anyway.
    max_utime_jump: float = positive(0.05)
    plausibility: PlausibilityLimits = dataclasses.field(default_factory=PlausibilityLimits)
    # s: a state further ahead of the controller's clock is jumped to, skipping the ticks in between.
    max_catch_up: float = positive(0.015)
    limits: CommandLimits = dataclasses.field(default_factory=CommandLimits)
    real_time: bool = True
    real_time_priority: int = bounded(DEFAULT_REAL_TIME_PRIORITY, low=0, high=99, note="SCHED_FIFO, 0: normal")


def load_hardware_config(path: str | Path) -> tuple[HardwareConfig, object]:
    """Reads a hardware configuration and its scenario: (config, scenario). Raises ScenarioError
    (`FILE: KEY: REASON`) for an unreadable or invalid file."""
    path = Path(path)
    # The scenario loader's parsing and checks: a bad key, type or value is named by its key path.
    config = parse_typed(read_input(path, ScenarioError), HardwareConfig, str(path), ScenarioError)
    scenario_path = (path.parent / config.scenario) if not Path(config.scenario).is_absolute() else Path(config.scenario)
    return config, load_scenario(scenario_path)


def controller_scenario(config: HardwareConfig, scenario):
    """The scenario as the hardware controller runs it: with `config.real_time`, its MPCs on the
    wall clock (`latency.real_time`)."""
    if not config.real_time or scenario.latency.real_time:
        return scenario
    return dataclasses.replace(scenario, latency=dataclasses.replace(scenario.latency, real_time=True))


DEFAULT_HARDWARE_CONFIG = DIAGRAMS_DIR / "hardware.yaml"
