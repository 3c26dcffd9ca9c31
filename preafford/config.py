"""Configuration dataclasses: one per concern, every field documented, validated on creation.

Units are SI throughout (m, s, kg, N, rad) unless a field name says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace


def _positive(obj: object, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(
                f"{type(obj).__name__}.{n} must be a positive finite number, got {v!r}"
            )


def check_max_slip(value: object, name: str) -> None:
    """Raise unless ``value`` is a grasp success rule's max_slip: metres > 0, or None."""
    if value is not None and not (
        isinstance(value, int | float) and math.isfinite(value) and value > 0
    ):
        raise ValueError(
            f"{name} must be a distance in metres > 0, or None (the paper's lift and turn), "
            f"got {value!r}"
        )


@dataclass(frozen=True)
class PhysicsConfig:
    """PhysX (CPU) world settings. Defaults measured in notes/sapien.md."""

    #: Simulation step (s). 1/240 with 20 position iterations slips 1.5 mm in a held grasp.
    timestep: float = 1 / 240
    #: Solver position iterations per step (more = stiffer contacts, slower).
    solver_position_iterations: int = 20
    #: Solver velocity iterations per step.
    solver_velocity_iterations: int = 1
    #: Distance (m) at which PhysX starts generating contacts.
    contact_offset: float = 0.002
    #: Restitution of every material (0: no bouncing).
    restitution: float = 0.0
    #: Friction of the gripper fingers (rubber pads).
    finger_friction: float = 1.0
    #: Friction of the gripper palm.
    palm_friction: float = 0.5
    #: A body faster than this (m/s) or spinning faster than max_angular_speed (rad/s) means
    #: the simulation blew up; the outcome is flagged and never counted as a success.
    max_linear_speed: float = 20.0
    max_angular_speed: float = 200.0
    #: Settling: an object is at rest when its speed stays below these for settle_window s.
    rest_linear_speed: float = 0.005
    rest_angular_speed: float = 0.05
    settle_window: float = 0.1
    #: Longest time (s) an object is given to come to rest after a drop or an action.
    max_settle_time: float = 2.0

    def __post_init__(self) -> None:
        _positive(
            self,
            "timestep",
            "contact_offset",
            "max_linear_speed",
            "max_angular_speed",
            "settle_window",
            "max_settle_time",
            "rest_linear_speed",
            "rest_angular_speed",
        )
        if self.timestep > 0.02:
            raise ValueError(f"PhysicsConfig.timestep {self.timestep} s is too coarse; use <= 0.02")
        if self.solver_position_iterations < 1 or self.solver_velocity_iterations < 0:
            raise ValueError(
                "PhysicsConfig solver iterations must be >= 1 (position), >= 0 (velocity)"
            )

    @property
    def steps_per_second(self) -> int:
        return round(1 / self.timestep)


@dataclass(frozen=True)
class GripperConfig:
    """Franka-hand-like floating parallel gripper. See preafford/sim/gripper.py for the frame."""

    #: Largest distance between the finger pads (m). Franka: 0.08.
    max_opening: float = 0.08
    #: Finger length from the palm face to the fingertip (m). Franka: ~0.054.
    finger_length: float = 0.054
    #: Finger extent along the gripper x axis (m).
    finger_width: float = 0.02
    #: Finger extent along the closing axis (m).
    finger_thickness: float = 0.02
    #: The inner pad starts this far above the fingertip (m); below it the fingertip is
    #: chamfered outwards (a rounded fingertip), so material lower than this on a support
    #: cannot be pinched. This is what makes flat objects on a table ungraspable.
    pad_clearance: float = 0.012
    #: Horizontal run of the fingertip chamfer (m); with pad_clearance it sets the chamfer
    #: slope: its normal is atan(run / clearance) from horizontal, steeper than the finger
    #: friction cone, so a chamfer contact cannot hold an object.
    chamfer_run: float = 0.016
    #: Palm box along (x, closing y, approach z) (m). Franka: ~0.06 x 0.2 x 0.07.
    palm_size: tuple[float, float, float] = (0.06, 0.20, 0.066)
    #: Distance from the grasp origin back to where the pads start (m): the grasp origin
    #: lies this far behind the start of the pad, in the pad's lower part.
    grasp_depth: float = 0.010
    #: Gripper mass (kg) and finger mass (kg).
    palm_mass: float = 0.7
    finger_mass: float = 0.05
    #: Root pose drive (stiffness N/m, damping N s/m, force limit N).
    drive_stiffness: float = 3e4
    drive_damping: float = 2e3
    drive_force_limit: float = 200.0
    #: Rotational drive (stiffness N m/rad, damping N m s/rad, torque limit N m).
    rot_stiffness: float = 1e3
    rot_damping: float = 1e2
    rot_force_limit: float = 50.0
    #: Finger joint drives: stiffness 1e3 squeezes an 8 mm plate with only ~4 N (slips).
    finger_stiffness: float = 1e4
    finger_damping: float = 1e2
    #: Squeeze force per finger (N): the Franka Hand's continuous force. At 40 N a 1.2 kg
    #: laptop held by its overhang turned in the grip (2 of 12 axis grasps held, 9 at 70 N)
    #: and the default pipeline retrained at 70 N scores higher (README, Evaluation).
    finger_force_limit: float = 70.0

    def __post_init__(self) -> None:
        _positive(
            self,
            "max_opening",
            "finger_length",
            "finger_width",
            "finger_thickness",
            "pad_clearance",
            "chamfer_run",
            "grasp_depth",
            "palm_mass",
            "finger_mass",
            "drive_stiffness",
            "drive_damping",
            "drive_force_limit",
            "finger_stiffness",
            "finger_damping",
            "finger_force_limit",
            "rot_stiffness",
            "rot_damping",
            "rot_force_limit",
        )
        if self.chamfer_run > self.finger_thickness:
            raise ValueError("GripperConfig.chamfer_run must not exceed finger_thickness")
        if self.pad_clearance + self.grasp_depth >= self.finger_length:
            raise ValueError("GripperConfig: pad_clearance + grasp_depth must be < finger_length")

    @property
    def tip_z(self) -> float:
        """Fingertip position along the approach axis in the gripper frame (m)."""
        return self.pad_clearance + self.grasp_depth


@dataclass(frozen=True)
class PushConfig:
    """Execution of the paper's push primitive (eq. 1)."""

    #: Horizontal speed of the pushing fingertips (m/s).
    speed: float = 0.1
    #: Vertical speed when lowering / lifting (m/s).
    vertical_speed: float = 0.25
    #: Fingertips never go lower than this above the support under them (m).
    min_tip_height: float = 0.003
    #: The fingertips push this far below the contact point's height (m), clamped by
    #: min_tip_height: the push hits the object's side below the clicked point.
    below_contact: float = 0.01
    #: Horizontal gap between the fingers' leading face and the object at the start (m).
    start_gap: float = 0.015
    #: Height above the start point the gripper is teleported to before lowering (m).
    approach_height: float = 0.05
    #: Longest allowed displacement (m); larger pushes are rejected as absurd.
    max_displacement: float = 0.5
    #: Contact point must lie within this distance of the object's surface (m).
    max_contact_distance: float = 0.02
    #: Force (N) between gripper and environment above which the push is flagged as a collision.
    collision_force: float = 30.0

    def __post_init__(self) -> None:
        _positive(
            self,
            "speed",
            "vertical_speed",
            "min_tip_height",
            "start_gap",
            "approach_height",
            "max_displacement",
            "max_contact_distance",
            "collision_force",
        )


@dataclass(frozen=True)
class GraspConfig:
    """Execution of the grasp primitive (eq. 2) and its success criterion."""

    #: Start this far back along the approach axis from the grasp pose (m).
    pregrasp_distance: float = 0.08
    #: Approach speed (m/s).
    approach_speed: float = 0.15
    #: Once the grasp origin reaches the contact point (a surface point), the gripper goes
    #: on this far along the approach (m), unless the contact guard stops it first, so the
    #: pads close around the material behind the surface rather than on its skin.
    dive: float = 0.03
    #: Time to close the fingers (s).
    close_time: float = 0.4
    #: Lift height dz (m) and lift speed (m/s).
    lift_height: float = 0.15
    lift_speed: float = 0.3
    #: Hold duration dt after the lift (s).
    hold_time: float = 0.5
    #: theta_v: the object must rise more than this (m). 2/3 of the lift: a held object rises
    #: with the gripper, one that slipped out or was only nudged does not.
    theta_v: float = 0.10
    #: theta_r: the object may rotate at most this much relative to the gripper while
    #: lifted and held (rad, 15 degrees): a pinch that swings freely is not a grasp.
    theta_r: float = math.radians(15.0)
    #: An optional third criterion, not the paper's: the largest displacement (m) of the
    #: object's origin in the hand between closing and the end of the hold. None (the
    #: paper's rule, and the simulation issue's): a grasp succeeds when the object rose
    #: more than theta_v and turned less than theta_r; the displacement is still measured
    #: (GraspOutcome.slip). With 0.02, as the shipped model's grasp labels were made,
    #: 932 of the 15,409 grasps of a default pipeline's grasp data (2026-12-21) that meet
    #: both of the paper's criteria failed it, with 2.1-3.2 cm (10th-90th percentile; lift
    #: 11-15 cm of 15, turn 1-13 degrees): mostly the turn within theta_r carrying the
    #: origin of a long object round the pads, not a grasp letting go (README, Grasp
    #: success).
    max_slip: float | None = None
    #: Force (N) of the fingers/palm on the environment that stops the approach (guard).
    approach_force_guard: float = 15.0
    #: Contact point must lie within this distance of the object's surface (m).
    max_contact_distance: float = 0.02
    #: Penetration (m) of the start pose into anything that counts as "start in collision".
    start_penetration: float = 0.002

    def __post_init__(self) -> None:
        _positive(
            self,
            "pregrasp_distance",
            "approach_speed",
            "dive",
            "close_time",
            "lift_height",
            "lift_speed",
            "hold_time",
            "theta_v",
            "theta_r",
            "approach_force_guard",
            "max_contact_distance",
            "start_penetration",
        )
        check_max_slip(self.max_slip, "GraspConfig.max_slip")
        if self.theta_v >= self.lift_height:
            raise ValueError("GraspConfig.theta_v must be below lift_height, or nothing succeeds")


@dataclass(frozen=True)
class PivotConfig:
    """Execution of the wall pivot, an extension pre-grasp primitive (not in the paper).

    A horizontal push never tilts a flat object lying against a wall (notes/sapien.md:
    84/84 runs stayed flat). The pivot is a friction lift of the object's end face far from
    the wall: fingers closed and pointing down, the fingertips press that end face
    ``press_depth`` deep and drag it up along its arc while the wall takes the horizontal
    load, closed loop on the object's pose, until it stands against the wall; then the
    gripper backs off and retreats upwards.
    """

    #: Fingertip height on the end face as a fraction of the object's thickness above its
    #: lowest point; read by the scripted contact helper (sampling.pivot_contact); the pivot
    #: itself presses at the height of the action's contact point. notes/sapien.md used
    #: 0.75 on boxes; here boxes stand 60/60 at 0.5, 0.6 and 0.75, and mesh tablets,
    #: laptops and keyboards (rounded end faces) stand more often at 0.5 (10/15 vs 6/15).
    contact_height_fraction: float = 0.5
    #: Fingertips never go lower than this above the object's lowest point (m).
    min_tip_height: float = 0.003
    #: Fingertips stay at least this far below the object's highest point (m), so they
    #: meet the end face rather than pass over it.
    min_face_overlap: float = 0.001
    #: Horizontal gap between the fingers' leading face and the object at the start (m).
    start_gap: float = 0.015
    #: Height above the start point the gripper is teleported to before lowering (m).
    approach_height: float = 0.05
    #: Vertical speed when lowering to the start and retreating (m/s).
    vertical_speed: float = 0.25
    #: Horizontal speed of the approach until the fingers touch the object (m/s).
    approach_speed: float = 0.05
    #: The approach gives up once the fingers pass this far beyond the contact point (m).
    approach_overshoot: float = 0.02
    #: Press depth (m) at the start: the fingertip target lies this far inside the end
    #: face along the object's long axis; with the drive stiffness it sets the normal force
    #: (3e4 N/m x 2 mm = 60 N; 26-64 N worked in notes/sapien.md).
    press_depth: float = 0.002
    #: Press depth (m) once the object is upright (linear in the tilt in between): pressing
    #: down on the top end of an upright object tips it away from the wall.
    upright_press_depth: float = 0.0015
    #: After the first touch the fingertips press straight on for this long (s), so the
    #: object settles against its support (turns flush with a wall it touched with a
    #: corner) before the press point on it is fixed.
    seat_time: float = 0.25
    #: Rotation rate (rad/s, 20 deg/s) of the tilt reference the closed loop follows.
    rotation_rate: float = math.radians(20.0)
    #: Target tilt of the object (rad): a little past upright, so that it ends leaning on the
    #: wall, the only stable raised state (partial tilts fall back flat).
    target_tilt: float = math.radians(92.0)
    #: Largest lift force as a fraction of the press force (the fingertip target's offset
    #: along the lift direction over its press depth); it must stay well below the
    #: finger-object friction coefficient (0.75 for finger 1.0 on object 0.5), or the
    #: fingertip slides along the end face.
    max_lead_ratio: float = 0.33
    #: Bandwidth (rad/s) of the PD law that turns the tilt error into the lift force. Measured
    #: on slabs against the wall: 10 stood 90/90; 7 stalls short of upright and lets the
    #: object fall back, 14 sometimes bounces it off the wall.
    lift_bandwidth: float = 10.0
    #: The tilt reference runs at most this far ahead of the measured tilt (rad), so it
    #: waits for a lagging object; the wall stops the object near upright, within this of
    #: target_tilt, so the reference still reaches its end.
    max_tilt_lag: float = math.radians(5.0)
    #: The object stands once tilted this far (rad): against a wall it stops at ~90 deg.
    stand_tilt: float = math.radians(88.0)
    #: Once the tilt reference is at target_tilt, the fingertip pushes with the largest lift
    #: force until the object stands and rests (turns slower than
    #: PhysicsConfig.rest_angular_speed) for this long (s); then it lets go.
    hold_time: float = 0.2
    #: The fingertip backs off this far beyond the press depth before retreating (m).
    release_distance: float = 0.01
    #: Longest time (s) of the closed-loop lift; the pivot then lets go, wherever it is.
    max_duration: float = 8.0
    #: The object's leading side (towards the wall) may slide this far along the direction
    #: (m); further means nothing takes the horizontal load (no wall): the pivot stops.
    max_slide: float = 0.02
    #: The fingertip has lost the object once it has backed off the end face by this much
    #: or left the object's bounding box by this much (m), or slid over the face's edge.
    lost_distance: float = 0.01
    #: Contact point must lie within this distance of the object's surface (m).
    max_contact_distance: float = 0.02
    #: Force (N) between gripper and environment above which the pivot is flagged as a
    #: collision.
    collision_force: float = 30.0

    def __post_init__(self) -> None:
        _positive(
            self,
            "contact_height_fraction",
            "min_tip_height",
            "min_face_overlap",
            "start_gap",
            "approach_height",
            "vertical_speed",
            "approach_speed",
            "approach_overshoot",
            "press_depth",
            "seat_time",
            "rotation_rate",
            "target_tilt",
            "upright_press_depth",
            "max_lead_ratio",
            "max_tilt_lag",
            "stand_tilt",
            "lift_bandwidth",
            "hold_time",
            "release_distance",
            "max_duration",
            "max_slide",
            "lost_distance",
            "max_contact_distance",
            "collision_force",
        )
        if self.contact_height_fraction >= 1.0:
            raise ValueError(
                "PivotConfig.contact_height_fraction must be in (0, 1): a height on the end "
                f"face, got {self.contact_height_fraction}"
            )
        if self.target_tilt > math.pi:
            raise ValueError(
                f"PivotConfig.target_tilt must be at most pi rad, got {self.target_tilt}"
            )
        if self.stand_tilt > self.target_tilt:
            raise ValueError("PivotConfig.stand_tilt must not exceed target_tilt")
        if self.max_lead_ratio >= 1.0:
            raise ValueError(
                "PivotConfig.max_lead_ratio must be below 1 (and below the finger friction), "
                "or the fingertip slides along the end face"
            )
        if self.upright_press_depth > self.press_depth:
            raise ValueError("PivotConfig.upright_press_depth must not exceed press_depth")
        if self.lost_distance <= self.press_depth:
            raise ValueError("PivotConfig.lost_distance must exceed press_depth")


@dataclass(frozen=True)
class SimConfig:
    """Everything the simulator reads."""

    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
    push: PushConfig = field(default_factory=PushConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)
    #: The wall pivot, an extension primitive (see PivotConfig).
    pivot: PivotConfig = field(default_factory=PivotConfig)
    #: An object is off the table once its lowest point is this far below the table top (m).
    fell_off_margin: float = 0.05
    #: Trajectory samples for animation and logs (Hz).
    trajectory_rate: float = 30.0

    def __post_init__(self) -> None:
        _positive(self, "fell_off_margin", "trajectory_rate")


DEFAULT_SIM = SimConfig()

#: The grasp success rule of the CPU pipeline's training labels (GraspConfig.max_slip, m):
#: the grasp trials' labels and the relay's verification grasps (CollectConfig.
#: grasp_max_slip, RelayConfig.verify_max_slip). Stricter than the paper's lift and turn,
#: which the evaluation counts: the shipped model was trained so (README, Grasp success).
LABEL_MAX_SLIP = 0.02


def labelling_sim(max_slip: float | None, sim: SimConfig = DEFAULT_SIM) -> SimConfig:
    """``sim`` whose grasps succeed by ``max_slip`` (GraspConfig.max_slip; None: the
    paper's lift and turn)."""
    if max_slip == sim.grasp.max_slip:
        return sim
    return replace(sim, grasp=replace(sim.grasp, max_slip=max_slip))
