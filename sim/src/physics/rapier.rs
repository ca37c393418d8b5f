//! The rapier3d backend: the Wukong-IV as a rapier multibody in a world with the terrain.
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

use super::{body_mass_properties, shape_of, JointState, RobotError, RobotParams, FOOT_LINKS};
use crate::config::SimConfig;
use crate::model::{JointLimits, RobotModel};
use crate::terrain::Terrain;
use keyest_proto::{JOINT_NAMES, NUM_JOINTS};
use rapier3d::math::{Pose, Real, Vector};
use rapier3d::prelude::*;

/// Collision group of robot colliders.
pub const ROBOT_GROUP: Group = Group::GROUP_1;
/// Collision group of the terrain.
pub const TERRAIN_GROUP: Group = Group::GROUP_2;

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
        } = insert_links(world, model, cfg, params, base_pose);
        insert_joints(world, model, &bodies);
        let (multibody, actuators) = actuators_of(world, model, &bodies)?;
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
        })
    }

    /// Index of joint `k`'s (action order) DoF in the multibody's generalized velocity.
    pub fn joint_dof(&self, k: usize) -> usize {
        self.actuators[k].dof
    }

    /// The multibody that holds the robot.
    pub fn multibody(&self) -> MultibodyIndex {
        self.multibody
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
    for (i, b) in model.bodies.iter().enumerate() {
        let pose = match b.parent {
            Some(p) => world_poses[p] * b.origin_in_parent,
            None => base_pose,
        };
        world_poses.push(pose);
        let mp = body_mass_properties(model, i, params);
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
    bodies: &[RigidBodyHandle],
) -> Result<(MultibodyIndex, [Actuator; NUM_JOINTS]), RobotError> {
    let link_of = |h: RigidBodyHandle| world.multibody_joints.rigid_body_link(h).copied();
    let Some(root_link) = link_of(bodies[0]) else {
        return Err(RobotError::MissingJoint(JOINT_NAMES[0]));
    };
    let multibody = root_link.multibody;
    let mut actuators = Vec::with_capacity(NUM_JOINTS);
    for name in JOINT_NAMES.iter() {
        let bi = model
            .body_of_joint(name)
            .ok_or(RobotError::MissingJoint(name))?;
        let body = &model.bodies[bi];
        let link = link_of(bodies[bi]).ok_or(RobotError::MissingJoint(name))?;
        let mb = &world.multibody_joints[multibody];
        let dof = mb.link(link.id).map(|l| l.assembly_id()).unwrap_or(0);
        actuators.push(Actuator {
            child: bodies[bi],
            parent: bodies[body.parent.unwrap_or(0)],
            dof,
            link: link.id,
            axis_local: body.joint_axis,
            limits: body.joint_limits.ok_or(RobotError::MissingJoint(name))?,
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

/// The rapier backend: a world with the terrain and the robot, and the last step's foot forces.
pub struct RapierRobot {
    pub world: PhysicsWorld,
    pub robot: Robot,
    /// The ground the world holds, for culling's height queries.
    terrain: Terrain,
    foot_force_n: [[Real; 3]; 2],
}

impl RapierRobot {
    pub fn spawn(
        model: &RobotModel,
        cfg: &SimConfig,
        params: &RobotParams,
        base_pose: Pose,
        terrain: &Terrain,
    ) -> Result<Self, RobotError> {
        let mut world = PhysicsWorld::new();
        insert_terrain(&mut world, terrain);
        let robot = Robot::spawn(&mut world, model, cfg, params, base_pose)?;
        Ok(Self {
            world,
            robot,
            terrain: terrain.clone(),
            foot_force_n: [[0.0; 3]; 2],
        })
    }

    pub fn joint_state(&self) -> JointState {
        self.robot.joint_state(&self.world)
    }

    /// Proximity culling of non-sole colliders and limit rows near a limit, for the policy
    /// step about to run.
    pub fn prepare_policy_step(&mut self, cfg: &SimConfig, state: &JointState) {
        let p = &cfg.physics;
        if p.proximity_culling_m > 0.0 && !p.self_collisions {
            let terrain = &self.terrain;
            self.robot
                .cull_colliders(&mut self.world, p.proximity_culling_m, |x0, x1, y0, y1| {
                    terrain.max_height_in(x0, x1, y0, y1)
                });
        }
        if p.joint_limit_margin_rad > 0.0 {
            self.robot.update_joint_limits(
                &mut self.world,
                state,
                p.joint_limit_margin_rad,
                cfg.policy_dt_s(),
            );
        }
    }

    pub fn step(&mut self, tau_nm: &[Real; NUM_JOINTS]) {
        self.robot.apply_torques(&mut self.world, tau_nm);
        self.world.step();
        let dt = self.world.integration_parameters.dt;
        self.foot_force_n = [0, 1].map(|k| self.contact_force(k, dt));
    }

    /// Contact force on foot `k` from the last physics step, world frame, N: the normal
    /// impulses of the solver's contacts over dt (`ContactPair::total_impulse` over-counts on
    /// heightfields, docs/sim.md).
    fn contact_force(&self, k: usize, dt: Real) -> [Real; 3] {
        let foot = self.robot.feet[k];
        let mut f = Vector::ZERO;
        for pair in self.world.narrow_phase.contact_pairs_with(foot) {
            // The solver pushes collider1 along −normal and collider2 along +normal.
            let sign = if pair.collider1 == foot { -1.0 } else { 1.0 };
            for m in pair.solver_manifolds() {
                let imp: Real = m
                    .data
                    .solver_contacts
                    .iter()
                    .filter_map(|c| m.points.get(c.contact_indices()[0] as usize))
                    .map(|p| p.data.impulse)
                    .sum();
                f += m.data.normal * (sign * imp / dt);
            }
        }
        [f.x, f.y, f.z]
    }

    pub fn foot_force(&self, k: usize) -> [Real; 3] {
        self.foot_force_n[k]
    }

    pub fn base_state(&self) -> (Pose, Vector, Vector) {
        let b = &self.world.bodies[self.robot.base()];
        (*b.position(), b.linvel(), b.angvel())
    }

    pub fn sole_pose(&self, k: usize) -> Pose {
        *self.world.colliders[self.robot.feet[k]].position()
    }

    pub fn foot_speed(&self, k: usize) -> Real {
        let c = &self.world.colliders[self.robot.feet[k]];
        c.parent()
            .map(|h| self.world.bodies[h].linvel().length())
            .unwrap_or(0.0)
    }

    pub fn body_pose(&self, i: usize) -> Pose {
        *self.world.bodies[self.robot.bodies[i]].position()
    }

    pub fn forbidden_contact(&self) -> bool {
        self.robot.forbidden_colliders().any(|c| {
            self.world
                .narrow_phase
                .contact_pairs_with(c)
                .any(|p| p.has_any_active_contact())
        })
    }

    pub fn active_link_colliders(&self) -> usize {
        self.robot.active_link_colliders()
    }

    /// Leg joints whose limit constraint is currently built.
    pub fn active_joint_limits(&self) -> usize {
        self.robot.active_joint_limits(&self.world)
    }

    /// Friction coefficient of foot `k`'s collider.
    pub fn foot_friction(&self, k: usize) -> Real {
        self.world.colliders[self.robot.feet[k]].friction()
    }
}

/// Adds the ground collider to `world` (a shared shape: cheap for many worlds), with the
/// soft ground's contact frequency where the terrain has one.
pub fn insert_terrain(world: &mut PhysicsWorld, terrain: &Terrain) -> ColliderHandle {
    let (shape, pose) = terrain.ground_shape();
    let col = ColliderBuilder::new(shape.clone())
        .position(pose)
        .friction(1.0)
        .friction_combine_rule(CoefficientCombineRule::Multiply)
        .collision_groups(InteractionGroups::new(
            TERRAIN_GROUP,
            ROBOT_GROUP,
            InteractionTestMode::And,
        ))
        .build();
    if let Some(hz) = terrain.soft_contact_hz {
        world
            .integration_parameters
            .contact_softness
            .natural_frequency = hz;
    }
    world.colliders.insert(col)
}
