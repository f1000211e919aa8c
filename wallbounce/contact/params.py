"""Parameters of both contact models, in one place so that they cannot disagree (one mu for both)."""

import dataclasses

from wallbounce.model.bounds import bounded, non_negative, positive


@dataclasses.dataclass
class ContactParams:
    """The soft model of the contact-implicit MPC (eq. 11: f_max N, alpha 1/m, beta m) with its penalty
    weights (VI-B.2), the hybrid MPC's closed-contact normal-force range (N), its touch-down speed
    limit and the penalty of its relaxed rows, the friction coefficient of both, and the body's
    clearance from the walls in both."""

    mu: float = positive(0.6)
    f_max: float = positive(50.0)
    # A soft contact that reaches about 10 cm beyond the wall: the CI-MPC needs that much gradient to
    # discover a wall from hands at their nominal pose (7 N at contact, 0.4 N 5 cm away).
    alpha: float = positive(30.0)
    beta: float = non_negative(0.03)
    penetration_weight: float = non_negative(3.0e3)  # cost 0.5 w d^2 per metre of penetration d
    # cost 0.5 w |lambda pdot|^2: high enough that contacts stick, not bounce
    slip_weight: float = non_negative(3.0)
    friction_weight: float = non_negative(30.0)  # cost 0.5 w (|alpha| - mu)^2 beyond the pyramid
    min_normal_force: float = non_negative(0.0)  # eq. 14's "> 0", as a closed bound
    # Per hand, N: the hybrid MPC's cap on a closed contact's normal force, under which the force is
    # held to what the arm's joints can hold at its planned angles (contact.hybrid's torque rows:
    # 58 N along a horizontal normal at the nominal pose). The paper's 30 N (it saw about 20 N) left a
    # shove's brace short of what the arms give (issue 19); a cap of 100 N or more slowed the return of
    # a robot shoved against its wall (CHANGELOG.md).
    max_normal_force: float = positive(60.0)
    # N: the hybrid MPC's contact-force weight is 1 / force_scale per component, the typical force it
    # plans with (the paper's bound), apart from the bound so that raising the bound does not cheapen
    # every push.
    force_scale: float = positive(30.0)

    def problems(self):
        if self.min_normal_force > self.max_normal_force:
            yield "min_normal_force", f"must not exceed max_normal_force ({self.max_normal_force})"
    # A hand's speed along the wall normal over a stage whose midpoint is s before it touches down, at
    # most touch_down_speed + touch_down_deceleration s (m/s, m/s^2), and a contact the measured hand
    # cannot reach so soon postponed until it can (mpc.hybrid_mpc.reachable_schedule): a soft
    # touch-down, with its partners in the arm controller (braking, force ramp; control.arm_controller).
    # The deceleration is what keeps a braking push: a hand reaching fast is to touch about when a
    # full-speed reach would, slowing over its last few centimetres only (a gentle one, slowing it from
    # a decimetre out, delayed the pillar turn's push until the robot had run past its turn).
    # On by default, as are its partners (issue 19: a hand meets a wall at most 0.2 m/s); null: no
    # bound, the hand strikes the wall as fast as the plan brings it.
    touch_down_speed: float | None = bounded(0.1, low=0.0, note="m/s; null: no bound")
    touch_down_deceleration: float = non_negative(20.0)
    # Cost of relaxing a hybrid row that can conflict (hand velocity, gap) by one of its typical
    # magnitudes (0.1 m/s, 1 cm): an exact (L1) penalty, above the rows' multipliers, so that a
    # relaxation is used only where the hard rows have no solution (wallbounce.mpc.hybrid_slack).
    slack_penalty: float = positive(1.0e3)
    # Whole-body clearance (wallbounce.contact.clearance): the ball and the column's spheres at least
    # body_clearance (m) from every shape, a linearised row in the hybrid MPC and, in the
    # contact-implicit MPC, a penalty 0.5 w d^2 per metre d nearer than that (clearance_weight: a
    # centimetre costs what a position error of 17 cm does).
    body_clearance: float = non_negative(0.03)
    clearance_weight: float = non_negative(3.0e4)
    # A sphere the measurement finds nearer than its clearance (a shove put the column against the
    # wall) is asked by both MPCs to come no nearer than its approach carries it when braked at this
    # deceleration (m/s^2), not to be at the clearance one stage later (contact.clearance.recovering_margins).
    # A ball-balancing robot brakes its body by leaning, a = g tan(lean): 0.5 m/s^2 is a lean of
    # 3 deg, a tenth of what the drive can give the whole robot (105 N on 21.6 kg), which the balance
    # makes without lunging. At most g: a lean of 45 deg.
    clearance_deceleration: float = positive(0.5, high=9.81, note="m/s^2; at most a lean of 45 deg")
    # A hand kept hand_clearance (m) from every obstacle present (it pushes on walls only), by the same
    # rows and penalty.
    hand_clearance: float = non_negative(0.01)
