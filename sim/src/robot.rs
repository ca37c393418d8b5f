//! The Wukong-IV as a rapier multibody, and its joint-level PD control.
//!
//! Physics choices (measured in docs/sim.md):
//! - **Multibody (reduced-coordinate) joints.** Impulse joints are cheaper but let this robot
//!   sag and fall at gains where MuJoCo stands.
//! - **Explicit PD torques**, applied as an equal and opposite body-torque pair on the joint's
//!   child and parent (the multibody maps it through Jᵀ onto exactly that joint's DoF). The
//!   torque of every substep is then known and clipped at the URDF effort limit, which rapier's
//!   own motors do not report.
//! - **Joint armature** (reflected rotor inertia): the ankle links are so light that explicit
//!   damping at 1 ms chatters without it.
//! - Only the robot–ground pair collides (collision groups); self-contacts are off by default.

use crate::config::SimConfig;
use crate::model::{Geometry, JointLimits, RobotModel};
use keyest_proto::{JOINT_NAMES, NUM_JOINTS};
use rapier3d::math::{Pose, Real, Rotation, Vector};
use rapier3d::prelude::*;

/// Collision group of robot colliders.
pub const ROBOT_GROUP: Group = Group::GROUP_1;
/// Collision group of the terrain.
pub const TERRAIN_GROUP: Group = Group::GROUP_2;

/// Per-episode physical parameters of the robot (domain randomization).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotParams {
    /// Offset added to the base centre of mass, m (base frame).
    pub base_com_offset_m: Vector,
    /// Mass added to the base, kg (may be negative).
    pub payload_kg: Real,
    /// Friction coefficient of every robot collider against the ground.
    pub friction: Real,
    /// Torque multiplier.
    pub motor_strength: Real,
    pub kp_factor: Real,
    pub kd_factor: Real,
}

impl Default for RobotParams {
    fn default() -> Self {
        Self {
            base_com_offset_m: Vector::ZERO,
            payload_kg: 0.0,
            friction: 1.0,
            motor_strength: 1.0,
            kp_factor: 1.0,
            kd_factor: 1.0,
        }
    }
}

/// Joint-space state of the 12 leg joints, action order.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct JointState {
    pub pos_rad: [Real; NUM_JOINTS],
    pub vel_rad_s: [Real; NUM_JOINTS],
}

/// One actuated joint's bookkeeping.
#[derive(Debug, Clone, Copy)]
struct Actuator {
    child: RigidBodyHandle,
    parent: RigidBodyHandle,
    /// Index of the joint's DoF in the multibody's generalized velocity.
    dof: usize,
    /// Multibody link id.
    link: usize,
    /// Axis in the child body's frame.
    axis_local: Vector,
    limits: JointLimits,
    kp: Real,
    kd: Real,
}

/// The robot inside one rapier world.
#[derive(Debug, Clone)]
pub struct Robot {
    /// Rigid body of each model body, model order (the floating base first).
    pub bodies: Vec<RigidBodyHandle>,
    /// Names of the model bodies, model order.
    pub body_names: Vec<String>,
    actuators: [Actuator; NUM_JOINTS],
    multibody: MultibodyIndex,
    /// The two sole colliders (TIPTOE boxes), right then left.
    pub feet: [ColliderHandle; 2],
    /// Every non-sole collider, present in the world or parked by proximity culling.
    links: Vec<LinkCollider>,
    /// Total mass including payload, kg.
    pub mass_kg: Real,
    motor_strength: Real,
}

/// A non-sole collider: in the world (`handle`) or parked outside it (`parked`) while far
/// from the ground.
#[derive(Debug, Clone)]
struct LinkCollider {
    handle: Option<ColliderHandle>,
    parked: Option<Collider>,
    body: RigidBodyHandle,
    /// Bounding sphere in the collider's frame.
    center: Vector,
    radius: Real,
    /// Its contact ends an episode.
    forbidden: bool,
}

/// Why a model cannot be used as the Wukong-IV.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error("the model has no revolute joint named {0:?}")]
    MissingJoint(&'static str),
    #[error("the model has no collider from link {0:?} (needed for the feet)")]
    MissingFoot(&'static str),
}

/// Sole links (the only ones that should touch the ground), right then left.
pub const FOOT_LINKS: [&str; 2] = ["TIPTOE_R", "TIPTOE_L"];

fn shape_of(g: &Geometry) -> (SharedShape, Pose) {
    match *g {
        Geometry::Box { half_extents: h } => (SharedShape::cuboid(h.x, h.y, h.z), Pose::IDENTITY),
        // URDF cylinders lie along z, parry's along y: turn y onto z.
        Geometry::Cylinder { radius, length } => (
            SharedShape::cylinder(length * 0.5, radius),
            Pose::from_rotation(Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2)),
        ),
        Geometry::Sphere { radius } => (SharedShape::ball(radius), Pose::IDENTITY),
    }
}

impl Robot {
    /// Inserts the robot into `world` with its base at `base_pose`, joints at the default
    /// pose and at rest.
    pub fn spawn(
        world: &mut PhysicsWorld,
        model: &RobotModel,
        cfg: &SimConfig,
        params: &RobotParams,
        base_pose: Pose,
    ) -> Result<Self, RobotError> {
        let Links {
            bodies,
            feet,
            links,
            mass_kg,
        } = insert_links(world, model, cfg, params, base_pose);
        insert_joints(world, model, &bodies);
        let (multibody, actuators) = actuators_of(world, model, cfg, params, &bodies)?;
        let feet = [
            feet[0].ok_or(RobotError::MissingFoot(FOOT_LINKS[0]))?,
            feet[1].ok_or(RobotError::MissingFoot(FOOT_LINKS[1]))?,
        ];
        settle_multibody(world, multibody, cfg, &actuators)?;
        Ok(Self {
            bodies,
            body_names: model.bodies.iter().map(|b| b.name.clone()).collect(),
            actuators,
            multibody,
            feet,
            links,
            mass_kg,
            motor_strength: params.motor_strength,
        })
    }

    /// The floating base (SACRUM with the torso and arms merged in).
    pub fn base(&self) -> RigidBodyHandle {
        self.bodies[0]
    }

    /// Joint positions and velocities, action order.
    pub fn joint_state(&self, world: &PhysicsWorld) -> JointState {
        let mb = &world.multibody_joints[self.multibody];
        let qd = mb.generalized_velocity();
        let mut s = JointState::default();
        for (k, a) in self.actuators.iter().enumerate() {
            s.pos_rad[k] = mb
                .link(a.link)
                .map(|l| l.joint().coords()[3])
                .unwrap_or(0.0);
            s.vel_rad_s[k] = qd[a.dof];
        }
        s
    }

    /// URDF limits of joint `k` (action order).
    pub fn joint_limits(&self, k: usize) -> JointLimits {
        self.actuators[k].limits
    }

    /// PD gains of joint `k` after randomization, (kp, kd).
    pub fn gains(&self, k: usize) -> (Real, Real) {
        (self.actuators[k].kp, self.actuators[k].kd)
    }

    /// PD torques toward `target_rad` from `state`, scaled by motor strength and clipped at
    /// each joint's effort limit, N·m.
    pub fn pd_torques(
        &self,
        state: &JointState,
        target_rad: &[Real; NUM_JOINTS],
    ) -> [Real; NUM_JOINTS] {
        std::array::from_fn(|k| {
            let a = &self.actuators[k];
            let raw = a.kp * (target_rad[k] - state.pos_rad[k]) - a.kd * state.vel_rad_s[k];
            let effort = a.limits.effort_nm;
            (self.motor_strength * raw).clamp(-effort, effort)
        })
    }

    /// Keeps each non-sole collider in the world only while its bounding sphere is within
    /// `margin_m` of the highest terrain under it (`max_height` over a world-frame box, m);
    /// farther ones are parked outside the collider set. A link cannot cover the margin before
    /// the next call, and a parked collider costs nothing per physics step (no pose sync, no
    /// bounding box, no broad-phase pair).
    pub fn cull_colliders(
        &mut self,
        world: &mut PhysicsWorld,
        margin_m: Real,
        max_height: impl Fn(Real, Real, Real, Real) -> Real,
    ) {
        for link in &mut self.links {
            let pose = match (&link.handle, &link.parked) {
                (Some(h), _) => *world.colliders[*h].position(),
                (None, Some(c)) => {
                    let rel = c.position_wrt_parent().copied().unwrap_or(Pose::IDENTITY);
                    *world.bodies[link.body].position() * rel
                }
                (None, None) => continue,
            };
            let c = pose * link.center;
            let reach = link.radius + margin_m;
            let ground = max_height(c.x - reach, c.x + reach, c.y - reach, c.y + reach);
            let near = c.z - link.radius - ground < margin_m;
            match (near, link.handle) {
                (false, Some(h)) => {
                    link.parked = world.colliders.remove(
                        h,
                        &mut world.islands,
                        &mut world.bodies,
                        &mut world.soft_bodies,
                        false,
                    );
                    link.handle = None;
                }
                (true, None) => {
                    if let Some(col) = link.parked.take() {
                        link.handle = Some(world.colliders.insert_with_parent(
                            col,
                            link.body,
                            &mut world.bodies,
                        ));
                    }
                }
                _ => {}
            }
        }
    }

    /// Keeps a joint's limit constraint only while the joint is within `margin_rad` +
    /// 2·|q̇|·`horizon_s` of a limit. rapier builds every limit constraint every step (a
    /// Jacobian row and an 18×18 LU solve each) even when it cannot push; a joint that far from
    /// its limits cannot reach them before the next call, so dropping the row changes nothing.
    pub fn update_joint_limits(
        &self,
        world: &mut PhysicsWorld,
        state: &JointState,
        margin_rad: Real,
        horizon_s: Real,
    ) {
        let Some(mb) = world.multibody_joints.get_multibody_mut(self.multibody) else {
            return;
        };
        for (k, a) in self.actuators.iter().enumerate() {
            let q = state.pos_rad[k];
            let room = (q - a.limits.lower_rad).min(a.limits.upper_rad - q);
            let near = room < margin_rad + 2.0 * state.vel_rad_s[k].abs() * horizon_s;
            let Some(link) = mb.link_mut(a.link) else {
                continue;
            };
            let data = &mut link.joint.data;
            let has = data.limit_axes.contains(JointAxesMask::ANG_X);
            if near && !has {
                data.set_limits(JointAxis::AngX, [a.limits.lower_rad, a.limits.upper_rad]);
            } else if !near && has {
                data.limit_axes.remove(JointAxesMask::ANG_X);
            }
        }
    }

    /// Number of leg joints whose limit constraint is currently built.
    pub fn active_joint_limits(&self, world: &PhysicsWorld) -> usize {
        let mb = &world.multibody_joints[self.multibody];
        self.actuators
            .iter()
            .filter(|a| {
                mb.link(a.link)
                    .is_some_and(|l| l.joint().data.limit_axes.contains(JointAxesMask::ANG_X))
            })
            .count()
    }

    /// Colliders in the world whose contact ends an episode.
    pub fn forbidden_colliders(&self) -> impl Iterator<Item = ColliderHandle> + '_ {
        self.links
            .iter()
            .filter(|l| l.forbidden)
            .filter_map(|l| l.handle)
    }

    /// Number of non-sole colliders in the world (the rest are parked by culling).
    pub fn active_link_colliders(&self) -> usize {
        self.links.iter().filter(|l| l.handle.is_some()).count()
    }

    /// Applies joint torques (N·m, action order) for the next physics step, replacing the
    /// previous step's (rapier keeps user torques until reset).
    pub fn apply_torques(&self, world: &mut PhysicsWorld, tau: &[Real; NUM_JOINTS]) {
        for &h in &self.bodies {
            world.bodies[h].reset_torques(false);
        }
        for (k, a) in self.actuators.iter().enumerate() {
            let axis_world = world.bodies[a.child].rotation() * a.axis_local;
            world.bodies[a.child].add_torque(axis_world * tau[k], false);
            world.bodies[a.parent].add_torque(-axis_world * tau[k], false);
        }
    }
}
/// The links as rigid bodies with their colliders, before any joint.
struct Links {
    bodies: Vec<RigidBodyHandle>,
    feet: [Option<ColliderHandle>; 2],
    links: Vec<LinkCollider>,
    mass_kg: Real,
}

/// Every link of `model` as a dynamic body at its pose under `base_pose`, with its colliders
/// (the feet found by name) and this episode's payload and CoM offset on the base.
fn insert_links(
    world: &mut PhysicsWorld,
    model: &RobotModel,
    cfg: &SimConfig,
    params: &RobotParams,
    base_pose: Pose,
) -> Links {
    let mut bodies = Vec::with_capacity(model.bodies.len());
    let mut world_poses: Vec<Pose> = Vec::with_capacity(model.bodies.len());
    let groups = InteractionGroups::new(
        ROBOT_GROUP,
        if cfg.physics.self_collisions {
            ROBOT_GROUP | TERRAIN_GROUP
        } else {
            TERRAIN_GROUP
        },
        InteractionTestMode::And,
    );
    let mut feet = [None; 2];
    let mut links = Vec::new();
    let mut mass_kg = 0.0;
    for (i, b) in model.bodies.iter().enumerate() {
        let pose = match b.parent {
            Some(p) => world_poses[p] * b.origin_in_parent,
            None => base_pose,
        };
        world_poses.push(pose);
        let mut mp = b.mass_properties;
        if i == 0 {
            let new_mass = (mp.mass() + params.payload_kg).max(1.0);
            mp.set_mass(new_mass, true);
            mp.local_com += params.base_com_offset_m;
        }
        mass_kg += mp.mass();
        let rb = RigidBodyBuilder::dynamic()
            .pose(pose)
            .additional_mass_properties(mp)
            .can_sleep(false)
            .build();
        let h = world.bodies.insert(rb);
        for c in &b.collisions {
            let (shape, fix) = shape_of(&c.geometry);
            let col = ColliderBuilder::new(shape)
                .position(c.pose * fix)
                .density(0.0)
                .friction(params.friction)
                .friction_combine_rule(CoefficientCombineRule::Multiply)
                .collision_groups(groups)
                .build();
            let ch = world
                .colliders
                .insert_with_parent(col, h, &mut world.bodies);
            if let Some(k) = FOOT_LINKS.iter().position(|f| *f == c.source_link) {
                feet[k] = Some(ch);
            } else {
                let sphere = world.colliders[ch].shape().compute_local_bounding_sphere();
                links.push(LinkCollider {
                    handle: Some(ch),
                    parked: None,
                    body: h,
                    center: sphere.center(),
                    radius: sphere.radius(),
                    forbidden: cfg.episode.forbidden_contact_links.contains(&c.source_link),
                });
            }
        }
        bodies.push(h);
    }
    Links {
        bodies,
        feet,
        links,
        mass_kg,
    }
}

/// Each link's revolute joint to its parent, parents first (the model is in topological order).
fn insert_joints(world: &mut PhysicsWorld, model: &RobotModel, bodies: &[RigidBodyHandle]) {
    for (i, b) in model.bodies.iter().enumerate() {
        let Some(p) = b.parent else { continue };
        let frame = GenericJoint::complete_ang_frame(b.joint_axis);
        let mut joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
            .local_frame1(b.origin_in_parent * Pose::from_rotation(frame))
            .local_frame2(Pose::from_rotation(frame));
        if let Some(l) = b.joint_limits {
            joint = joint.limits(JointAxis::AngX, [l.lower_rad, l.upper_rad]);
        }
        world
            .multibody_joints
            .insert(bodies[p], bodies[i], joint.build(), true);
    }
}

/// The multibody the joints formed and its 12 actuated joints, in action order, with this
/// episode's PD gains.
fn actuators_of(
    world: &PhysicsWorld,
    model: &RobotModel,
    cfg: &SimConfig,
    params: &RobotParams,
    bodies: &[RigidBodyHandle],
) -> Result<(MultibodyIndex, [Actuator; NUM_JOINTS]), RobotError> {
    let link_of = |h: RigidBodyHandle| world.multibody_joints.rigid_body_link(h).copied();
    let Some(root_link) = link_of(bodies[0]) else {
        return Err(RobotError::MissingJoint(JOINT_NAMES[0]));
    };
    let multibody = root_link.multibody;
    let per_type = |k: usize| k % 6;
    let mut actuators = Vec::with_capacity(NUM_JOINTS);
    for (k, name) in JOINT_NAMES.iter().enumerate() {
        let bi = model
            .body_of_joint(name)
            .ok_or(RobotError::MissingJoint(name))?;
        let body = &model.bodies[bi];
        let link = link_of(bodies[bi]).ok_or(RobotError::MissingJoint(name))?;
        let mb = &world.multibody_joints[multibody];
        let dof = mb.link(link.id).map(|l| l.assembly_id()).unwrap_or(0);
        let j = per_type(k);
        actuators.push(Actuator {
            child: bodies[bi],
            parent: bodies[body.parent.unwrap_or(0)],
            dof,
            link: link.id,
            axis_local: body.joint_axis,
            limits: body.joint_limits.ok_or(RobotError::MissingJoint(name))?,
            kp: cfg.control.kp_nm_rad[j] * params.kp_factor,
            kd: cfg.control.kd_nms_rad[j] * params.kd_factor,
        });
    }
    let actuators: [Actuator; NUM_JOINTS] = actuators
        .try_into()
        .map_err(|_| RobotError::MissingJoint(JOINT_NAMES[0]))?;
    Ok((multibody, actuators))
}

/// Multibody defaults that bite: per-DoF damping 0.1, coordinates at 0, self-contacts. Sets
/// the joints' damping and armature, puts them at the default pose, and the world's solver.
fn settle_multibody(
    world: &mut PhysicsWorld,
    multibody: MultibodyIndex,
    cfg: &SimConfig,
    actuators: &[Actuator; NUM_JOINTS],
) -> Result<(), RobotError> {
    let Some(mb) = world.multibody_joints.get_multibody_mut(multibody) else {
        return Err(RobotError::MissingJoint(JOINT_NAMES[0]));
    };
    mb.set_self_contacts_enabled(cfg.physics.self_collisions);
    let ndofs = mb.ndofs();
    let mut disp = vec![0.0; ndofs];
    for (k, a) in actuators.iter().enumerate() {
        mb.damping_mut()[a.dof] = cfg.physics.joint_damping_nms;
        mb.armature_mut()[a.dof] = cfg.physics.armature_kg_m2;
        disp[a.dof] = cfg.control.default_angle_rad[k % 6];
    }
    for d in 0..6.min(ndofs) {
        mb.damping_mut()[d] = 0.0;
    }
    mb.apply_displacements(&disp);
    mb.forward_kinematics(&world.bodies, true);
    mb.update_rigid_bodies(&mut world.bodies, false);
    world.integration_parameters.num_solver_iterations = cfg.physics.solver_iterations;
    world.integration_parameters.dt = cfg.physics.dt_s;
    world.gravity = Vector::new(0.0, 0.0, -cfg.physics.gravity_m_s2);
    Ok(())
}
