//! The loaded Wukong-IV model and the terrain height queries.
mod common;
use common::*;
use keyest_proto::{privileged, JOINT_NAMES};
use keyest_sim::config::{TerrainConfig, TerrainKind};
use keyest_sim::env::default_model_path;
use keyest_sim::model::RobotModel;
use keyest_sim::terrain::{eval, next_level, Terrain};
use rand::{Rng, SeedableRng};
use rapier3d::prelude::*;

fn model() -> RobotModel {
    RobotModel::from_urdf_file(&default_model_path()).expect("model loads")
}

#[test]
fn merged_model_has_the_urdf_mass_and_thirteen_bodies() {
    let m = model();
    assert_eq!(
        m.bodies.len(),
        13,
        "base + 6 per leg after merging fixed links"
    );
    assert!(
        (m.total_mass_kg() - 45.95).abs() < 0.01,
        "{}",
        m.total_mass_kg()
    );
    // MuJoCo's own fusion gives these (docs/sim.md).
    assert!((m.bodies[0].mass_properties.mass() - 26.08).abs() < 0.01);
    let foot = m.body_of_link("TIPTOE_R").expect("tiptoe merged");
    assert_eq!(m.bodies[foot].name, "FOOT_R");
    assert!((m.bodies[foot].mass_properties.mass() - 0.426).abs() < 0.001);
    // Torso and arm collisions moved onto the base, named by their URDF link.
    let base_links: Vec<_> = m.bodies[0]
        .collisions
        .iter()
        .map(|c| c.source_link.as_str())
        .collect();
    assert!(base_links.contains(&"TORSO") && base_links.contains(&"UPPERARM_L"));
    // The tiptoe box sits 31 mm below the ankle roll axis.
    let tip = m.bodies[foot]
        .collisions
        .iter()
        .find(|c| c.source_link == "TIPTOE_R")
        .unwrap();
    assert!((tip.pose.translation.z - (-0.031 + 0.005)).abs() < 1e-6);
}

#[test]
fn joint_limits_match_facts() {
    let m = model();
    // (lower, upper, effort, velocity) per joint type, docs/robot.md.
    let facts = [
        (-0.174, 0.174, 84.0, 7.85),
        (-0.349, 0.349, 84.0, 7.85),
        (-2.207, 0.462, 84.0, 7.85),
        (0.071, 2.617, 180.0, 12.0),
        (-1.134, 0.261, 28.0, 14.65),
        (-0.222, 0.222, 28.0, 14.65),
    ];
    for (k, name) in JOINT_NAMES.iter().enumerate() {
        let b = &m.bodies[m.body_of_joint(name).unwrap_or_else(|| panic!("{name}"))];
        let l = b.joint_limits.expect("limits");
        let f = facts[k % 6];
        assert_eq!(
            (l.lower_rad, l.upper_rad, l.effort_nm, l.velocity_rad_s),
            f,
            "{name}"
        );
    }
}

#[test]
fn malformed_urdf_is_refused_with_a_reason() {
    let e = RobotModel::from_urdf_str(
        "<robot><link name='a'><inertial><mass value='x'/></inertial></link></robot>",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("mass") && e.contains("not a number"), "{e}");
    let e = RobotModel::from_urdf_str("<robot><link name='a'/><joint name='j' type='revolute'><parent link='a'/><child link='b'/></joint></robot>")
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown link \"b\""), "{e}");
    let e = RobotModel::from_urdf_str("<robot").unwrap_err().to_string();
    assert!(e.contains("XML"), "{e}");
}

fn step_grid() -> (TerrainConfig, Terrain) {
    // 4 m × 2 m at 0.05 m: z = 0 for x < 1.0, 0.1 for 1.0 ≤ x < 2.0, 0.2 beyond.
    let cfg = TerrainConfig {
        kind: TerrainKind::EvalStairs,
        resolution_m: 0.05,
        ..Default::default()
    };
    let (nx, ny) = (81, 41);
    let mut h = vec![0.0; nx * ny];
    for iy in 0..ny {
        for ix in 0..nx {
            let x = ix as f32 * 0.05;
            h[iy * nx + ix] = if x >= 2.0 - 1e-4 {
                0.2
            } else if x >= 1.0 - 1e-4 {
                0.1
            } else {
                0.0
            };
        }
    }
    let t = Terrain::from_grid(&cfg, [10.0, -3.0], nx, ny, h, None);
    (cfg, t)
}

#[test]
fn heights_over_a_known_stair_are_exact() {
    let (_, t) = step_grid();
    for &(x, want) in &[
        (10.3, 0.0),
        (10.9, 0.0),
        (11.0, 0.1),
        (11.42, 0.1),
        (11.93, 0.1),
        (12.0, 0.2),
        (13.5, 0.2),
    ] {
        for &y in &[-2.9, -2.0, -1.13] {
            assert_eq!(t.height_at(x, y), want, "at ({x}, {y})");
        }
    }
    // Inside the one-cell ramp the height is between the two steps.
    let mid = t.height_at(10.975, -2.0);
    assert!(mid > 0.0 && mid < 0.1);
}

#[test]
fn height_query_agrees_with_the_physics_heightfield() {
    // Random bumpy grid; a vertical ray cast onto rapier's collider must hit at height_at.
    let cfg = TerrainConfig {
        kind: TerrainKind::EvalSoft,
        resolution_m: 0.1,
        ..Default::default()
    };
    let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
    let (nx, ny) = (30, 20);
    let h: Vec<f32> = (0..nx * ny).map(|_| rng.gen_range(-0.2..0.2)).collect();
    let t = Terrain::from_grid(&cfg, [-1.0, 2.0], nx, ny, h, None);
    let mut world = PhysicsWorld::new();
    let ground = keyest_sim::physics::rapier::insert_terrain(&mut world, &t);
    let shape = world.colliders[ground].shape();
    let pose = *world.colliders[ground].position();
    for _ in 0..500 {
        let (x, y) = (rng.gen_range(-0.95..1.85), rng.gen_range(2.05..3.85));
        let ray = Ray::new(
            rapier3d::math::Vector::new(x, y, 5.0),
            -rapier3d::math::Vector::Z,
        );
        let toi = shape
            .cast_ray(&pose, &ray, 100.0, true)
            .expect("ray hits the heightfield");
        let z = 5.0 - toi;
        assert!(
            (z - t.height_at(x, y)).abs() < 1e-4,
            "({x},{y}): physics {z} vs query {}",
            t.height_at(x, y)
        );
    }
}

#[test]
fn evaluation_stairs_have_three_ten_centimetre_steps() {
    let cfg = TerrainConfig {
        kind: TerrainKind::EvalStairs,
        ..Default::default()
    };
    let t = Terrain::generate(&cfg);
    let b = cfg.border_m;
    let y = b + eval::WIDTH_M * 0.5;
    let x0 = b + eval::FEATURE_X_M;
    assert_eq!(t.height_at(x0 - 0.5, y), 0.0);
    for k in 0..3 {
        let x = x0 + (k as f32 + 0.5) * eval::STAIR_DEPTH_M;
        assert!(
            (t.height_at(x, y) - 0.1 * (k + 1) as f32).abs() < 1e-6,
            "step {k}"
        );
    }
    assert!(
        (t.height_at(x0 + 1.5, y) - 0.3).abs() < 1e-6,
        "top platform"
    );
}

#[test]
fn slope_and_bars_have_their_stated_geometry() {
    let slope = Terrain::generate(&TerrainConfig {
        kind: TerrainKind::EvalSlope,
        ..Default::default()
    });
    let b = TerrainConfig::default().border_m;
    let y = b + 2.0;
    let x = b + eval::FEATURE_X_M;
    let rise = slope.height_at(x + 1.0, y) - slope.height_at(x + 0.5, y);
    assert!(
        (rise / 0.5 - 25f32.to_radians().tan()).abs() < 1e-3,
        "slope rise {rise}"
    );
    let bars = Terrain::generate(&TerrainConfig {
        kind: TerrainKind::EvalBars,
        ..Default::default()
    });
    let tops = (0..1200)
        .map(|i| bars.height_at(x + i as f32 * 0.005, y))
        .fold(0.0f32, f32::max);
    assert!((tops - 0.04).abs() < 1e-6, "bars are 4 cm: {tops}");
}

#[test]
fn flat_ground_heightmaps_read_the_base_height() {
    let mut env = env_with(flat_nominal(), 2);
    let _ = env.step(&[0.0; 12]).expect("step");
    let p = env.privileged();
    let f = &privileged::FIELDS;
    // The field is centred on the reference height.
    let h = p[f[privileged::BASE_HEIGHT].offset] / f[privileged::BASE_HEIGHT].scale
        + privileged::BASE_HEIGHT_REFERENCE_M;
    assert!((h - env.base_state().0.translation.z).abs() < 1e-5);
    for v in &p[f[privileged::BASE_HEIGHTMAP].range()] {
        assert!((v - h).abs() < 1e-5, "base heightmap {v} vs height {h}");
    }
    // Standing feet: the ground is at the sole, within a few millimetres of penetration.
    for v in &p[f[privileged::FOOT_HEIGHTMAP].range()] {
        assert!((v / 30.0).abs() < 0.02, "foot heightmap {v}");
    }
}

#[test]
fn curriculum_rule_moves_levels_up_and_down() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(0);
    // Farther than half a tile: up.
    assert_eq!(next_level(3, 10, 4.5, 10.0, 8.0, &mut rng), 4);
    // Less than half the commanded distance: down, never below 0.
    assert_eq!(next_level(3, 10, 1.0, 5.0, 8.0, &mut rng), 2);
    assert_eq!(next_level(0, 10, 0.0, 5.0, 8.0, &mut rng), 0);
    // In between: stays.
    assert_eq!(next_level(3, 10, 3.0, 5.0, 8.0, &mut rng), 3);
    // Past the top: a random level, and over many draws more than one level.
    let seen: std::collections::BTreeSet<_> = (0..200)
        .map(|_| next_level(9, 10, 5.0, 0.0, 8.0, &mut rng))
        .collect();
    assert!(seen.len() > 3 && seen.iter().all(|&l| l < 10), "{seen:?}");
}

#[test]
fn curriculum_terrain_gets_harder_with_level() {
    let cfg = TerrainConfig::default();
    let t = Terrain::generate(&cfg);
    // Stairs-up column (index 3): height 2 m from the tile centre grows with the level.
    let h = |level: usize| {
        let [x, y] = t.spawn_xy(level, 3, cfg.border_m);
        t.height_at(x + 2.05, y)
    };
    assert!(
        h(0) > 0.0 && h(5) > h(0) && h(9) > h(5),
        "{} {} {}",
        h(0),
        h(5),
        h(9)
    );
}

#[test]
fn a_foot_sliding_over_flat_heightfield_ground_meets_no_edge_bumps() {
    // A flat grid must behave as a plane: without parry's internal-edge fix a box sliding across
    // the triangles' shared edges is kicked up and tilted (the full-command runs: every flat-trained policy
    // fell on the flat run-up of the evaluation strips and walked them once the fix was in).
    let cfg = TerrainConfig {
        kind: TerrainKind::EvalBars,
        resolution_m: 0.05,
        ..Default::default()
    };
    let (nx, ny) = (121, 61);
    let t = Terrain::from_grid(&cfg, [-1.0, -1.5], nx, ny, vec![0.0; nx * ny], None);
    let mut world = PhysicsWorld::new();
    world.integration_parameters.dt = 0.001;
    keyest_sim::physics::rapier::insert_terrain(&mut world, &t);
    // A foot-sized box, sliding diagonally (across both edge directions and the diagonals).
    let half = rapier3d::math::Vector::new(0.11, 0.05, 0.02);
    let body = world.bodies.insert(
        RigidBodyBuilder::dynamic()
            .translation(rapier3d::math::Vector::new(0.0, 0.0, half.z))
            .linvel(rapier3d::math::Vector::new(1.5, 0.6, 0.0))
            .build(),
    );
    let collider = ColliderBuilder::cuboid(half.x, half.y, half.z)
        .density(500.0)
        .friction(0.05)
        .collision_groups(InteractionGroups::new(
            keyest_sim::physics::rapier::ROBOT_GROUP,
            keyest_sim::physics::rapier::TERRAIN_GROUP,
            InteractionTestMode::And,
        ))
        .build();
    let PhysicsWorld {
        colliders, bodies, ..
    } = &mut world;
    colliders.insert_with_parent(collider, body, bodies);
    let (mut max_vz, mut max_tilt_rate, mut travelled) = (0.0f32, 0.0f32, 0.0f32);
    for _ in 0..1000 {
        world.step();
        let b = &world.bodies[body];
        max_vz = max_vz.max(b.linvel().z.abs());
        max_tilt_rate = max_tilt_rate.max(b.angvel().x.hypot(b.angvel().y));
        travelled = b.translation().x.hypot(b.translation().y);
    }
    assert!(travelled > 0.5, "the box slid {travelled} m");
    assert!(max_vz < 0.05, "vertical kick {max_vz} m/s on flat ground");
    assert!(
        max_tilt_rate < 0.5,
        "tilt rate {max_tilt_rate} rad/s on flat ground"
    );
}
